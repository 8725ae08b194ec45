"""Decision cells of observations: which row of `toolkit rules table` an observation falls in.

A cell is the truth vector of the spec's atomic predicates (the atoms the table's columns
show, `analysis.atoms_of`, in that order), each true, false or missing (the language's
three-valued logic). Its id is the first 8 hex digits of the sha256 of the vector written as
one character per atom: '1' true, '0' false, '-' missing; so an id is short, stable across
runs and machines, and the same in the decision table, the dataset rows and the evaluation
reports. Observations are placed by the engine's batch kernel (codegen.compile_table): every
atom becomes a condition feature, whose true and false masks give its three values; override
atoms are read with the action the rules selected, as the table reads them.
"""

from __future__ import annotations

import ast
import hashlib
import os
from typing import Any, Sequence

import numpy as np

from toolkit.rules.analysis import atoms_of
from toolkit.rules.codegen import batch_inputs, compile_table
from toolkit.rules.engine import Engine, load_engine
from toolkit.spec.expr import BOOL

CHUNK = 50_000  # rows per batch: bounds the memory of the atom columns


def truth_string(truths: Sequence[bool | None]) -> str:
    """'1'/'0'/'-' per atom, in atom order."""
    return "".join("-" if t is None else "1" if t else "0" for t in truths)


def cell_id(truths: Sequence[bool | None]) -> str:
    """The short stable id of a cell: 8 hex digits of the sha256 of its truth string."""
    return hashlib.sha256(truth_string(truths).encode()).hexdigest()[:8]


class CellIndex:
    """The atoms of one compiled engine and their batch evaluation; `ids` places observations."""

    def __init__(self, engine: Engine):
        c = engine.compiled
        self.engine = engine
        self.atoms = atoms_of(engine)
        self._names = [f"_atom{k}" for k in range(len(self.atoms))]
        kernels = []
        for override, scope in ((False, c.scope), (True, c.override_scope)):
            mine = {n: a.expr for n, a in zip(self._names, self.atoms) if a.override is override}
            kernels.append(compile_table({}, scope, engine.seed, features={**c.features, **mine}, export=set(mine))
                           if mine else None)
        self._rule_kernel, self._override_kernel = kernels

    def truths(self, observations: Sequence[Any]) -> np.ndarray:
        """Atom values, shape (observations, atoms): int8 1 true, 0 false, -1 missing."""
        parts = [np.zeros((0, len(self.atoms)), np.int8)]
        e = self.engine
        for start in range(0, len(observations), CHUNK):
            O, I, M = batch_inputs(observations[start:start + CHUNK])
            cols: dict[str, Any] = {}
            if self._rule_kernel is not None:
                cols.update(self._rule_kernel(O, I, M, e.parameters, {}, {})[0])
            if self._override_kernel is not None:
                _, first, _ = e.decide_columns(O, I, M)
                selected = np.take(e._rule_codes, first)
                X = {"action_code": selected, "action": np.array(e.actions.names, dtype=object)[selected]}
                cols.update(self._override_kernel(O, I, M, e.parameters, {}, X)[0])
            n = M.shape[1]
            parts.append(np.stack([np.where(cols[k][0], 1, np.where(cols[k][1], 0, -1)).astype(np.int8)
                                   for k in self._names], axis=1) if self._names else np.zeros((n, 0), np.int8))
        return np.concatenate(parts)

    def ids(self, observations: Sequence[Any]) -> list[str]:
        """One cell id per observation, in input order (distinct vectors hashed once)."""
        T = self.truths(observations)
        if not len(T):
            return []
        uniq, inverse = np.unique(T, axis=0, return_inverse=True)
        names = [cell_id([None if v < 0 else bool(v) for v in row]) for row in uniq.tolist()]
        return [names[k] for k in inverse.ravel().tolist()]


def cells_of(engine_or_spec: Engine | str | os.PathLike, observations: Sequence[Any],
             parameters: dict[str, Any] | None = None, seed: int = 0) -> list[str]:
    """Cell ids of observations under an engine, or a rule spec file (with parameters and seed)."""
    engine = engine_or_spec if isinstance(engine_or_spec, Engine) else load_engine(engine_or_spec, parameters, seed)
    return CellIndex(engine).ids(observations)


__all__ = ["CellIndex", "cell_id", "cells_of", "truth_string"]
