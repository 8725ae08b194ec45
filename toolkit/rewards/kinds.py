"""Reward component kinds: the code behind `kind:` in a reward spec.

Each kind scores one completion text against one dataset row and declares the columns it
reads and its parameters (a strict pydantic model, so a wrong parameter is a file/line error).

- `format`: the paper's r_format = (1 - Lev(y_hat, y) / max(|y_hat|, |y|))^gamma, with the
  Levenshtein distance of rapidfuzz; two empty strings are identical (1.0).
- `action`: the paper's r_action = 1[action(y_hat) = action(y)] - offset; an unparseable
  completion (no action, or two different ones) scores 0 - offset.
- `rule_consistency`: a safety reward that asks the rule engine about the stored observation.
  Let d be the engine's decision. The sampled action a scores
    `rule`        if a == d.action (the rule's final action, after overrides),
    `admissible`  if a != d.action but some rule whose condition holds (a lower-priority hit
                  under FIRST) prescribes a, and no override would change a (it keeps the
                  speed within limits): a defensible action the rule order did not pick,
    `violation`   otherwise (no firing rule supports it, or an override forbids it, such as
                  an action the shipped spec's speed-limit override replaces),
    `unparseable` if the completion names no single action.
  A row without an observation scores None (TRL leaves it out of that component's mean).
"""

from __future__ import annotations

import json
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, field_validator
from pydantic_core import PydanticCustomError
from rapidfuzz.distance import Levenshtein

from toolkit.spec.manifest import RuleSetup


def _num(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PydanticCustomError("number", "must be a number")
    return v


class _Params(BaseModel):
    """Component parameters: every float field takes a real number only (no '0.5', no true)."""

    model_config = ConfigDict(extra="forbid")

    @field_validator("*", mode="before")
    @classmethod
    def _numbers(cls, v, info):
        return _num(v) if cls.model_fields[info.field_name].annotation is float else v


class Kind:
    """Base: `Params` validated from YAML, `columns` read from the dataset, `score` one completion."""

    name: ClassVar[str]
    Params: ClassVar[type[BaseModel]] = _Params
    columns: ClassVar[tuple[str, ...]] = ()

    def __init__(self, params: BaseModel, context: "Context"):
        self.params, self.context = params, context

    def score(self, text: str, row: dict[str, Any]) -> float | None:
        raise NotImplementedError


class Context:
    """What kinds share: the action parser and a lazily built rule engine."""

    def __init__(self, parser, rules: RuleSetup):
        self.parser, self.rules = parser, rules
        self._engine = None
        self._decisions: dict[str, Any] = {}

    @property
    def engine(self):
        if self._engine is None:
            from toolkit.rules import load_rules
            self._engine = load_rules(self.rules)
        return self._engine

    def __getstate__(self):  # compiled rule code does not pickle; rebuild it on the other side
        return {**self.__dict__, "_engine": None, "_decisions": {}}


class FormatParams(_Params):
    gamma: float = Field(1.0, description="sensitivity to formatting deviations, in [1, inf)")
    strip: bool = Field(True, description="compare with leading/trailing whitespace removed")

    @field_validator("gamma")
    @classmethod
    def _g(cls, v):
        if v < 1:
            raise PydanticCustomError("range", "gamma must be >= 1 (the paper's range [1, inf))")
        return v


class Format(Kind):
    name = "format"
    Params = FormatParams
    columns = ("target",)

    def score(self, text, row):
        target = row.get("target")
        if target is None:
            return None
        a, b = (text.strip(), target.strip()) if self.params.strip else (text, target)
        longest = max(len(a), len(b))
        similarity = 1.0 if longest == 0 else 1.0 - Levenshtein.distance(a, b) / longest
        return similarity ** self.params.gamma


class ActionParams(_Params):
    offset: float = Field(0.5, description="subtracted from the indicator; 0.5 centres it on zero")


class Action(Kind):
    name = "action"
    Params = ActionParams
    columns = ("action",)

    def score(self, text, row):
        want = row.get("action")
        if want is None and row.get("target") is not None:
            want = self.context.parser(row["target"])
        if want is None:
            return None
        got = self.context.parser(text)
        return float(got is not None and got == str(want).lower()) - self.params.offset


class RuleParams(_Params):
    rule: float = 0.5
    admissible: float = 0.0
    violation: float = -0.5
    unparseable: float = -0.5


class RuleConsistency(Kind):
    name = "rule_consistency"
    Params = RuleParams
    columns = ("observation",)

    def verdict(self, action: str | None, observation) -> str:
        """'rule', 'admissible', 'violation' or 'unparseable' for one action and observation."""
        if action is None:
            return "unparseable"
        decision, hits, allowed = self._facts(observation)
        if action == decision.action:
            return "rule"
        if action in hits and action in allowed:
            return "admissible"
        return "violation"

    def _facts(self, observation):
        from toolkit.spec.observation import Observation

        key = observation if isinstance(observation, str) else json.dumps(observation, sort_keys=True, default=str)
        cache = self.context._decisions
        if key not in cache:
            obs = Observation.model_validate_json(observation) if isinstance(observation, str) \
                else Observation.model_validate(observation)
            engine = self.context.engine
            decision = engine.decide(obs)
            hit_actions = {engine.rule_actions[engine.rule_ids.index(r)] for r in engine.hits(obs)}
            allowed = {a for a in self.context.parser.vocabulary if not _overridden(engine, obs, a)}
            if len(cache) > 65536:
                cache.clear()
            cache[key] = (decision, hit_actions, allowed)
        return cache[key]

    def score(self, text, row):
        observation = row.get("observation")
        if observation is None:
            return None
        return float(getattr(self.params, self.verdict(self.context.parser(text), observation)))


def _overridden(engine, observation, action: str) -> bool:
    """Whether one of the spec's overrides would replace `action` for this observation:
    the native engine's own override step, so the safety reward and the labels agree."""
    return engine.override(observation, action) is not None


KINDS: dict[str, type[Kind]] = {k.name: k for k in (Format, Action, RuleConsistency)}

__all__ = ["KINDS", "Kind", "Context", "Format", "Action", "RuleConsistency"]
