"""The rule spec (rulespecs/*.yaml): parameters, features, ordered rules, overrides, examples.

Loading validates the schema (pydantic) and then the semantics (names, types, ids,
actions) with the line of every offending field, so a rule author sees
`rulespecs/x.yaml:42: rules[3].when: undefined name ...: 'saf_distance_m'`.
"""

from __future__ import annotations

import ast
import copy
import math
import os
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from toolkit.spec.actions import ActionSet, compile_actions
from toolkit.spec.expr import BOOL, MAX_LITERAL, MAX_NODES, NUM, ExprError, Expr, Scope, parse
from toolkit.spec.observation import Observation
from toolkit.spec.source import Source, SpecError, read_yaml, set_overrides, validate

PARAMETER_BOUND = 1e9  # |value| of a rule parameter: beyond any distance, speed or time the rules compare


MAX_INLINED = 10 * MAX_NODES  # syntax nodes of one condition with its features written out


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Parameter(_Strict):
    value: float = Field(ge=-PARAMETER_BOUND, le=PARAMETER_BOUND,
                         description="a finite number within +-1e9 (an override of it too)")
    unit: str
    description: str = ""
    source: str = ""

    @field_validator("value", mode="before")
    @classmethod
    def _numeric(cls, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError("must be a number")
        if not math.isfinite(v) or abs(v) > MAX_LITERAL:
            raise ValueError(f"must be a finite number of magnitude at most 2^53 = {MAX_LITERAL:,}, got {v!r}")
        return v


def _condition_text(v):
    """A YAML boolean (`when: true`, unquoted) is the condition `true` (or `false`)."""
    return ("true" if v else "false") if isinstance(v, bool) else v


class Feature(_Strict):
    expr: str
    description: str = ""

    _text = field_validator("expr", mode="before")(_condition_text)


class Rule(_Strict):
    id: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_.-]*$")
    when: str
    then: str
    description: str = ""

    _text = field_validator("when", mode="before")(_condition_text)


class Given(_Strict):
    """An example's observation: ownship fields and intruders, merged over `examples.defaults`."""

    ownship: dict[str, Any] = Field(default_factory=dict)
    intruders: list[dict[str, Any]] = Field(default_factory=list, max_length=2)


class Example(_Strict):
    name: str
    given: Given
    expect: str
    rule: str | None = None


class Examples(_Strict):
    defaults: dict[str, dict[str, Any]] = Field(
        default_factory=dict, description="'ownship' and 'intruder' fields merged into every case")
    cases: list[Example] = Field(default_factory=list)


class RuleSpec(_Strict):
    SET_DEFAULT: ClassVar[str] = "parameters"  # `--set safe_distance_m=800` is parameters.safe_distance_m

    name: str
    description: str = ""
    actions: Any = Field(
        None, description="names with their default meanings, or name -> {description, effect}; "
                          "checked by toolkit.spec.actions")
    hit_policy: Literal["FIRST", "UNIQUE"] = "FIRST"
    parameters: dict[str, Parameter] = Field(default_factory=dict)
    features: dict[str, Feature | str] = Field(default_factory=dict)
    rules: list[Rule] = Field(min_length=1)
    overrides: list[Rule] = Field(default_factory=list)
    examples: Examples = Field(default_factory=Examples)

    @field_validator("features", mode="before")
    @classmethod
    def _feature_texts(cls, v):
        return {k: _condition_text(x) for k, x in v.items()} if isinstance(v, dict) else v


class CompiledSpec:
    """A validated spec with its checked expressions, ready for an engine."""

    def __init__(self, spec: RuleSpec, source: Source):
        self.spec, self.source, self.file = spec, source, source.file
        self.parameters = {k: p.value for k, p in spec.parameters.items()}
        self.actions: ActionSet = compile_actions(source)
        names = self.actions.names
        # a string compared with a last_action or the selected action must be a declared action
        self.scope = Scope(self.parameters, domains={"last_action": names}, actions=self.actions.speed_exprs())
        self._sizes: dict[str, int] = {}  # feature -> its inlined size
        self.features: dict[str, Expr] = {}
        for name, feat in spec.features.items():
            text = feat if isinstance(feat, str) else feat.expr
            loc = ("features", name) if isinstance(feat, str) else ("features", name, "expr")
            if name in self.parameters or name in ("ownship", "intruders", "action"):
                raise source.error(("features", name), f"feature name {name!r} shadows a parameter or builtin")
            e = self._parse(text, loc, None)
            if e.type not in (NUM, BOOL):
                raise source.error(loc, f"a feature must be a number or a condition, got a {e.type}")
            self.features[name] = e
            self.scope.features[name] = e.type
            self._sizes[name] = self._inlined_size(e, loc)
        self.rules = self._rules("rules", spec.rules)
        self.override_scope = Scope(self.parameters, dict(self.scope.features), {"action": "string"},
                                    {"action": names, "last_action": names}, self.scope.actions)
        self.overrides = self._rules("overrides", spec.overrides, self.override_scope)
        ids = [r.id for r in spec.rules + spec.overrides]
        for i, r in enumerate(spec.rules + spec.overrides):
            if ids.index(r.id) != i:
                sect, k = ("rules", i) if i < len(spec.rules) else ("overrides", i - len(spec.rules))
                raise source.error((sect, k, "id"), f"duplicate rule id {r.id!r}")
        self.examples = [self._example(i, ex) for i, ex in enumerate(spec.examples.cases)]

    def _parse(self, text: str, loc, want, scope: Scope | None = None) -> Expr:
        try:
            return parse(text, scope or self.scope, want)
        except ExprError as exc:
            raise self.source.error(loc, str(exc)) from None

    def _rules(self, section: str, rules: list[Rule], scope: Scope | None = None) -> list[tuple[Rule, Expr]]:
        out = []
        for i, r in enumerate(rules):
            if r.then not in self.actions:
                raise self.source.error((section, i, "then"),
                                        f"action {r.then!r} is not in the action set {list(self.actions.names)}")
            e = self._parse(r.when, (section, i, "when"), BOOL, scope)
            self._inlined_size(e, (section, i, "when"))
            out.append((r, e))
        return out

    def _inlined_size(self, e: Expr, loc) -> int:
        """The size of `e` with every feature it names written out, as durable_rules and the
        analysis see it: features naming features twice over would grow it exponentially."""
        size = sum(self._sizes.get(n.id, 1) if isinstance(n, ast.Name) else 1 for n in ast.walk(e.tree))
        if size > MAX_INLINED:
            raise self.source.error(loc, f"with its features written out this has {size:,} syntax nodes "
                                         f"(at most {MAX_INLINED:,}); simplify the features it builds on")
        return size

    def _example(self, i: int, ex: Example) -> tuple[Example, Observation]:
        defaults = self.spec.examples.defaults
        given = copy.deepcopy(ex.given)
        own = {**defaults.get("ownship", {}), **given.ownship}
        intr = [{**defaults.get("intruder", {}), **x} for x in given.intruders]
        loc = ("examples", "cases", i)
        if ex.expect not in self.actions:
            raise self.source.error(loc + ("expect",), f"action {ex.expect!r} is not in the action set")
        if ex.rule is not None and ex.rule not in {r.id for r in self.spec.rules + self.spec.overrides}:
            raise self.source.error(loc + ("rule",), f"no rule with id {ex.rule!r}")
        try:
            obs = Observation.model_validate({"ownship": own, "intruders": intr})
        except Exception as exc:  # pydantic ValidationError: name the first bad field
            err = exc.errors()[0]  # type: ignore[attr-defined]
            field = ".".join(str(x) for x in err["loc"])
            raise self.source.error(loc + ("given",), f"{field}: {err['msg']}") from None
        try:
            self.check_observation(obs)
        except ValueError as exc:
            raise self.source.error(loc + ("given",), str(exc)) from None
        return ex, obs

    def check_observation(self, observation: Observation) -> None:
        """An observation's `last_action`s must be actions of this spec (or null)."""
        for who, a in [("ownship", observation.ownship), *((f"intruders[{k}]", i) for k, i in
                                                          enumerate(observation.intruders))]:
            if a.last_action is not None and a.last_action not in self.actions:
                raise ValueError(f"{who}.last_action: {a.last_action!r} is not an action of {self.file} "
                                 f"({', '.join(self.actions.names)})")


def load_rulespec(path: str | os.PathLike, overrides: dict[str, Any] | None = None) -> CompiledSpec:
    """Read, override (`--set name=value` targets parameters first), validate and check a rule spec."""
    source = read_yaml(path)
    set_overrides(source, overrides, RuleSpec)
    spec = validate(RuleSpec, source)
    return CompiledSpec(spec, source)


__all__ = ["RuleSpec", "CompiledSpec", "load_rulespec", "SpecError"]
