"""Prompts rendered from an observation: descriptors + Jinja templates + rule parameters.

Templates (templates/system.j2, user.j2, response.j2) run in the sandbox of
toolkit.prompts.sandbox with StrictUndefined: they receive plain immutable data, call nothing
but `describe` (and their own macros), read no file outside their folder and are bounded in
output, values and work; a typo is an error, not an empty string. Every such error names the
template file and line; loading renders probe observations (toolkit.prompts.probes) and every
action's response so they surface before any simulation starts.

The target determines the label: loading refuses a response.j2 under which two actions give the
same text, or an action's text that the reward parser does not read back as that action (by
default the parser of the reward spec's default pattern; a caller that knows the model's
reward spec passes its parser).

Whitespace: `trim_blocks` and `lstrip_blocks` let `{% ... %}` tags sit on their own lines
without leaving blank ones, and `keep_trailing_newline=False` drops the newline that ends each
file, so a message carries no trailing newline (the response is exactly
"The recommended action is: Hold.", and chat templates add their own separators).

Output depends only on the observation, the action and the files as loaded: the system
prompt sees only `parameters` (the rule parameters), `actions` and `describe`, so it is
rendered once; the response sees `action` (the action's name) as well and is rendered once
per action; the user prompt sees `ownship`, `intruders` (closest first) and `next_speed` as well.

`actions` are the rule spec's declared actions in order, each a read-only mapping with
`name`, `description` and its effect (`speed_steps`, `speed_change_mps`, `altitude_change_m`);
`next_speed` maps each action's name to the target speed it asks for from this ownship
(toolkit.spec.actions: the quantity the rule spec's `next_speed(...)` reads). A template that
cannot render the spec's actions (it names an action the spec lacks) is refused at load,
naming the template and the rule spec.
"""

from __future__ import annotations

import contextvars
import os
from types import MappingProxyType
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2

from toolkit.files import sha256_file
from toolkit.prompts import sandbox
from toolkit.prompts.probes import probes
from toolkit.spec.actions import ActionSet, default_action_set
from toolkit.spec.descriptors import DescriptorError, DescriptorSet, load_descriptors
from toolkit.spec.observation import Observation
from toolkit.spec.rewards import ActionParser, ParserSpec
from toolkit.spec.source import SpecError

TEMPLATES = ("system.j2", "user.j2", "response.j2")
_RENDER_ERRORS = (jinja2.TemplateError, DescriptorError, ArithmeticError, TypeError, ValueError, LookupError,
                  RecursionError, MemoryError)


_ON_DESCRIBE: contextvars.ContextVar = contextvars.ContextVar("on_describe", default=None)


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


def _template_error(exc: BaseException, file: str | os.PathLike | None = None) -> SpecError:
    """`templates/user.j2:12: 'intruder' is undefined`: the innermost template frame of the error
    (`file` when no template frame is on the stack, e.g. an error while compiling)."""
    if isinstance(exc, jinja2.TemplateSyntaxError):
        return SpecError(f"template syntax error: {exc.message}", exc.filename or exc.name or file, exc.lineno)
    line = None
    tb = exc.__traceback__
    while tb is not None:  # jinja rewrites template frames to carry the template's file and line
        if "__jinja_exception__" in tb.tb_frame.f_globals:
            file, line = tb.tb_frame.f_code.co_filename, tb.tb_lineno
        tb = tb.tb_next
    if isinstance(exc, jinja2.TemplateNotFound):
        message = f"template {exc.name!r} not found"
    elif isinstance(exc, RecursionError):
        message = "the template nests too deeply"
    elif isinstance(exc, MemoryError):
        message = "out of memory while rendering"
    else:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return SpecError(message, file, line)


def default_parser(actions: ActionSet | None = None) -> ActionParser:
    """The reward parser of a reward spec that declares none: the default pattern over the
    actions (default: the documented default vocabulary)."""
    return ActionParser(ParserSpec().pattern, list((actions or default_action_set()).names))


class Renderer:
    """Renders the three messages of one sample; `load_renderer` builds it."""

    def __init__(self, descriptors: DescriptorSet, templates: str | os.PathLike, parameters: dict[str, float],
                 parser: ActionParser | None = None, actions: ActionSet | None = None):
        self.descriptors, self.templates = descriptors, Path(templates)
        self.actions = actions = actions or default_action_set()
        self._interval = parameters.get("decision_interval_s")
        if not self.templates.is_dir():
            raise SpecError("templates folder not found", self.templates)
        for name in TEMPLATES:
            if not (self.templates / name).is_file():
                raise SpecError(f"template not found (a templates folder holds {', '.join(TEMPLATES)})",
                                self.templates / name)

        def describe(name: str, value: float | None) -> str:
            return self.describe(name, value)

        self.environment = env = sandbox.Sandbox(self.templates, {"describe": describe},
                                                 {"parameters": dict(parameters),
                                                  "actions": sandbox.freeze(actions.template_data())})
        env.filters["describe"] = sandbox.bounded_filter(lambda value, name: self.describe(name, value))
        sandbox.check_includes(env, TEMPLATES, lambda name: self._load(
            name, lambda: env.parse(env.loader.get_source(env, name)[0], name, str(self.templates / name))))
        self._system, self._user, self._response = (self._load(n, lambda: env.get_template(n)) for n in TEMPLATES)
        try:
            self.system = self._render(self._system)
            self._responses = {a: self._render(self._response, action=sandbox.freeze(a)) for a in actions.names}
            for obs in probes():
                self.user_prompt(obs)
        except SpecError as exc:
            raise SpecError(f"{exc.message} (the templates cannot render the actions of {actions.file}: "
                            f"{', '.join(actions.names)})", exc.file, exc.line, exc.field) from None
        self.check_responses(parser or default_parser(actions))

    def _load(self, name: str, load):
        """`load()` (a parse or compile of template `name`), its errors naming the file."""
        try:
            return load()
        except SpecError:
            raise
        except _RENDER_ERRORS as exc:
            raise _template_error(exc, self.templates / name) from None

    @staticmethod
    def _render(template: jinja2.Template, **variables) -> str:
        try:
            return sandbox.render(template, **variables)
        except SpecError:
            raise
        except _RENDER_ERRORS as exc:
            raise _template_error(exc, template.filename) from None

    def check_responses(self, parser: ActionParser) -> dict[str, str]:
        """Every action's response is its own text and reads back as that action (else a model
        trained on the targets could not be scored, or every target would name one action); the
        responses by action. Loading checks them against the default parser, a scorer against its
        model's own reward spec."""
        where = self.templates / "response.j2"
        actions_of: dict[str, list[str]] = {}
        for action, text in self._responses.items():
            actions_of.setdefault(text, []).append(action)
        for text, actions in actions_of.items():
            if len(actions) > 1:
                raise SpecError(f"actions {' and '.join(map(repr, actions))} of {self.actions.file} render the "
                                f"same response {text!r}: the target must determine the action", where)
        for action, text in self._responses.items():
            read = parser(text)
            if read != action:
                raise SpecError(f"the response for {action!r} ({text!r}, an action of {self.actions.file}) reads "
                                f"back as {'no single action' if read is None else repr(read)} with the reward "
                                f"parser{' of ' + parser.file if parser.file else ''} "
                                f"(pattern {parser.source_pattern!r})", where)
        return dict(self._responses)

    def describe(self, name: str, value: float | None) -> str:
        """The descriptor word for a value: `r.describe('intruder_distance', 300) == 'unsafe'`."""
        if isinstance(value, jinja2.Undefined):
            str(value)  # a typo such as `i.distanc_m`: StrictUndefined raises "... has no attribute ..."
        on_describe = _ON_DESCRIBE.get()
        if on_describe is not None:
            value = on_describe(name, value)  # a traced value's plain number
        return self.descriptors.describe(name, value)

    def traced_user_prompt(self, ownship, intruders, on_describe) -> str:
        """The user prompt of access-tracking data (toolkit.prompts.check): the same template in the
        same sandbox, every `describe` call reported to `on_describe(name, value)`, which returns the
        value to describe."""
        token = _ON_DESCRIBE.set(on_describe)
        speeds = {} if self._interval is None else {"next_speed": MappingProxyType(dict(  # traced arithmetic
            self.actions.next_speeds(ownship["speed_mps"], ownship["accel_mps2"], self._interval)))}
        try:
            return self._render(self._user, ownship=ownship, intruders=intruders, **speeds)
        finally:
            _ON_DESCRIBE.reset(token)

    def user_prompt(self, observation: Observation | dict[str, Any]) -> str:
        obs = observation if isinstance(observation, Observation) else Observation.model_validate(observation)
        data = sandbox.freeze(obs)
        own = obs.ownship
        speeds = {} if self._interval is None else \
            {"next_speed": sandbox.freeze(self.actions.next_speeds(own.speed_mps, own.accel_mps2, self._interval))}
        return self._render(self._user, ownship=data["ownship"], intruders=data["intruders"], **speeds)

    def response(self, action: str) -> str:
        if action not in self._responses:
            raise ValueError(f"unknown action {action!r}; expected one of {', '.join(self.actions.names)}")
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

        Every file, not just the three: a template may include or import another. Only files
        inside the folder: a symlink out of it is never read (the loader refuses it too).
        """
        files = self.environment.loader.files()
        return {"descriptors": self.descriptors.sha256,
                **{f"templates/{p.relative_to(self.templates).as_posix()}": sha256_file(p) for p in files}}


def load_renderer(descriptors: str | os.PathLike = "rulespecs/descriptors.yaml",
                  templates: str | os.PathLike = "templates", parameters: dict[str, float] | None = None,
                  overrides: dict[str, Any] | None = None, parser: ActionParser | None = None,
                  actions: ActionSet | None = None) -> Renderer:
    """Load and check descriptors (with `--set`-style overrides) and templates against rule
    parameters and the rule spec's actions (default: the documented default vocabulary), and
    the responses against the reward `parser` (default: `default_parser(actions)`)."""
    parameters = dict(parameters or {})
    return Renderer(load_descriptors(descriptors, parameters, overrides, actions), templates, parameters, parser,
                    actions)
