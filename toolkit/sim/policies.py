"""Policies for the loop: the rule engine, a constant-speed baseline, and per-agent mixes.

A policy may declare `decision_interval_s` (the rule engine does: what an action does to
the speed is counted in accel * interval steps); the loop refuses a policy whose interval
differs from the scenario's. A policy may declare `actions` (the rule spec's ActionSet):
what its action names mean in the simulator.
"""

from __future__ import annotations

import os
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from toolkit.sim.policy import Policy
from toolkit.spec.actions import ActionSet, default_action_set
from toolkit.spec.observation import Observation


class RulePolicy:
    """The rule engine (toolkit.rules) as a Policy; one batched decision per step.

    `last_reasons` holds (rule id, override id) of each decision of the last `act` call: the
    loop logs them for NMAC forensics (a policy without it logs actions only)."""

    def __init__(self, engine, name: str = "rules"):
        self.engine, self.name = engine, name
        self.decision_interval_s = float(engine.parameters["decision_interval_s"])
        self.last_reasons: list[tuple[str, str | None]] = []
        self.actions = engine.compiled.actions

    def act(self, observations: Sequence[Observation]) -> list[str]:
        decisions = self.engine.decide_batch(list(observations))
        self.last_reasons = [(d.rule_id, d.override_id) for d in decisions]
        return [d.action for d in decisions]


def rule_policy(spec_path: str | os.PathLike, decision_interval_s: float,
                overrides: dict[str, Any] | None = None, seed: int = 0, name: str = "rules") -> RulePolicy:
    """Load a rule spec with its decision interval set to the scenario's."""
    from toolkit.rules import load_engine

    params = {**(overrides or {}), "decision_interval_s": decision_interval_s}
    return RulePolicy(load_engine(spec_path, overrides=params, seed=seed), name=name)


class ConstantSpeedPolicy:
    """Always the vocabulary's action that changes nothing: every drone keeps its spawn
    speed. The no-deconfliction baseline."""

    def __init__(self, actions: ActionSet | None = None, name: str = "constant-speed"):
        self.actions, self.name = actions or default_action_set(), name
        self.idle = self.actions.neutral
        if self.idle is None:
            raise ValueError(f"a constant-speed policy needs an action that changes nothing; "
                             f"{self.actions.file} declares none ({', '.join(self.actions.names)})")

    def act(self, observations: Sequence[Observation]) -> list[str]:
        return [self.idle] * len(observations)


def assign_policies(agent_ids: Iterable[str], chosen: Policy, count: int, rest: Policy,
                    seed: int) -> dict[str, Policy]:
    """`count` agents drawn by `seed` fly `chosen` (e.g. the LLM), all others `rest`.

    Section 6's closed loop: 10 LLM agents per episode, the rest rule-based."""
    ids = sorted(agent_ids)
    if count > len(ids):
        raise ValueError(f"cannot give {count} of {len(ids)} agents to {chosen.name!r}")
    picked = set(np.random.default_rng(seed).choice(len(ids), size=count, replace=False).tolist())
    return {a: (chosen if k in picked else rest) for k, a in enumerate(ids)}


def policy_for(policy: Policy | Mapping[str, Policy] | Any, agent_id: str) -> Policy:
    """Resolve run_episode's `policy` argument (one Policy, a mapping, or a callable) for one agent."""
    if isinstance(policy, Mapping):
        if agent_id not in policy:
            raise ValueError(f"no policy for agent {agent_id!r}")
        return policy[agent_id]
    if isinstance(policy, Policy):
        return policy
    if callable(policy):
        return policy(agent_id)
    raise TypeError(f"not a policy, mapping or callable: {policy!r}")
