"""The reward spec (rulespecs/rewards.yaml): an action parser and weighted reward components.

The GRPO reward of the paper is r = lambda_f * r_format + lambda_a * r_action. Each term is a
*component*: a `kind` (the code that scores one completion, see toolkit.rewards.kinds), its
`params` and its `weight` (the lambda, passed to TRL as `reward_weights`). A new component that
reuses an existing kind with other parameters is a YAML edit only.

The parser states how an action is read from a completion: a regex `pattern` in which
`{actions}` stands for the alternation of the vocabulary, matched case-insensitively. The
vocabulary is the rule spec's `actions` (the file named by `rulespec`), so the parser and the
rules cannot drift apart. A completion naming two *different* actions is unparseable; naming
the same action twice is not.

Loading checks everything with the file and line of the offending field:
`rulespecs/rewards.yaml:31: components[1].weight: must be a number (got 'high')`.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator
from pydantic_core import PydanticCustomError

from toolkit.spec.rules import load_rulespec
from toolkit.spec.source import Source, SpecError, read_yaml, validate


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _number(v: Any) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PydanticCustomError("number", "must be a number")
    return v


class ParserSpec(_Strict):
    pattern: str = Field(r"\b(?P<action>{actions})\b",
                         description="regex; '{actions}' is replaced by the vocabulary joined by '|'; "
                                     "the group 'action' (or the first group, or the whole match) is the action")
    vocabulary: list[str] | None = Field(None, description="actions to recognise; default: the rule spec's actions")
    aliases: dict[str, str] = Field(default_factory=dict,
                                    description="other words read as an action, e.g. {maintain: hold}")


class ComponentSpec(_Strict):
    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
                      description="identifier; TRL logs the component as rewards/<name>/mean")
    kind: str
    weight: float
    params: dict[str, Any] = Field(default_factory=dict)
    description: str = ""

    @field_validator("weight", mode="before")
    @classmethod
    def _numeric(cls, v):
        return _number(v)


class RewardSpec(_Strict):
    name: str
    description: str = ""
    rulespec: str = Field(description="rule spec path, relative to this file (action vocabulary, rule engine)")
    parser: ParserSpec = Field(default_factory=ParserSpec)
    components: list[ComponentSpec] = Field(min_length=1)


class ActionParser:
    """Reads the one action a completion names; `None` when it names none or two different ones."""

    def __init__(self, pattern: str, vocabulary: list[str], aliases: dict[str, str] | None = None):
        self.vocabulary = [v.lower() for v in vocabulary]
        self.aliases = {k.lower(): v.lower() for k, v in (aliases or {}).items()}
        words = sorted(set(self.vocabulary) | set(self.aliases), key=len, reverse=True)
        self.source_pattern = pattern
        self.regex = re.compile(pattern.replace("{actions}", "|".join(re.escape(w) for w in words)), re.IGNORECASE)

    def _word(self, m: re.Match) -> str:
        if "action" in self.regex.groupindex:
            return m.group("action")
        return m.group(1) if self.regex.groups else m.group(0)

    def findall(self, text: str) -> list[str]:
        """Every action named, in order, as canonical (lower-case vocabulary) words."""
        out = []
        for m in self.regex.finditer(text or ""):
            word = (self._word(m) or "").lower()
            word = self.aliases.get(word, word)
            if word in self.vocabulary:
                out.append(word)
        return out

    def __call__(self, text: str) -> str | None:
        found = set(self.findall(text))
        return found.pop() if len(found) == 1 else None

    def responses(self, template: str) -> dict[str, str]:
        """The response text for every action, made from one response (e.g. the target) by replacing
        the action it names, keeping its capitalisation: 'The recommended action is: Hold.' ->
        {'accelerate': '... Accelerate.', 'hold': '... Hold.', 'decelerate': '... Decelerate.'}."""
        matches = [m for m in self.regex.finditer(template)
                   if self.aliases.get(self._word(m).lower(), self._word(m).lower()) in self.vocabulary]
        if not matches:
            raise ValueError(f"the response {template!r} names no action the parser knows")
        group = "action" if "action" in self.regex.groupindex else (1 if self.regex.groups else 0)
        out = {}
        for action in self.vocabulary:
            text, shift = template, 0
            for m in matches:
                a, b = m.span(group)
                old = m.group(group)
                new = action.upper() if old.isupper() else action.capitalize() if old[:1].isupper() else action
                text = text[:a + shift] + new + text[b + shift:]
                shift += len(new) - (b - a)
            out[action] = text
        return out


class CompiledRewardSpec:
    """A validated reward spec: the parser, the rule spec path and the components (params checked)."""

    def __init__(self, spec: RewardSpec, source: Source):
        from toolkit.rewards.kinds import KINDS  # the kind registry lives with the reward code

        self.spec, self.source, self.file = spec, source, source.file
        self.rulespec_path = (Path(source.file).parent / spec.rulespec).resolve()
        try:
            rulespec = load_rulespec(self.rulespec_path)
        except SpecError as exc:
            raise source.error(("rulespec",), f"the rule spec does not load: {exc}") from None
        self.actions = list(rulespec.spec.actions)
        vocab = spec.parser.vocabulary or self.actions
        for i, v in enumerate(vocab):
            if v.lower() not in self.actions:
                raise source.error(("parser", "vocabulary", i),
                                   f"{v!r} is not an action of the rule spec {self.actions}")
        for k, v in spec.parser.aliases.items():
            if v.lower() not in self.actions:
                raise source.error(("parser", "aliases", k), f"alias target {v!r} is not an action {self.actions}")
        if "{actions}" not in spec.parser.pattern:
            raise source.error(("parser", "pattern"), "the pattern must contain '{actions}'")
        try:
            self.parser = ActionParser(spec.parser.pattern, vocab, spec.parser.aliases)
        except re.error as exc:
            raise source.error(("parser", "pattern"), f"not a valid regex: {exc}") from None
        self.components = []
        names = set()
        for i, c in enumerate(spec.components):
            if c.name in names:
                raise source.error(("components", i, "name"), f"duplicate component name {c.name!r}")
            names.add(c.name)
            if c.kind not in KINDS:
                raise source.error(("components", i, "kind"), f"unknown kind {c.kind!r} (known: {', '.join(KINDS)})")
            kind = KINDS[c.kind]
            sub = Source(c.params, _sub_lines(source, ("components", i, "params")), source.file)
            try:
                params = validate(kind.Params, sub)
            except SpecError as exc:  # re-prefix the field with the component's path
                field = f"components[{i}].params" + (f".{exc.field}" if exc.field else "")
                raise SpecError(exc.message, exc.file, exc.line, field) from None
            self.components.append((c, kind, params))

    @property
    def weights(self) -> list[float]:
        return [float(c.weight) for c, _, _ in self.components]

    @property
    def columns(self) -> dict[str, list[str]]:
        """Dataset columns each component reads: {column: [component names]}."""
        out: dict[str, list[str]] = {}
        for c, kind, _ in self.components:
            for col in kind.columns:
                out.setdefault(col, []).append(c.name)
        return out


def _sub_lines(source: Source, prefix: tuple) -> dict:
    """The line map of a sub-mapping, re-rooted so errors inside it still name the right line."""
    n = len(prefix)
    lines = {loc[n:]: line for loc, line in source.lines.items() if loc[:n] == prefix}
    lines.setdefault((), source.line(prefix))
    return lines


def load_rewardspec(path: str | os.PathLike, overrides: dict[str, Any] | None = None) -> CompiledRewardSpec:
    """Read, override and check a reward spec. `--set` keys name a component first:
    `format.weight=2`, `format.gamma=3` (a param), or a top-level field (`parser.pattern=...`)."""
    source = read_yaml(path)
    for key, value in (overrides or {}).items():
        _override(source, key, value)
    spec = validate(RewardSpec, source)
    compiled = CompiledRewardSpec(spec, source)
    return compiled


def _override(source: Source, key: str, value: Any) -> None:
    parts = key.split(".")
    data = source.data
    comps = data.get("components") if isinstance(data, dict) else None
    byname = {c.get("name"): c for c in comps or [] if isinstance(c, dict)}
    if parts[0] in byname and len(parts) == 2:
        comp = byname[parts[0]]
        if parts[1] in ComponentSpec.model_fields:
            comp[parts[1]] = value
        else:
            comp.setdefault("params", {})[parts[1]] = value
        return
    node = data
    for part in parts[:-1]:
        if not isinstance(node, dict) or part not in node:
            raise SpecError(f"--set {key}: no such field or component", source.file, None, key)
        node = node[part]
    if not isinstance(node, dict):
        raise SpecError(f"--set {key}: no such field", source.file, None, key)
    node[parts[-1]] = value


__all__ = ["ActionParser", "CompiledRewardSpec", "ComponentSpec", "RewardSpec", "load_rewardspec"]
