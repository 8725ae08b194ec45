"""A reward spec checked against the kind registry: each component's kind exists and its
`params` validate against the kind's own model (errors name the file, line and field).

The spec models (toolkit.spec.rewards) hold what the file says; this compiled layer, which owns
the kinds, is where a component meets the code that scores it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import regex

from toolkit.rewards.kinds import KINDS
from toolkit.spec.rewards import ActionParser, ParserTimeout, RewardSpec
from toolkit.spec.rules import load_rulespec
from toolkit.spec.source import Source, SpecError, read_yaml, set_overrides, validate


class CompiledRewardSpec:
    """A validated reward spec: the parser, the rule spec path and the components (params checked)."""

    def __init__(self, spec: RewardSpec, source: Source):
        self.spec, self.source, self.file = spec, source, source.file
        self.rulespec_path = (Path(source.file).parent / spec.rulespec).resolve()
        try:
            rulespec = load_rulespec(self.rulespec_path)
        except SpecError as exc:
            raise source.error(("rulespec",), f"the rule spec does not load: {exc}") from None
        self.actions = list(rulespec.actions.names)
        declared = f"{rulespec.file} declares {', '.join(self.actions)}"
        vocab = spec.parser.vocabulary or self.actions
        for i, v in enumerate(vocab):
            if v.lower() not in self.actions:
                raise source.error(("parser", "vocabulary", i), f"{v!r} is not an action of the rule spec ({declared})")
        unread = [a for a in self.actions if a not in {v.lower() for v in vocab}]
        if unread:
            raise source.error(("parser", "vocabulary"), f"the parser cannot read {', '.join(unread)}, "
                                                         f"actions of the rule spec ({declared})")
        for k, v in spec.parser.aliases.items():
            if v.lower() not in self.actions:
                raise source.error(("parser", "aliases", k), f"alias target {v!r} is not an action ({declared})")
        if "{actions}" not in spec.parser.pattern:
            raise source.error(("parser", "pattern"), "the pattern must contain '{actions}'")
        try:
            self.parser = ActionParser(spec.parser.pattern, vocab, spec.parser.aliases, source.file)
            self.parser.probe()
        except regex.error as exc:
            raise source.error(("parser", "pattern"), f"not a valid regex: {exc}") from None
        except ParserTimeout as exc:
            raise source.error(("parser", "pattern"), str(exc)) from None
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
    set_overrides(source, overrides, RewardSpec)
    return CompiledRewardSpec(validate(RewardSpec, source), source)


__all__ = ["CompiledRewardSpec", "load_rewardspec"]
