"""Prompts rendered from an observation: descriptors + Jinja templates + rule parameters.

Templates (templates/system.j2, user.j2, response.j2) run in Jinja's immutable sandbox with
StrictUndefined: they cannot reach Python internals (`''.__class__`) or change the objects they
are given, and a typo is an error, not an empty string. Every such error names the template
file and line; loading renders probe observations (toolkit.prompts.probes) so they surface
before any simulation starts.

Whitespace: `trim_blocks` and `lstrip_blocks` let `{% ... %}` tags sit on their own lines
without leaving blank ones, and `keep_trailing_newline=False` drops the newline that ends each
file, so a message carries no trailing newline (the response is exactly
"The recommended action is: Hold.", and chat templates add their own separators).

Output depends only on the observation, the action and the files as loaded: the system
prompt sees only `parameters` (the rule parameters), `actions` and `describe`, so it is
rendered once; the response sees `action` as well and is rendered once per action; the user
prompt sees `ownship` and `intruders` (closest first) as well.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2
from jinja2.sandbox import ImmutableSandboxedEnvironment

from toolkit.files import sha256_file
from toolkit.prompts.probes import probes
from toolkit.spec.descriptors import DescriptorError, DescriptorSet, load_descriptors
from toolkit.spec.observation import ACTIONS, Observation
from toolkit.spec.source import SpecError

TEMPLATES = ("system.j2", "user.j2", "response.j2")
_RENDER_ERRORS = (jinja2.TemplateError, DescriptorError, ArithmeticError, TypeError, ValueError, LookupError)


def _prompt(system: str, user: str) -> list[dict[str, str]]:
    return [{"role": "system", "content": system}, {"role": "user", "content": user}]


def _completion(response: str) -> list[dict[str, str]]:
    return [{"role": "assistant", "content": response}]


@dataclass(frozen=True)
class Rendered:
    """One sample's messages; the methods give TRL's formats without rendering again."""

    system: str
    user: str
    response: str

    def prompt_messages(self) -> list[dict[str, str]]:
        return _prompt(self.system, self.user)

    def completion_messages(self) -> list[dict[str, str]]:
        return _completion(self.response)

    def messages(self) -> list[dict[str, str]]:
        """The plain conversational `messages` list: prompt then completion."""
        return self.prompt_messages() + self.completion_messages()


def _template_error(exc: BaseException) -> SpecError:
    """`templates/user.j2:12: 'intruder' is undefined`: the innermost template frame of the error."""
    if isinstance(exc, jinja2.TemplateSyntaxError):
        return SpecError(f"template syntax error: {exc.message}", exc.filename or exc.name, exc.lineno)
    file = line = None
    tb = exc.__traceback__
    while tb is not None:  # jinja rewrites template frames to carry the template's file and line
        if "__jinja_exception__" in tb.tb_frame.f_globals:
            file, line = tb.tb_frame.f_code.co_filename, tb.tb_lineno
        tb = tb.tb_next
    message = str(exc) if not isinstance(exc, jinja2.TemplateNotFound) else f"template {exc.name!r} not found"
    return SpecError(message or type(exc).__name__, file, line)


class Renderer:
    """Renders the three messages of one sample; `load_renderer` builds it."""

    def __init__(self, descriptors: DescriptorSet, templates: str | os.PathLike, parameters: dict[str, float]):
        self.descriptors, self.templates = descriptors, Path(templates)
        if not self.templates.is_dir():
            raise SpecError("templates folder not found", self.templates)
        for name in TEMPLATES:
            if not (self.templates / name).is_file():
                raise SpecError(f"template not found (a templates folder holds {', '.join(TEMPLATES)})",
                                self.templates / name)
        env = ImmutableSandboxedEnvironment(
            loader=jinja2.FileSystemLoader(str(self.templates)), undefined=jinja2.StrictUndefined,
            autoescape=False, trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=False,
            auto_reload=False)  # templates are read once: an edit mid-build cannot change later samples
        env.filters["describe"] = lambda value, name: self.describe(name, value)
        env.globals.update(describe=self.describe, parameters=dict(parameters), actions=list(ACTIONS))
        self._system, self._user, self._response = (self._guard(env.get_template, n) for n in TEMPLATES)
        self.system = self._guard(self._system.render)
        self._responses = {a: self._guard(self._response.render, action=a) for a in ACTIONS}
        for obs in probes():
            self.user_prompt(obs)

    @staticmethod
    def _guard(fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except _RENDER_ERRORS as exc:
            raise _template_error(exc) from None

    def describe(self, name: str, value: float | None) -> str:
        """The descriptor word for a value: `r.describe('intruder_distance', 300) == 'unsafe'`."""
        if isinstance(value, jinja2.Undefined):
            str(value)  # a typo such as `i.distanc_m`: StrictUndefined raises "... has no attribute ..."
        return self.descriptors.describe(name, value)

    def user_prompt(self, observation: Observation | dict[str, Any]) -> str:
        obs = observation if isinstance(observation, Observation) else Observation.model_validate(observation)
        return self._guard(self._user.render, ownship=obs.ownship, intruders=obs.intruders)

    def response(self, action: str) -> str:
        if action not in self._responses:
            raise ValueError(f"unknown action {action!r}; expected one of {', '.join(ACTIONS)}")
        return self._responses[action]

    def render(self, observation: Observation | dict[str, Any], action: str) -> Rendered:
        return Rendered(self.system, self.user_prompt(observation), self.response(action))

    def prompt_messages(self, observation: Observation | dict[str, Any]) -> list[dict[str, str]]:
        """TRL's conversational prompt: system and user messages (what a model sees at inference)."""
        return _prompt(self.system, self.user_prompt(observation))

    def completion_messages(self, action: str) -> list[dict[str, str]]:
        return _completion(self.response(action))

    def hashes(self) -> dict[str, str]:
        """sha256 of the descriptors after overrides and of every (non-hidden) file in the templates folder.

        Every file, not just the three: a template may include or import another.
        """
        files = sorted(p for p in self.templates.rglob("*") if p.is_file() and not p.name.startswith("."))
        return {"descriptors": self.descriptors.sha256,
                **{f"templates/{p.relative_to(self.templates).as_posix()}": sha256_file(p) for p in files}}


def load_renderer(descriptors: str | os.PathLike = "rulespecs/descriptors.yaml",
                  templates: str | os.PathLike = "templates", parameters: dict[str, float] | None = None,
                  overrides: dict[str, Any] | None = None) -> Renderer:
    """Load and check descriptors (with `--set`-style overrides) and templates against rule parameters."""
    parameters = dict(parameters or {})
    return Renderer(load_descriptors(descriptors, parameters, overrides), templates, parameters)
