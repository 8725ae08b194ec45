"""The native rule engine: a compiled spec evaluated one observation at a time or as a batch.

Both paths come from the same checked trees (toolkit.rules.codegen); the batch path
evaluates every rule over numpy columns and picks the first hit with argmax, which is
what makes labelling large datasets cheap.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from toolkit.rules.codegen import batch_inputs, compile_batch, compile_scalar, scalar_inputs
from toolkit.spec.observation import ACTIONS
from toolkit.spec.rules import CompiledSpec, load_rulespec


class EngineError(RuntimeError):
    """A decision that the spec does not define: no rule fired, or several under UNIQUE."""


@dataclass(frozen=True)
class Decision:
    action: str
    rule_id: str
    selected: str
    override_id: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def action_columns(codes: np.ndarray) -> dict[str, np.ndarray]:
    """What an override's `action` reads in a batch: the names, and codes for `action == '...'`."""
    return {"action": np.array(ACTIONS, dtype=object)[codes], "action_code": codes}


class Engine:
    """The spec's rules compiled to Python; `decide` for one observation, `decide_batch` for many."""

    backend = "native"

    def __init__(self, compiled: CompiledSpec, seed: int = 0):
        self.compiled, self.seed = compiled, seed
        self.spec, self.parameters = compiled.spec, compiled.parameters
        self.rule_ids = [r.id for r, _ in compiled.rules]
        self.rule_actions = [r.then for r, _ in compiled.rules]
        self._rule_codes = np.array([ACTIONS.index(a) for a in self.rule_actions], dtype=np.int8)
        self._features = {"s": compile_scalar(compiled.features, compiled.scope, seed),
                          "b": compile_batch(compiled.features, compiled.scope, seed)}
        rules = {r.id: e for r, e in compiled.rules}
        overrides = {r.id: e for r, e in compiled.overrides}
        self._rules = {"s": compile_scalar(rules, compiled.scope, seed),
                       "b": compile_batch(rules, compiled.scope, seed)}
        self._overrides = {"s": compile_scalar(overrides, compiled.override_scope, seed),
                           "b": compile_batch(overrides, compiled.override_scope, seed)}

    # -- one observation -------------------------------------------------------------
    def features(self, observation) -> dict[str, Any]:
        O, I = scalar_inputs(observation)
        F: dict[str, Any] = {}
        for name, fn in self._features["s"].items():
            F[name] = fn(O, I, self.parameters, F, {})
        return F

    def hits(self, observation) -> list[str]:
        """Ids of every rule whose condition holds, in spec order."""
        O, I = scalar_inputs(observation)
        F = self.features(observation)
        return [rid for rid, fn in self._rules["s"].items() if fn(O, I, self.parameters, F, {})]

    def decide(self, observation) -> Decision:
        O, I = scalar_inputs(observation)
        F = self.features(observation)
        selected = None
        for rid, fn in self._rules["s"].items():
            if fn(O, I, self.parameters, F, {}):
                if selected is None:
                    selected = rid
                    if self.spec.hit_policy == "FIRST":
                        break
                else:
                    raise EngineError(f"rules {selected!r} and {rid!r} both fire under UNIQUE")
        if selected is None:
            raise EngineError(f"no rule fires for ownship {O['id']!r} (a gap: run `toolkit rules check`)")
        action = self.rule_actions[self.rule_ids.index(selected)]
        return self._override(O, I, F, selected, action)

    def _override(self, O, I, F, rule_id: str, action: str) -> Decision:
        for r, _ in self.compiled.overrides:
            if self._overrides["s"][r.id](O, I, self.parameters, F, {"action": action}):
                return Decision(r.then, rule_id, action, r.id)
        return Decision(action, rule_id, action, None)

    # -- many observations -----------------------------------------------------------
    def hit_matrix(self, observations: Sequence) -> np.ndarray:
        """Boolean (n, rules) matrix of which rule conditions hold."""
        O, I, M = batch_inputs(observations)
        return self._hit_matrix(O, I, M, self._batch_features(O, I, M))

    def _batch_features(self, O, I, M) -> dict[str, np.ndarray]:
        F: dict[str, np.ndarray] = {}
        n = len(M)
        for name, fn in self._features["b"].items():
            F[name] = np.broadcast_to(fn(O, I, M, self.parameters, F, {}), (n,))
        return F

    def _hit_columns(self, O, I, M, F) -> list[np.ndarray]:
        n = len(M)
        return [np.broadcast_to(fn(O, I, M, self.parameters, F, {}), (n,)) for fn in self._rules["b"].values()]

    def _hit_matrix(self, O, I, M, F) -> np.ndarray:
        return np.stack(self._hit_columns(O, I, M, F), axis=1)

    def decide_batch(self, observations: Sequence) -> list[Decision]:
        if len(observations) == 0:
            return []
        return self.decode(self.decide_columns(*batch_inputs(observations)))

    def decide_columns(self, O, I, M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decide from columns (see codegen.batch_inputs), as codes: the final action (index
        into ACTIONS), the deciding rule (index into rule_ids) and the override (index into
        the overrides, -1 for none). `decode` turns them into Decisions."""
        n = len(M)
        F = self._batch_features(O, I, M)
        cols = self._hit_columns(O, I, M, F)
        first = np.full(n, -1, dtype=np.int16)
        for k in range(len(cols) - 1, -1, -1):  # column ops: far cheaper than argmax over a stacked matrix
            first = np.where(cols[k], np.int16(k), first)
        if (first < 0).any():
            r = int(np.argmax(first < 0))
            raise EngineError(f"no rule fires for row {r} (ownship {O['id'][r]!r}); run `toolkit rules check`")
        if self.spec.hit_policy == "UNIQUE":
            count = np.sum(cols, axis=0, dtype=np.int16)
            if (count > 1).any():
                r = int(np.argmax(count > 1))
                both = [self.rule_ids[k] for k in range(len(cols)) if cols[k][r]]
                raise EngineError(f"rules {both} all fire under UNIQUE for row {r}")
        selected = self._rule_codes[first]
        extra = action_columns(selected)
        action, override = selected.copy(), np.full(n, -1, dtype=np.int8)
        pending = np.ones(n, bool)
        for k, (r, _) in enumerate(self.compiled.overrides):
            fired = np.broadcast_to(self._overrides["b"][r.id](O, I, M, self.parameters, F, extra), (n,)) & pending
            action[fired], override[fired] = ACTIONS.index(r.then), k
            pending &= ~fired
        return action, first, override

    def decode(self, codes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[Decision]:
        action, first, override = codes
        over_ids = [r.id for r, _ in self.compiled.overrides]
        return [Decision(ACTIONS[a], self.rule_ids[f], self.rule_actions[f], over_ids[o] if o >= 0 else None)
                for a, f, o in zip(action.tolist(), first.tolist(), override.tolist())]

    def explain(self, observation) -> dict[str, Any]:
        """Features, every rule's truth value and the decision, for `toolkit rules explain`."""
        hits = set(self.hits(observation))
        d = self.decide(observation)
        return {"features": self.features(observation),
                "rules": [{"id": r.id, "when": r.when.strip(), "holds": r.id in hits, "then": r.then}
                          for r, _ in self.compiled.rules],
                "decision": d.to_dict()}


def load_engine(path: str | os.PathLike, overrides: dict[str, Any] | None = None, seed: int = 0,
                engine: str = "native"):
    """Load a rule spec and compile it with the chosen backend ('native' or 'durable')."""
    compiled = load_rulespec(path, overrides)
    if engine == "native":
        return Engine(compiled, seed)
    if engine == "durable":
        from toolkit.rules.durable import DurableEngine
        return DurableEngine(compiled, seed)
    raise ValueError(f"unknown engine {engine!r} (native | durable)")


