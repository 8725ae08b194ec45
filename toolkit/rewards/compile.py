"""A reward spec compiled into TRL reward functions.

`compile_rewards(path).funcs` is the list GRPOTrainer takes as `reward_funcs`, and
`.weights` its `GRPOConfig.reward_weights`, so TRL logs every component on its own
(`rewards/<name>/mean`) and sums them with the spec's weights (the paper's lambdas).
"""

from __future__ import annotations

import os
from typing import Any, Sequence

from toolkit.rewards.kinds import Context, Kind
from toolkit.spec.manifest import RuleSetup
from toolkit.rewards.spec import CompiledRewardSpec, load_rewardspec


def completion_text(completion: Any) -> str:
    """The text of one completion: a plain string, one message, or a list of messages
    (conversational; the assistant turns are joined)."""
    if completion is None:
        return ""
    if isinstance(completion, str):
        return completion
    if isinstance(completion, dict):
        return str(completion.get("content") or "")
    parts = [m for m in completion if isinstance(m, dict)]
    assistant = [m for m in parts if m.get("role", "assistant") == "assistant"] or parts
    return "".join(str(m.get("content") or "") for m in assistant)


class RewardFunction:
    """One component as a TRL reward function: `f(prompts, completions, completion_ids=None, **columns)`.

    Reads the component's columns (target, action, observation) from the keyword arguments
    GRPOTrainer passes (every other dataset column) and returns one float or None each."""

    def __init__(self, name: str, kind: Kind, weight: float):
        self.__name__ = self.name = name
        self.kind, self.weight = kind, weight

    def __call__(self, prompts: Sequence | None = None, completions: Sequence | None = None,
                 completion_ids: Sequence | None = None, **kwargs) -> list[float | None]:
        completions = list(completions or [])
        n = len(completions)
        for col in self.kind.columns:
            if col not in kwargs and not (col == "action" and "target" in kwargs):
                given = sorted(k for k in kwargs if k not in ("trainer_state", "log_metric", "log_extra",
                                                              "environments"))
                raise ValueError(f"reward {self.name!r} ({self.kind.name}) needs the dataset column {col!r}; "
                                 f"got columns {given}")
        cols = {c: kwargs[c] for c in ("target", "action", "observation") if c in kwargs}
        return [self.kind.score(completion_text(completions[i]), {c: v[i] for c, v in cols.items()})
                for i in range(n)]

    def __repr__(self) -> str:
        return f"RewardFunction({self.name!r}, kind={self.kind.name!r}, weight={self.weight})"


class RewardSet:
    """The compiled spec: `funcs` and `weights` for TRL, `score` for one completion (the CLI)."""

    def __init__(self, compiled: CompiledRewardSpec, rules: RuleSetup | None = None):
        self.spec = compiled
        self.parser = compiled.parser
        self.context = Context(compiled.parser, rules or RuleSetup(path=compiled.rulespec_path))
        self.funcs = [RewardFunction(c.name, kind(params, self.context), float(c.weight))
                      for c, kind, params in compiled.components]
        self.weights = [f.weight for f in self.funcs]
        self.names = [f.name for f in self.funcs]
        self.columns = compiled.columns

    def score(self, completion: Any, **row) -> dict[str, Any]:
        """Each component's value, its weighted value and the total (None components count 0,
        as TRL's nansum does)."""
        out: dict[str, Any] = {"components": {}, "total": 0.0,
                               "parsed_action": self.parser(completion_text(completion))}
        row = {"target": None, "action": None, "observation": None, **row}
        for f in self.funcs:
            value = f(prompts=[None], completions=[completion], **{k: [v] for k, v in row.items()})[0]
            weighted = None if value is None else value * f.weight
            out["components"][f.name] = {"kind": f.kind.name, "weight": f.weight, "value": value,
                                         "weighted": weighted}
            out["total"] += weighted or 0.0
        return out


def compile_rewards(path: str | os.PathLike, overrides: dict[str, Any] | None = None,
                    rules: RuleSetup | None = None) -> RewardSet:
    """The reward set; `rules` is the rule set-up the safety reward judges by (a dataset's:
    training passes the manifest's), the reward spec's rule spec as written by default."""
    return RewardSet(load_rewardspec(path, overrides), rules)


__all__ = ["RewardFunction", "RewardSet", "compile_rewards", "completion_text"]
