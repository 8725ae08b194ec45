"""Static analysis of a rule spec, decided exactly by z3 (the encoding is toolkit.rules.smt).

`check` asks the solver one question per property, over every observation the schema allows:
is there a gap (no rule holds); under UNIQUE, do two rules overlap; does each rule ever decide
(under FIRST: is it ever the first hit, and if not, which earlier rules mask it or does its
condition never hold); does each override ever fire on a selected action; can each action be
the final one. An answer "sat" is a finding with a counterexample observation built from the
model; an answer "unsat" is a proof; a question the solver cannot settle in its share of the
time-out (non-linear arithmetic, a time-out) is reported as unknown, which is never "ok".

Every counterexample is decided again by the native engine: its rule hits and override must be
the model's, or the encoding and the engine disagree (EncodingMismatch, an internal error).

`table` enumerates the decision table: each cell is a satisfiable assignment of the atomic
predicates (true, false or missing) with a witness, found by blocking the cells already seen
until the solver proves no assignment is left, which is the proof that the cells cover the
observation domain.
"""

from __future__ import annotations

import ast
import math
import time
from dataclasses import dataclass, field
from typing import Any

import z3

from toolkit.rules.codegen import coin_value
from toolkit.rules.engine import Engine
from toolkit.rules.smt import (Budget, Domain, EncodingMismatch, Problem, Val, Witnesses, decision,
                               default_observation, fresh_context)
from toolkit.spec.expr import BOOL, Expr
from toolkit.spec.observation import Observation

TIMEOUT_S = 60.0
MAX_CELLS = 5_000  # `rules table` refuses to enumerate a bigger table (say, 20 independent comparisons)
SHOW = 3            # distinct gap witnesses asked for
ULPS = 8            # how far (units in the last place) a boundary witness may be nudged for the engine's doubles


@dataclass
class Atom:
    """An atomic predicate of the rules (or, with `override`, of the overrides)."""

    text: str
    expr: Expr
    override: bool = False


def atoms_of(spec) -> list[Atom]:
    """The atomic predicates of the rules and overrides (boolean features expanded), in the order
    they first occur: the columns of `rules table` and what a decision cell is a vector of.
    `spec` is an Engine or a CompiledSpec."""
    c = getattr(spec, "compiled", spec)
    found: dict[str, Atom] = {}

    def walk(node: ast.AST, override: bool):
        if isinstance(node, ast.BoolOp):
            for v in node.values:
                walk(v, override)
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            walk(node.operand, override)
        elif isinstance(node, ast.Name) and node.id in c.features and c.features[node.id].type == BOOL:
            walk(c.features[node.id].tree, override)
        elif isinstance(node, ast.Constant) or (isinstance(node, ast.Name) and node.id in ("true", "false")):
            return
        else:
            text = ast.unparse(node)
            if text not in found:
                found[text] = Atom(text, Expr(text, node, BOOL, set()), override)

    for _, e in c.rules:
        walk(e.tree, False)
    for _, e in c.overrides:
        walk(e.tree, True)
    return list(found.values())


@dataclass
class Finding:
    kind: str  # gap | overlap | masked | never-holds | override-masked | override-never-fires | unreachable-action | unknown
    message: str
    witness: dict[str, Any] | None = None
    changes: list[str] = field(default_factory=list)   # the witness as changes from the default observation
    predicates: list[str] = field(default_factory=list)  # the atomic predicates that hold on it


@dataclass
class Cell:
    truth: tuple[bool | None, ...]  # per atom: true, false, or None (missing)
    witness: dict[str, Any]
    hits: list[str]
    rule_id: str | None
    selected: str | None
    override_id: str | None
    action: str | None


@dataclass
class Reading:
    """A model's answers for one observation."""

    truth: tuple[bool | None, ...]
    hits: list[str]
    rule_id: str | None
    override_id: str | None
    action: str | None  # the final action (None: no rule decides)


@dataclass
class Report:
    findings: list[Finding]
    atoms: list[Atom]
    queries: int
    seconds: float

    @property
    def unknown(self) -> list[Finding]:
        return [f for f in self.findings if f.kind == "unknown"]

    @property
    def exit_code(self) -> int:
        """0 proved ok; 1 some defect found; 3 nothing found but not everything proved."""
        if any(f.kind != "unknown" for f in self.findings):
            return 1
        return 3 if self.findings else 0


@dataclass
class Table:
    """Proven cells: the solver showed that no other assignment of the atoms is possible (a table
    that could not be completed raises NotProved instead)."""

    atoms: list[Atom]
    cells: list[Cell]
    seconds: float = 0.0


class NotProved(Exception):
    """The table could not be completed within its bounds (time-out, cell count)."""


class Encoded:
    """One spec's decision encoded over a (shared) Domain, and how to read a model for it and
    check that reading against the spec's native engine."""

    def __init__(self, engine: Engine, domain: Domain, coin, pairs: set):
        self.engine, self.compiled = engine, engine.compiled
        self.dec = decision(self.compiled, domain, coin, pairs)
        self.atoms = atoms_of(self.compiled)
        enc = self.dec.encoder
        self.atom_vals: list[Val] = [enc.encode(a.expr.tree, action=self.dec.selected if a.override else None)
                                     for a in self.atoms]
        # per atom, the terms of its three states: true, false, missing
        self.atom_states = [(v.holds, z3.And(v.known, z3.Not(v.value)), z3.Not(v.known)) for v in self.atom_vals]
        self.rule_ids = [r.id for r, _ in self.compiled.rules]
        self.over_ids = [r.id for r, _ in self.compiled.overrides]
        self.actions = {r.id: r.then for r, _ in self.compiled.rules}
        self.override_actions = {r.id: r.then for r, _ in self.compiled.overrides}
        d = self.dec
        flags = [v.known for v in self.atom_vals] + [v.value for v in self.atom_vals] + d.holds + d.first + d.fires
        one, zero = z3.BitVecVal(1, 1), z3.BitVecVal(0, 1)
        bits = [z3.If(f, one, zero) for f in flags] + [zero]  # the spare bit: Concat needs two
        self.probe = z3.Concat(bits)

    def read(self, model) -> Reading:
        """What the model says: the atoms' states, the rules that hold, the deciding rule and the
        override (one evaluation of a bit vector: z3's per-term eval dominates a table's time)."""
        bits = model.eval(self.probe, model_completion=True).as_long()
        flags = [bool(bits >> k & 1) for k in reversed(range(self.probe.size()))]
        a, r, o = len(self.atoms), len(self.rule_ids), len(self.over_ids)
        known, value, holds, first, fires = (flags[:a], flags[a:2 * a], flags[2 * a:2 * a + r],
                                             flags[2 * a + r:2 * a + 2 * r], flags[2 * a + 2 * r:2 * a + 2 * r + o])
        rid = next((x for x, f in zip(self.rule_ids, first) if f), None)
        oid = next((x for x, f in zip(self.over_ids, fires) if f), None) if rid else None
        selected = self.actions[rid] if rid else None
        return Reading(tuple(v if k else None for k, v in zip(known, value)),
                       [x for x, h in zip(self.rule_ids, holds) if h], rid, oid,
                       self.override_actions[oid] if oid else selected)

    def verify(self, obs: dict, reading: Reading) -> None:
        """The native engine must decide the witness as the model says."""
        try:
            o = Observation.model_validate(obs)
        except ValueError as exc:
            raise EncodingMismatch(f"the solver's witness is not a valid observation ({exc}): {obs}") from None
        got = self.engine.hits(o)
        if got != reading.hits:
            raise EncodingMismatch(f"{self.compiled.file}: rule hits: z3 says {reading.hits}, the engine {got}, "
                                   f"on {obs}")
        if reading.rule_id is not None:
            got_over = self.engine.override(o, self.actions[reading.rule_id])
            if got_over != reading.override_id:
                raise EncodingMismatch(f"{self.compiled.file}: override: z3 says {reading.override_id}, "
                                       f"the engine {got_over}, on {obs}")

    def predicates(self, reading: Reading) -> list[str]:
        return [a.text for a, t in zip(self.atoms, reading.truth) if t is True]


class Session:
    """Specs encoded over one observation domain and one solver, under one time budget."""

    def __init__(self, engines: list[Engine], timeout: float = TIMEOUT_S):
        fresh_context()
        self.budget = Budget(timeout)
        self.domain = Domain()
        coin = z3.Function("coin", z3.IntSort(), z3.IntSort(), z3.BoolSort())
        pairs: set = set()
        self.specs = [Encoded(e, self.domain, coin, pairs) for e in engines]
        self.problem = Problem(self.domain, coin, pairs, self.budget)
        self.base = default_observation(engines[0].compiled.spec)
        self.witnesses = Witnesses(self.problem, self.base, engines[0].seed, coin_value)
        self.queries = 0

    def ask(self, *query, share: float | None = 0.25):
        self.queries += 1
        return self.problem.check(*query, share=share)

    def witness(self, query: list, model, minimise: bool = True) -> tuple[dict, list[Reading]]:
        """A witness of a model of `query`, checked by every spec's engine, and what the model
        says of it for each spec."""
        obs = self.witnesses.build(query, model, minimise)
        readings = [spec.read(self.witnesses.model) for spec in self.specs]
        try:
            self.verify(obs, readings)
        except EncodingMismatch as exc:
            obs = self._nudge(obs, readings) or _raise(exc)
        return obs, readings

    def verify(self, obs: dict, readings: list[Reading]) -> None:
        for spec, reading in zip(self.specs, readings):
            spec.verify(obs, reading)

    def _nudge(self, obs: dict, readings: list[Reading]) -> dict | None:
        """The solver reasons in exact reals, the engine in doubles: on a boundary (`a + b * 5 ==
        c`) the double nearest the model's value can round to the other side. Nudge one number of
        the witness at a time by up to ULPS units in the last place until the engines decide it
        as the model does; None when no nudge does."""
        for fields in [obs["ownship"], *obs["intruders"]]:
            for name, x in fields.items():
                if not isinstance(x, float):
                    continue
                for direction in (math.inf, -math.inf):
                    y = x
                    for _ in range(ULPS):
                        y = fields[name] = math.nextafter(y, direction)
                        try:
                            self.verify(obs, readings)
                            return obs
                        except EncodingMismatch:
                            pass
                fields[name] = x
        return None

    def unknown(self, what: str, outcome) -> Finding:
        return Finding("unknown", f"{what}: not proved ({outcome.reason})")


class Analyzer(Session):
    """One spec, asked the questions of `rules check` and enumerated for `rules table`."""

    def __init__(self, engine: Engine, timeout: float = TIMEOUT_S):
        super().__init__([engine], timeout)
        self.spec = self.specs[0]
        self.engine, self.compiled, self.dec, self.atoms = engine, engine.compiled, self.spec.dec, self.spec.atoms
        self.rule_ids, self.over_ids = self.spec.rule_ids, self.spec.over_ids

    def finding(self, kind: str, message: str, query: list, model) -> Finding:
        obs, (reading,) = self.witness(query, model)
        return Finding(kind, message, obs, changes(self.base, obs), self.spec.predicates(reading))

    # -- check -------------------------------------------------------------------------
    def check(self) -> Report:
        start = time.monotonic()
        d, findings = self.dec, []
        unique = self.compiled.spec.hit_policy == "UNIQUE"
        gap = [z3.Not(z3.Or(d.holds))]
        for _ in range(SHOW):
            out = self.ask(*gap)
            if out.status == "unknown":
                findings.append(self.unknown("completeness (a gap)", out))
            if out.status != "sat":
                break
            f = self.finding("gap", "no rule holds", gap, out.model)
            findings.append(f)
            gap = gap + [self._other_cell()]
        if unique:
            for i in range(len(d.holds)):
                for j in range(i + 1, len(d.holds)):
                    q = [d.holds[i], d.holds[j]]
                    out = self.ask(*q)
                    pair = f"rules {self.rule_ids[i]!r} and {self.rule_ids[j]!r}"
                    if out.status == "sat":
                        findings.append(self.finding("overlap", f"{pair} both hold (UNIQUE allows one)", q, out.model))
                    elif out.status == "unknown":
                        findings.append(self.unknown(f"overlap of {pair}", out))
        for k, rid in enumerate(self.rule_ids):
            findings += self._rule(k, rid, unique)
        for k, oid in enumerate(self.over_ids):
            findings += self._override(k, oid)
        for a in self.compiled.actions.names:
            out = self.ask(d.decided, d.action == self.domain.string(a))
            if out.status == "unsat":
                findings.append(Finding("unreachable-action", f"no observation gets action {a!r}"))
            elif out.status == "unknown":
                findings.append(self.unknown(f"reachability of action {a!r}", out))
        return Report(findings, self.atoms, self.queries, time.monotonic() - start)

    def _other_cell(self) -> z3.BoolRef:
        """Excludes the last witness's assignment of atoms, so the next gap is another cell."""
        return z3.Not(self.cell_term(self.spec.read(self.witnesses.model).truth))

    def cell_term(self, truth) -> z3.BoolRef:
        pick = {True: 0, False: 1, None: 2}
        return z3.And([states[pick[t]] for states, t in zip(self.spec.atom_states, truth)] + [z3.BoolVal(True)])

    def _rule(self, k: int, rid: str, unique: bool) -> list[Finding]:
        d = self.dec
        if not unique:
            out = self.ask(d.first[k])
            if out.status == "sat":
                return []
            if out.status == "unknown":
                return [self.unknown(f"whether rule {rid!r} ever decides", out)]
        out = self.ask(d.holds[k])
        if out.status == "unknown":
            return [self.unknown(f"whether rule {rid!r} ever holds", out)]
        if out.status == "unsat":
            return [Finding("never-holds", f"rule {rid!r} never holds: its condition is unsatisfiable")]
        if unique:
            return []
        masking, unsure = [], []
        for j in range(k):
            m = self.ask(d.holds[k], d.first[j], share=0.1)
            (masking if m.status == "sat" else unsure if m.status == "unknown" else []).append(self.rule_ids[j])
        why = f"masked by {masking} under FIRST" + (f" (not proved for {unsure})" if unsure else "")
        q = [d.holds[k], d.first[self.rule_ids.index(masking[0])]] if masking else [d.holds[k]]
        out = self.ask(*q) if masking else out
        if out.status != "sat":
            return [self.unknown(f"which rules mask {rid!r}", out)]
        return [self.finding("masked", f"rule {rid!r} never decides: {why}", q, out.model)]

    def _override(self, k: int, oid: str) -> list[Finding]:
        d = self.dec
        out = self.ask(d.fires[k])
        if out.status == "sat":
            return []
        if out.status == "unknown":
            return [self.unknown(f"whether override {oid!r} ever fires", out)]
        enc = d.encoder
        holds = enc.encode(self.compiled.overrides[k][1].tree, action=d.selected).holds
        q = [d.decided, holds]
        out = self.ask(*q)
        if out.status == "sat":
            earlier = [self.over_ids[j] for j in range(k) if z3.is_true(out.model.eval(d.fires[j], model_completion=True))]
            return [self.finding("override-masked", f"override {oid!r} never fires: masked by {earlier}", q, out.model)]
        if out.status == "unknown":
            return [self.unknown(f"whether override {oid!r} ever holds", out)]
        return [Finding("override-never-fires", f"override {oid!r} never fires on any selected action")]

    # -- table -------------------------------------------------------------------------
    def table(self, max_cells: int = MAX_CELLS) -> Table:
        """Every satisfiable atom assignment with a witness decided by the engine, and the proof
        that no other assignment is possible; NotProved when a bound stops it first.

        Each atom's state is named by two fresh booleans (it holds; it is missing), so that a
        cell already seen is blocked by one clause over them: the solver keeps what it learnt
        from one check to the next, and a clause costs it no new arithmetic."""
        start = time.monotonic()
        s = self.problem.solver
        cells: list[Cell] = []
        s.push()
        try:
            true, missing = self._state_names()
            # a cell's negation, per atom state (true, false, missing): its clause's literal
            block = [(z3.Not(t), z3.Or(t, m), z3.Not(m)) for t, m in zip(true, missing)]
            pick = {True: 0, False: 1, None: 2}
            while True:
                if len(cells) >= max_cells:
                    raise NotProved(f"more than {max_cells} cells")
                out = self.ask(share=None)
                if out.status == "unsat":
                    break
                if out.status == "unknown":
                    raise NotProved(f"after {len(cells)} cells: {out.reason}")
                obs, (reading,) = self.witness([], out.model, minimise=False)
                cells.append(self._cell(obs, reading))
                s.add(clause([lits[pick[t]] for lits, t in zip(block, reading.truth)]))
        finally:
            s.pop()
        order = {True: 0, False: 1, None: 2}
        cells.sort(key=lambda c: (self.rule_ids.index(c.rule_id) if c.rule_id else -1, c.override_id or "",
                                  tuple(order[t] for t in c.truth)))
        return Table(self.atoms, cells, time.monotonic() - start)

    def _state_names(self) -> tuple[list[z3.BoolRef], list[z3.BoolRef]]:
        """Per atom, a boolean equal to "it holds" and one equal to "it is missing", defined in
        the solver's current scope."""
        true = [z3.Bool(f"table.P{k + 1}") for k in range(len(self.atoms))]
        missing = [z3.Bool(f"table.P{k + 1} missing") for k in range(len(self.atoms))]
        for v, t, m in zip(self.spec.atom_vals, true, missing):
            self.problem.solver.add(t == v.holds, m == z3.Not(v.known))
        return true, missing

    def _cell(self, obs, reading: Reading) -> Cell:
        rid = reading.rule_id
        return Cell(reading.truth, obs, reading.hits, rid, self.spec.actions[rid] if rid else None,
                    reading.override_id, reading.action)


def clause(literals: list[z3.BoolRef]) -> z3.BoolRef:
    """The disjunction of `literals`, built by one C call: `z3.Or` coerces and sort-checks every
    operand in Python, which dominated a table's blocking clauses."""
    if not literals:  # a spec without atoms: its one cell, blocked
        return z3.BoolVal(False)
    ctx = literals[0].ctx
    array = (z3.Ast * len(literals))(*(x.as_ast() for x in literals))
    return z3.BoolRef(z3.Z3_mk_or(ctx.ref(), len(literals), array), ctx)


def _raise(exc: Exception):
    raise exc


def changes(base: dict, obs: dict) -> list[str]:
    """The witness as the fields that differ from the default observation."""
    out = [f"ownship.{k}={_show(v)}" for k, v in obs["ownship"].items() if base["ownship"].get(k) != v]
    n = len(obs["intruders"])
    out.append(f"{n} intruder{'s' * (n != 1)}")
    for k, i in enumerate(obs["intruders"]):
        out += [f"intruders[{k}].{f}={_show(v)}" for f, v in i.items() if base["intruders"][k].get(f) != v]
    return out


def _show(v) -> str:
    if isinstance(v, float):
        return f"{v:g}" if v == round(v, 6) else repr(v)
    return "null" if v is None else repr(v) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else str(v)


def check(engine: Engine, timeout: float = TIMEOUT_S) -> Report:
    """Every finding of the spec, decided by z3 within `timeout` seconds overall."""
    return Analyzer(engine, timeout).check()


def table(engine: Engine, timeout: float = TIMEOUT_S, max_cells: int = MAX_CELLS) -> Table:
    return Analyzer(engine, timeout).table(max_cells)


TABLE_TAIL = ["rule", "selected", "override", "action", "cell"]  # the columns after the atoms


def table_rows(table: Table) -> tuple[list[str], list[list[str]]]:
    from toolkit.rules.cells import cell_id  # cells builds on this module

    header = [a.text for a in table.atoms] + TABLE_TAIL
    mark = {True: "T", False: "F", None: "-"}
    rows = [[mark[t] for t in cell.truth] +
            [cell.rule_id or "(none)", cell.selected or "", cell.override_id or "", cell.action or "",
             cell_id(cell.truth)]
            for cell in table.cells]
    return header, rows


__all__ = ["check", "table", "table_rows", "atoms_of", "Atom", "Cell", "Finding", "Report", "Table", "Analyzer",
           "NotProved", "EncodingMismatch", "TIMEOUT_S"]
