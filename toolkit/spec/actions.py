"""The action vocabulary of a rule spec: names, prompt text and what each action does.

A rule spec declares its actions (README, "Writing a rule spec"):

    actions:
      speed_up:  {description: increase the speed, speed_steps: 1}
      keep:      {description: keep the current speed, speed_steps: 0}
      climb:     {description: climb 30 m, speed_steps: 0, altitude_change_m: 30}

or lists names whose meanings are the documented defaults (toolkit/spec/actions.yaml). The
order is the order prompts list them. Every layer reads this one declaration: the engines'
action codes, the simulator's speed and altitude targets, the prompts, the reward parser,
the LLM policy's candidates and the metrics, so no action name lives in Python.

The speed an action leads to, before the simulator clips it to the configuration's range, is
    v + (speed_steps * accel_mps2 * decision_interval_s + speed_change_mps)
(`speed_delta`), written once here: conditions read it as `next_speed(action)` (the
condition-language text of `Action.speed_expr` is the same arithmetic, in the same order, so
both give the same float), templates as `next_speed.<name>`.
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from toolkit.spec.source import Source, SpecError, read_yaml

NAME = re.compile(r"[a-z][a-z0-9_]*")  # lower case: answers are read case-insensitively
MAX_ACTIONS = 16
BOUNDS = {"speed_steps": 10.0, "speed_change_mps": 50.0, "altitude_change_m": 500.0}
DEFAULTS_FILE = Path(__file__).with_name("actions.yaml")


def speed_delta(speed_steps, speed_change_mps, accel_mps2, decision_interval_s):
    """The speed change one action asks for (floats or numpy arrays alike)."""
    return speed_steps * accel_mps2 * decision_interval_s + speed_change_mps


class ActionSpec(BaseModel):
    """One entry of the mapping form."""

    model_config = ConfigDict(extra="forbid")

    description: str = Field(min_length=1, max_length=300, description="what the prompts say the action does")
    speed_steps: float | None = Field(None, description="target speed moves by this many accel * interval steps")
    speed_change_mps: float | None = Field(None, description="target speed moves by this many m/s")
    altitude_change_m: float = Field(0.0, description="target altitude moves by this many metres")

    @field_validator("description")
    @classmethod
    def _one_line(cls, v: str) -> str:
        if "\n" in v or not v.strip():
            raise ValueError("a description is one non-blank line of prompt text")
        return v

    @field_validator("speed_steps", "speed_change_mps", "altitude_change_m", mode="before")
    @classmethod
    def _bounded(cls, v, info):
        if v is None and info.field_name != "altitude_change_m":
            return v
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise ValueError("must be a finite number")
        bound = BOUNDS[info.field_name]
        if abs(v) > bound:
            raise ValueError(f"must be within [-{bound:g}, {bound:g}]")
        return v


@dataclass(frozen=True)
class Action:
    name: str
    description: str
    speed_steps: float
    speed_change_mps: float
    altitude_change_m: float

    @property
    def neutral(self) -> bool:
        """Changes nothing: the drone keeps its speed and altitude."""
        return self.speed_steps == 0 and self.speed_change_mps == 0 and self.altitude_change_m == 0

    def next_speed(self, speed_mps: float, accel_mps2: float, decision_interval_s: float) -> float:
        return speed_mps + speed_delta(self.speed_steps, self.speed_change_mps, accel_mps2, decision_interval_s)

    def speed_expr(self) -> str:
        """`next_speed(<this action>)` in the condition language, the arithmetic of next_speed."""
        v = "ownship.speed_mps"
        if self.speed_steps:
            k = abs(self.speed_steps)
            step = "ownship.accel_mps2 * decision_interval_s" if k == 1 else \
                f"{_num(k)} * ownship.accel_mps2 * decision_interval_s"
            return f"{v} {'+' if self.speed_steps > 0 else '-'} {step}"
        if self.speed_change_mps:
            return f"{v} {'+' if self.speed_change_mps > 0 else '-'} {_num(abs(self.speed_change_mps))}"
        return v

    def template_data(self) -> Mapping[str, Any]:
        """What templates see: a read-only mapping (name, description, the effect)."""
        return MappingProxyType({"name": self.name, "description": self.description,
                                 "speed_steps": self.speed_steps, "speed_change_mps": self.speed_change_mps,
                                 "altitude_change_m": self.altitude_change_m})


def _num(x: float) -> str:
    return repr(int(x)) if float(x).is_integer() else repr(float(x))


class ActionSet:
    """The declared actions, in prompt order, and the file that declared them."""

    def __init__(self, actions: list[Action], file: str):
        self.actions, self.file = tuple(actions), str(file)
        self.names: tuple[str, ...] = tuple(a.name for a in actions)
        self._by_name = {a.name: a for a in actions}

    def __iter__(self):
        return iter(self.actions)

    def __len__(self) -> int:
        return len(self.actions)

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> Action:
        try:
            return self._by_name[name]
        except KeyError:
            raise ValueError(f"unknown action {name!r}; {self.file} declares {', '.join(self.names)}") from None

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ActionSet) and self.actions == other.actions

    def __hash__(self) -> int:
        return hash(self.actions)

    def index(self, name: str) -> int:
        return self.names.index(self[name].name)

    @property
    def neutral(self) -> str | None:
        """The first action that changes nothing (a drone's `last_action` before its first
        decision, and what a constant-speed baseline flies); None if there is none."""
        return next((a.name for a in self.actions if a.neutral), None)

    def template_data(self) -> tuple[Mapping[str, Any], ...]:
        return tuple(a.template_data() for a in self.actions)

    def next_speeds(self, speed_mps: float, accel_mps2: float, decision_interval_s: float) -> Mapping[str, float]:
        return MappingProxyType({a.name: a.next_speed(speed_mps, accel_mps2, decision_interval_s)
                                 for a in self.actions})

    def speed_exprs(self) -> dict[str, str]:
        return {a.name: a.speed_expr() for a in self.actions}


def _entry(source: Source, loc: tuple, name: str, data: Any) -> Action:
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise source.error(loc, f"an action name is a lower-case identifier (letters, digits, _), got {name!r}")
    try:
        spec = ActionSpec.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = "unknown field (an action has description, speed_steps or speed_change_mps, altitude_change_m)" \
            if err["type"] == "extra_forbidden" else err["msg"]
        raise source.error(loc + tuple(err["loc"]), msg) from None
    if (spec.speed_steps is None) == (spec.speed_change_mps is None):
        raise source.error(loc, "give exactly one of speed_steps and speed_change_mps")
    return Action(name, spec.description, float(spec.speed_steps or 0.0), float(spec.speed_change_mps or 0.0),
                  float(spec.altitude_change_m))


def _mapping(source: Source, loc: tuple, data: dict) -> list[Action]:
    return [_entry(source, loc + (name,), name, value) for name, value in data.items()]


def default_actions() -> dict[str, Action]:
    """The documented meanings of the list form, by name (toolkit/spec/actions.yaml)."""
    source = read_yaml(DEFAULTS_FILE)
    return {a.name: a for a in _mapping(source, (), source.data)}


def default_action_set() -> ActionSet:
    """Every default action, in the defaults file's order: the vocabulary of a spec that
    declares no `actions:`, and of a policy that declares none."""
    return ActionSet(list(default_actions().values()), str(DEFAULTS_FILE))


def compile_actions(source: Source, loc: tuple = ("actions",)) -> ActionSet:
    """The `actions:` of a spec: absent (the defaults, in their order), a list of default
    names, or the mapping form. Errors name the file, the line and the entry."""
    data = source.data.get(loc[0]) if isinstance(source.data, dict) else None
    defaults = default_actions()
    if data is None:
        return default_action_set()
    elif isinstance(data, list):
        actions = []
        for k, name in enumerate(data):
            if not isinstance(name, str) or name not in defaults:
                raise source.error(loc + (k,), f"{name!r} has no default meaning (the list form knows "
                                   f"{', '.join(defaults)}); declare it in the mapping form: "
                                   f"`{name}: {{description: ..., speed_steps: ...}}`")
            if name in data[:k]:
                raise source.error(loc + (k,), f"duplicate action {name!r}")
            actions.append(defaults[name])
    elif isinstance(data, dict):
        actions = _mapping(source, loc, data)
    else:
        raise source.error(loc, "expected a list of action names or a mapping name -> {description, ...}")
    if not actions:
        raise source.error(loc, "declare at least one action")
    if len(actions) > MAX_ACTIONS:
        raise source.error(loc, f"{len(actions)} actions; at most {MAX_ACTIONS}")
    return ActionSet(actions, source.file)


def check_vocabulary(actions: ActionSet, other: ActionSet, what: str) -> None:
    """Refuse two vocabularies that differ (say a policy's and another's in one episode)."""
    if actions != other:
        raise SpecError(f"{what}: the actions of {other.file} ({', '.join(other.names)}) differ from those of "
                        f"{actions.file} ({', '.join(actions.names)})", other.file)


__all__ = ["Action", "ActionSet", "ActionSpec", "compile_actions", "check_vocabulary", "default_action_set",
           "default_actions",
           "speed_delta", "DEFAULTS_FILE"]
