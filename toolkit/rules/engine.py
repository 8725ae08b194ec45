"""The native rule engine: a compiled spec evaluated one observation at a time or as a batch.

Both paths come from the same checked trees (toolkit.rules.codegen); the batch path
evaluates the whole table as one numpy kernel over columns and picks the first hit with a
branch-free integer chain, which is what makes labelling large datasets cheap.
"""

from __future__ import annotations

import ast
import functools
import os
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from toolkit.rules.codegen import batch_inputs, compile_scalar, compile_table, fields_of, scalar_inputs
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


def first_hits(hits: list[np.ndarray], n: int, count: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Per row, the index of the first column that holds (-1: none) and, if asked, how many hold.

    A branch-free chain, last column first: first += hit * (k - first), in place on small
    integers; a chain of np.where over unpredictable masks costs ~4 ns per row and column.
    """
    dtype = np.int8 if len(hits) < 127 else np.int16
    first, step = np.full(n, -1, dtype=dtype), np.empty(n, dtype=dtype)
    for k in reversed(range(len(hits))):
        np.subtract(dtype(k), first, out=step)
        np.multiply(step, hits[k].view(np.int8), out=step)
        first += step
    counts = None
    if count:
        counts = np.zeros(n, dtype=np.int16)
        for h in hits:
            counts += h
    return first, counts


class Engine:
    """The spec's rules compiled to Python; `decide` for one observation, `decide_batch` for many."""

    backend = "native"

    def __init__(self, compiled: CompiledSpec, seed: int = 0):
        self.compiled, self.seed = compiled, seed
        self.spec, self.parameters = compiled.spec, compiled.parameters
        self.rule_ids = [r.id for r, _ in compiled.rules]
        self.actions = compiled.actions  # action codes index its names
        self.rule_actions = [r.then for r, _ in compiled.rules]
        self._rule_codes = np.array([self.actions.index(a) for a in self.rule_actions], dtype=np.int8)
        rules = {r.id: e for r, e in compiled.rules}
        overrides = {r.id: e for r, e in compiled.overrides}
        self._features = compile_scalar(compiled.features, compiled.scope, seed)
        self._rules = compile_scalar(rules, compiled.scope, seed)
        self._overrides = compile_scalar(overrides, compiled.override_scope, seed)
        self._override_codes = [self.actions.index(r.then) for r, _ in compiled.overrides]
        # decisions export only the features the overrides read; `evaluate` exports them all
        read = {n.id for e in overrides.values() for n in ast.walk(e.tree) if isinstance(n, ast.Name)}
        self._kernel = compile_table(rules, compiled.scope, seed, features=compiled.features,
                                     export=read & set(compiled.features))
        self._override_kernel = compile_table(overrides, compiled.override_scope, seed)
        self._action_names = "X['action']" in self._override_kernel.source  # else codes suffice
        self.fields = fields_of([*compiled.features.values(), *rules.values(), *overrides.values()])

    # -- one observation -------------------------------------------------------------
    def features(self, observation) -> dict[str, Any]:
        O, I = scalar_inputs(observation)
        return self._scalar_features(O, I)

    def _scalar_features(self, O, I) -> dict[str, Any]:
        F: dict[str, Any] = {}
        for name, fn in self._features.items():
            F[name] = fn(O, I, self.parameters, F, {})
        return F

    def hits(self, observation) -> list[str]:
        """Ids of every rule whose condition holds (is true, not false or missing), in spec order."""
        return [rid for rid, value in self.truths(observation).items() if value is True]

    def truths(self, observation) -> dict[str, bool | None]:
        """Every rule's condition: True, False or None (missing), by rule id."""
        O, I = scalar_inputs(observation)
        F = self._scalar_features(O, I)
        return {rid: fn(O, I, self.parameters, F, {}) for rid, fn in self._rules.items()}

    def decide(self, observation) -> Decision:
        O, I = scalar_inputs(observation)
        F = self._scalar_features(O, I)
        selected = None
        for rid, fn in self._rules.items():
            if fn(O, I, self.parameters, F, {}) is True:
                if selected is None:
                    selected = rid
                    if self.spec.hit_policy == "FIRST":
                        break
                else:
                    raise EngineError(f"rules {selected!r} and {rid!r} both fire under UNIQUE")
        if selected is None:
            raise EngineError(f"no rule fires for ownship {O['id']!r} (a gap: run `toolkit rules check`)")
        action = self.rule_actions[self.rule_ids.index(selected)]
        over = self._first_override(O, I, F, action)
        return Decision(action, selected, action) if over is None else Decision(over.then, selected, action, over.id)

    def override(self, observation, action: str) -> str | None:
        """The id of the override that would replace `action` for this observation, if any:
        what the safety reward asks, with the very conditions `decide` applies."""
        O, I = scalar_inputs(observation)
        over = self._first_override(O, I, self._scalar_features(O, I), action)
        return None if over is None else over.id

    def _first_override(self, O, I, F, action: str):
        return next((r for r, _ in self.compiled.overrides
                     if self._overrides[r.id](O, I, self.parameters, F, {"action": action}) is True), None)

    # -- many observations -----------------------------------------------------------
    def evaluate(self, O, I, M) -> tuple[dict[str, Any], list[np.ndarray]]:
        """Every feature (a float column, NaN where missing; a condition as its pair of true
        and false masks, see codegen.truth_values) and, per rule in spec order, where it holds."""
        return self._full_kernel(O, I, M, self.parameters, {}, {})

    @functools.cached_property
    def _full_kernel(self):
        rules = {r.id: e for r, e in self.compiled.rules}
        return compile_table(rules, self.compiled.scope, self.seed, features=self.compiled.features)

    def override_hits(self, O, I, M, F, selected: np.ndarray) -> list[np.ndarray]:
        """One column per override: whether it holds for the selected action codes."""
        X = {"action_code": selected}
        if self._action_names:
            X["action"] = np.array(self.actions.names, dtype=object)[selected]
        return self._override_kernel(O, I, M, self.parameters, F, X)[1]

    def decide_batch(self, observations: Sequence) -> list[Decision]:
        if len(observations) == 0:
            return []
        return self.decode(self.decide_columns(*batch_inputs(observations, self.fields)))

    def decide_columns(self, O, I, M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decide from columns (see codegen.batch_inputs), as codes: the final action (index
        into the spec's actions), the deciding rule (index into rule_ids) and the override (index into
        the overrides, -1 for none). `decode` turns them into Decisions."""
        F, hits = self._kernel(O, I, M, self.parameters, {}, {})
        n = M.shape[1]
        first, count = first_hits(hits, n, count=self.spec.hit_policy == "UNIQUE")
        if (first < 0).any():
            r = int(np.argmax(first < 0))
            who = f" (ownship {O['id'][r]!r})" if "id" in O else ""
            raise EngineError(f"no rule fires for row {r}{who}; run `toolkit rules check`")
        if count is not None and (count > 1).any():
            r = int(np.argmax(count > 1))
            both = [self.rule_ids[k] for k in range(len(hits)) if hits[k][r]]
            raise EngineError(f"rules {both} all fire under UNIQUE for row {r}")
        selected = np.take(self._rule_codes, first)
        override, _ = first_hits(self.override_hits(O, I, M, F, selected), n)
        action = selected.copy()
        for k, code in enumerate(self._override_codes):  # branch-free select, as in first_hits
            action += (override == k).view(np.int8) * (code - action)
        return action, first, override

    def decode(self, codes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[Decision]:
        """Decisions of code columns; a frozen Decision per distinct triple, shared (there are
        at most rules x actions x overrides of them, and building 100,000 costs ~0.3 s)."""
        over_ids = [r.id for r, _ in self.compiled.overrides]
        made: dict[tuple[int, int, int], Decision] = {}

        def make(key):
            a, f, o = key
            made[key] = Decision(self.actions.names[a], self.rule_ids[f], self.rule_actions[f], over_ids[o] if o >= 0 else None)
            return made[key]

        return [made.get(key) or make(key) for key in zip(*(c.tolist() for c in codes))]

    def explain(self, observation) -> dict[str, Any]:
        """Features, every rule's truth value and the decision, for `toolkit rules explain`."""
        truths = self.truths(observation)
        d = self.decide(observation)
        return {"features": self.features(observation),
                "rules": [{"id": r.id, "when": r.when.strip(), "holds": truths[r.id] is True,
                           "value": truths[r.id], "then": r.then} for r, _ in self.compiled.rules],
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


