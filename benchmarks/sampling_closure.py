"""The sampling closure that `rules check` used before the z3 decision procedure (kept here
only as the baseline of benchmarks/analysis.py, which measures what fraction of planted defects
each finds; nothing in the toolkit imports it). It is a search, not a proof: regions that need
several fields to move together, string predicates and thin sets can escape it.

Static analysis of a rule spec, in the manner of DMN decision-table verification.

Each rule is a box over the inputs: a conjunction of atomic predicates (comparisons,
quantifiers over intruders, the coin). We sweep the bounds of every comparison: for each
numeric field it reads, the values where the comparison flips (found by solving the
comparison for that field) and a hair either side become that field's candidates. Witness
observations drawn from those candidates (every single-field sweep of a base observation,
then seeded random combinations) are evaluated in one numpy batch; each distinct vector of
atom truth values (and rule hits) is a feasible cell of the predicate space, with its first
witness. The cells are then closed under single-field moves: every field of each new cell's
witness (an intruder field one slot at a time, and the intruder count) is set to each of its
candidates, until no move finds a new cell. Random draws alone miss rare cells (200,000 of
them found 875-883 of the shipped spec's 896, depending on the seed); the closure finds all
896 from any seed, even from the sweeps alone, and trying every pair of moves from every
cell (`moves=2`, 33M witnesses, ~1 minute) finds no more.

Over the cells we report gaps (no rule fires), overlaps under UNIQUE, rules masked under
FIRST (never the first hit) and overrides that can never fire, each with a witness.
"""

from __future__ import annotations

import ast
import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolkit.rules.codegen import MISSING, batch_inputs, coin_value, compile_scalar, compile_table, scalar_inputs
from toolkit.rules.engine import Engine, first_hits
from toolkit.spec.expr import BOOL, INTRUDER_TYPES, MAX_INTRUDERS, NUM, OWNSHIP_TYPES, Expr
from toolkit.rules.analysis import Atom, atoms_of
from toolkit.spec.observation import Intruder, Observation

SAMPLES = 50_000
NONNEGATIVE = {"dist_to_next_wpt_m", "distance_m", "speed_mps", "min_speed_mps", "max_speed_mps",
               "desired_speed_mps", "accel_mps2", "sensing_range_m", "time_to_collision_s", "alt_m"}
POSITIVE = {"accel_mps2", "sensing_range_m"}
NULLABLE = {f for f, info in Intruder.model_fields.items() if "Optional" in str(info.annotation) or "None" in str(info.annotation)}
BASE_OWNSHIP = dict(id="A01", type="generic", config="X", lat=33.15, lon=-96.82, alt_m=121.92, heading_deg=0.0,
                    speed_mps=20.0, min_speed_mps=0.0, max_speed_mps=40.0, accel_mps2=1.5,
                    desired_speed_mps=25.0, route_id="R1", next_wpt_id="WP1", next_wpt_type="Intersection",
                    dist_to_next_wpt_m=2000.0, sensing_range_m=1000.0, last_action="hold", had_nmac=False)
BASE_INTRUDER = dict(id="B01", type="generic", config="Y", lat=33.151, lon=-96.82, alt_m=121.92, heading_deg=0.0,
                     speed_mps=15.0, route_id="R1", next_wpt_id="WP1", next_wpt_type="Intersection",
                     dist_to_next_wpt_m=1500.0, last_action="hold", distance_m=500.0,
                     time_to_collision_s=60.0, same_route=True, ahead=True)


@dataclass
class Cell:
    truth: tuple[bool, ...]
    witness: dict[str, Any]
    hits: list[str]
    rule_id: str | None
    selected: str | None
    override_id: str | None
    action: str | None


@dataclass
class Finding:
    kind: str  # gap | overlap | masked | unreachable-override
    message: str
    witness: dict[str, Any] | None = None


@dataclass
class Analysis:
    atoms: list[Atom]
    cells: list[Cell]
    findings: list[Finding] = field(default_factory=list)
    witnesses_tried: int = 0


# -- atoms --------------------------------------------------------------------------

# -- candidate values ----------------------------------------------------------------

def _fields(trees, features: dict[str, Expr]) -> tuple[set[str], set[str]]:
    """Ownship and intruder fields read by these trees, through the features they name."""
    own, intr = set(), set()
    trees, seen = list(trees), set()
    while trees:
        for node in ast.walk(trees.pop()):
            if isinstance(node, ast.Name) and node.id in features and node.id not in seen:
                seen.add(node.id)
                trees.append(features[node.id].tree)
            if isinstance(node, ast.Attribute):
                base = node.value
                if isinstance(base, ast.Name) and base.id == "ownship":
                    own.add(node.attr)
                elif node.attr in INTRUDER_TYPES:
                    intr.add(node.attr)
    return own, intr


def _base(engine: Engine) -> dict[str, Any]:
    d = engine.spec.examples.defaults
    own = {**BASE_OWNSHIP, **d.get("ownship", {})}
    intr = {**BASE_INTRUDER, **d.get("intruder", {})}
    return {"ownship": own, "intruders": [dict(intr), dict(intr)]}


def _set(obs: dict, f: str, value, intruder: bool) -> dict:
    obs = copy.deepcopy(obs)
    if intruder:
        for i in obs["intruders"]:
            i[f] = value
    else:
        obs["ownship"][f] = value
    return obs


def _comparisons(engine: Engine) -> list[tuple[ast.AST, ast.AST, Any]]:
    """(left, right, scope) of every numeric comparison in features, rules and overrides.

    Inside `any(... for i in intruders)` the loop variable is read as intruders[0].
    """
    c = engine.compiled
    out = []
    sources = [(e, c.scope) for e in c.features.values()] + [(e, c.scope) for _, e in c.rules] + \
              [(e, c.override_scope) for _, e in c.overrides]
    for e, scope in sources:
        for cmp in _compares(e.tree):
            sides = [cmp.left, *cmp.comparators]
            out += [(a, b, scope) for a, b in zip(sides, sides[1:]) if getattr(a, "_type", None) == NUM]
    return out


def _compares(node: ast.AST):
    if isinstance(node, ast.GeneratorExp):
        yield from _compares(_FirstIntruder(node.generators[0].target.id).visit(copy.deepcopy(node.elt)))
        return
    if isinstance(node, ast.Compare):
        yield node
    for child in ast.iter_child_nodes(node):
        yield from _compares(child)


class _FirstIntruder(ast.NodeTransformer):
    def __init__(self, var: str):
        self.var = var

    def visit_Name(self, node: ast.Name):
        if node.id != self.var:
            return node
        sub = ast.Subscript(value=ast.Name(id="intruders", ctx=ast.Load()), slice=ast.Constant(0), ctx=ast.Load())
        sub._type = "intruder"  # type: ignore[attr-defined]
        return sub


def _difference(engine: Engine, left, right, scope):
    """Scalar f(obs) = left - right, with features evaluated on obs."""
    tree = ast.BinOp(left=left, op=ast.Sub(), right=right)
    tree._type = NUM  # type: ignore[attr-defined]
    fn = compile_scalar({"d": Expr(ast.unparse(tree), tree, NUM, set())}, scope, engine.seed)["d"]

    def f(obs: dict) -> float:
        O, I = scalar_inputs(obs)
        return fn(O, I, engine.parameters, engine.features(obs), {"action": "hold"})
    return f


def _roots(f, obs: dict, field_name: str, intruder: bool) -> list[float]:
    x0 = (obs["intruders"][0] if intruder else obs["ownship"])[field_name]
    if not isinstance(x0, (int, float)) or isinstance(x0, bool) or x0 != x0:
        return []
    d0, d1 = f(_set(obs, field_name, x0, intruder)), f(_set(obs, field_name, x0 + 1.0, intruder))
    slope = d1 - d0
    if not (math.isfinite(d0) and math.isfinite(slope)) or slope == 0:
        return []
    root = x0 - d0 / slope
    return [root] if abs(f(_set(obs, field_name, root, intruder))) < 1e-6 * max(1.0, abs(root)) else []


def candidates(engine: Engine, rounds: int = 2) -> tuple[dict[str, list], dict[str, list], dict]:
    """Per-field candidate values: the base value and every flip point of a comparison, +-eps."""
    c = engine.compiled
    trees = [e.tree for e in c.features.values()] + [e.tree for _, e in c.rules + c.overrides]
    own_f, intr_f = _fields(trees, c.features)
    base = _base(engine)
    own = {f: {base["ownship"][f]} for f in sorted(own_f)}
    intr = {f: {base["intruders"][0][f]} for f in sorted(intr_f)}
    comps = [(_difference(engine, a, b, s), _fields([a, b], c.features)) for a, b, s in _comparisons(engine)]
    rng = np.random.default_rng(0)
    for _ in range(rounds):
        points = [base] + [_draw(base, own, intr, rng) for _ in range(8)]
        new_own = {f: set(v) for f, v in own.items()}
        new_intr = {f: set(v) for f, v in intr.items()}
        for f, (of, inf_) in comps:
            for p in points:
                for name in of:
                    if OWNSHIP_TYPES[name] == NUM:
                        new_own[name].update(_around(_roots(f, p, name, False)))
                for name in inf_:
                    if INTRUDER_TYPES[name] == NUM:
                        new_intr[name].update(_around(_roots(f, p, name, True)))
        own, intr = new_own, new_intr
    for table, types in ((own, OWNSHIP_TYPES), (intr, INTRUDER_TYPES)):
        for f in table:
            if types[f] == BOOL:
                table[f] = {False, True}
            elif types[f] == NUM:
                table[f] = {max(v, 0.0) if f in NONNEGATIVE else v for v in table[f]}
                if f in POSITIVE:
                    table[f] = {v for v in table[f] if v > 0} or {1.0}
    _coin_ids(engine, own, intr, base)
    # a nullable field (time to collision: null = never meet) also takes the missing value
    return ({f: sorted(v) for f, v in own.items()},
            {f: sorted(v) + ([math.nan] if f in NULLABLE else []) for f, v in intr.items()}, base)


def _around(roots: list[float]) -> list[float]:
    out = []
    for r in roots:
        eps = max(1e-3, abs(r) * 1e-6)
        out += [round(r - eps, 6), round(r, 6), round(r + eps, 6)]
    return out


def _coin_ids(engine: Engine, own: dict, intr: dict, base: dict) -> None:
    """Give the ownship two ids that win and lose the coin against the base intruder."""
    if "id" not in own and "id" not in intr:
        return
    other = base["intruders"][0]["id"]
    ids = [base["ownship"]["id"]]
    for k in range(1, 1000):
        cand = f"{base['ownship']['id']}-{k}"
        if coin_value(engine.seed, cand, other) != coin_value(engine.seed, ids[0], other):
            ids.append(cand)
            break
    own["id"] = set(ids)
    intr.setdefault("id", {other})


def _draw(base: dict, own: dict, intr: dict, rng) -> dict:
    obs = copy.deepcopy(base)
    for f, vals in own.items():
        vals = sorted(vals, key=repr)
        obs["ownship"][f] = vals[rng.integers(len(vals))]
    for i in obs["intruders"]:
        for f, vals in intr.items():
            vals = sorted(vals, key=repr)
            i[f] = vals[rng.integers(len(vals))]
    return obs


def witnesses(engine: Engine, samples: int = SAMPLES, seed: int = 0, cands=None) -> tuple[dict, dict, np.ndarray]:
    """Columns (O, I, M) of witness observations: single-field sweeps of the base
    observation with 0, 1 and 2 intruders, then seeded random combinations of candidates."""
    own, intr, base = cands or candidates(engine)  # analyse passes the ones it already has
    sweeps = []
    for n in range(3):
        start = copy.deepcopy(base)
        start["intruders"] = start["intruders"][:n]
        sweeps.append(start)
        for f, vals in own.items():
            sweeps += [_set(start, f, v, False) for v in vals]
        for f, vals in intr.items():
            sweeps += [_set(start, f, v, True) for v in vals if n]
    O, I, M = batch_inputs([w for w in sweeps if _valid(w)])
    rng = np.random.default_rng(seed)
    rO = {f: (np.asarray(own[f], dtype=O[f].dtype)[rng.integers(len(own[f]), size=samples)] if f in own
              else np.full(samples, base["ownship"][f], dtype=O[f].dtype)) for f in O}
    rM = np.arange(MAX_INTRUDERS)[:, None] < rng.integers(MAX_INTRUDERS + 1, size=samples)[None, :]
    rI = {}
    for f in I:
        vals = np.asarray(intr.get(f, [base["intruders"][0][f]]), dtype=I[f].dtype)
        pick = rng.integers(len(vals), size=(samples, MAX_INTRUDERS)).T  # row-major draws: the committed table's
        rI[f] = np.where(rM, vals[pick], MISSING[f]).astype(I[f].dtype)
    swap = rM[1] & (rI["distance_m"][1] < rI["distance_m"][0])
    for f in rI:
        rI[f][:, swap] = rI[f][::-1, swap]
    return ({f: np.concatenate([O[f], rO[f]]) for f in O}, {f: np.concatenate([I[f], rI[f]], axis=1) for f in I},
            np.concatenate([M, rM], axis=1))


def row(O: dict, I: dict, M: np.ndarray, r: int) -> dict[str, Any]:
    """Row r of the columns as an observation dict (missing values back to null)."""
    def clean(v):
        v = v.item() if isinstance(v, np.generic) else v
        return None if isinstance(v, float) and v != v else v
    return {"ownship": {f: clean(O[f][r]) for f in O},
            "intruders": [{f: clean(I[f][k, r]) for f in I} for k in range(MAX_INTRUDERS) if M[k, r]]}


def _valid(obs: dict) -> bool:
    try:
        Observation.model_validate(obs)
    except ValueError:
        return False
    d = [i["distance_m"] for i in obs["intruders"]]
    return d == sorted(d)


# -- cells and findings --------------------------------------------------------------

class _Truth:
    """Atom truth values and rule hits of witness columns: what tells cells apart."""

    def __init__(self, engine: Engine, atoms: list[Atom]):
        c = engine.compiled
        self.engine, self.atoms = engine, atoms
        # the selected action per first rule; a row no rule fires (index -1) reads hold
        self.codes = np.append(engine._rule_codes, np.int8(engine.actions.names.index("hold")))
        self.rule_atoms = compile_table({a.text: a.expr for a in atoms if not a.override}, c.scope, engine.seed)
        self.over_atoms = compile_table({a.text: a.expr for a in atoms if a.override}, c.override_scope, engine.seed)

    def __call__(self, O, I, M):
        """(T atoms, H hits, first rule, selected action codes, first override) per row."""
        e = engine = self.engine
        F, hits = e.evaluate(O, I, M)
        n = M.shape[1]
        H = np.stack(hits, axis=1)
        first, _ = first_hits(hits, n)
        codes = np.take(self.codes, first)
        names = np.array(engine.actions.names, dtype=object)[codes]
        cols = iter(self.rule_atoms(O, I, M, e.parameters, F, {})[1])
        over_cols = iter(self.over_atoms(O, I, M, e.parameters, F, {"action_code": codes, "action": names})[1])
        T = np.stack([next(over_cols if a.override else cols) for a in self.atoms], axis=1) if self.atoms \
            else np.zeros((n, 0), bool)
        over_first, _ = first_hits(e.override_hits(O, I, M, F, codes), n)
        return T, H, first, codes, over_first

    def keys(self, O, I, M) -> np.ndarray:
        """One opaque key per row: its atom truth vector and rule hits, packed into bytes."""
        T, H, *_ = self(O, I, M)
        bits = np.packbits(np.concatenate([T, H], axis=1), axis=1)
        return np.ascontiguousarray(bits).view(f"V{bits.shape[1]}").ravel()


def _take(O, I, M, rows):
    return {f: v[rows] for f, v in O.items()}, {f: v[:, rows] for f, v in I.items()}, M[:, rows]


def _join(parts):
    return ({f: np.concatenate([p[0][f] for p in parts]) for f in parts[0][0]},
            {f: np.concatenate([p[1][f] for p in parts], axis=1) for f in parts[0][1]},
            np.concatenate([p[2] for p in parts], axis=1))


def _mutations(O, I, M, rows, own: dict, intr: dict, base_intruder: dict):
    """Copies of the given rows with one field set to each of its candidates (an intruder
    field in one slot at a time), or with the intruder count changed; kept when valid."""
    parts = []
    for f, vals in own.items():
        o, i, m = _take(O, I, M, np.repeat(rows, len(vals)))
        o[f] = np.tile(np.asarray(vals, dtype=O[f].dtype), len(rows))
        parts.append((o, i, m))
    for f, vals in intr.items():
        for k in range(MAX_INTRUDERS):
            o, i, m = _take(O, I, M, np.repeat(rows, len(vals)))
            col = i[f].copy()
            col[k] = np.where(m[k], np.tile(np.asarray(vals, dtype=I[f].dtype), len(rows)), col[k])
            i[f] = col
            parts.append((o, i, m))
    for count in range(MAX_INTRUDERS + 1):
        o, i, m = _take(O, I, M, rows)
        m = np.repeat(np.arange(MAX_INTRUDERS)[:, None] < count, len(rows), axis=1)
        for f in i:
            fill = np.asarray([base_intruder[f]], dtype=I[f].dtype)[0]
            col = np.where(m & ~M[:, rows], fill, i[f])  # a new slot takes the base intruder
            i[f] = np.where(m, col, MISSING[f]).astype(I[f].dtype)
        parts.append((o, i, m))
    o, i, m = _join(parts)
    ok = ~m[1] | (i["distance_m"][0] <= i["distance_m"][1]) if "distance_m" in i else np.ones(m.shape[1], bool)
    return _take(o, i, m, np.flatnonzero(ok))


def _neighbours(rows, moves: int, own: dict, intr: dict, base_intruder: dict, chunk: int = 4096):
    """Batches of the rows within `moves` single-field changes of these rows, streamed (the
    last layer is never held whole: two moves from the shipped spec's cells are 33M rows)."""
    layer = rows
    for depth in range(moves):
        kept = []
        for start in range(0, layer[2].shape[1], chunk):
            part = _take(*layer, np.arange(start, min(layer[2].shape[1], start + chunk)))
            batch = _mutations(*part, np.arange(part[2].shape[1]), own, intr, base_intruder)
            if batch[2].shape[1]:
                yield batch
                if depth + 1 < moves:
                    kept.append(batch)
        if not kept:
            return
        layer = _join(kept)


def _cells(truth: _Truth, O, I, M, own: dict, intr: dict, base_intruder: dict, moves: int = 1):
    """Representative rows, one per distinct key (those of the witnesses, then closed: every
    row within `moves` single-field changes of each new cell's witness is tried, until none
    finds a new cell; it ends, as each round adds a cell and the candidates are finite), and
    how many rows were tried."""
    keys = truth.keys(O, I, M)
    uniq, idx = np.unique(keys, return_index=True)
    seen = {bytes(u) for u in uniq.tolist()}
    reps = [_take(O, I, M, np.sort(idx))]
    frontier, tried = reps[0], M.shape[1]
    while True:
        fresh = []
        for batch in _neighbours(frontier, moves, own, intr, base_intruder):
            keys = truth.keys(*batch)
            tried += len(keys)
            uniq, idx = np.unique(keys, return_index=True)
            new = sorted(j for u, j in zip(uniq.tolist(), idx.tolist()) if bytes(u) not in seen)
            if new:
                seen.update(bytes(keys[j]) for j in new)
                fresh.append(_take(*batch, np.asarray(new)))
        if not fresh:
            break
        frontier = _join(fresh)
        reps.append(frontier)
    return _join(reps), tried


def analyse(engine: Engine, samples: int = SAMPLES, seed: int = 0, moves: int = 1) -> Analysis:
    """Cells and findings. `moves`: how many single-field changes from each cell's witness the
    closure tries (1: seconds; 2: ~1 minute for the shipped spec, a deeper check)."""
    c = engine.compiled
    atoms = atoms_of(engine)
    truth = _Truth(engine, atoms)
    own, intr, base = candidates(engine)
    O, I, M = witnesses(engine, samples, seed, (own, intr, base))
    (O, I, M), tried = _cells(truth, O, I, M, own, intr, base["intruders"][0], moves)
    T, H, first, codes, over_first = truth(O, I, M)
    over_ids = [r.id for r, _ in c.overrides]
    cells = []
    for r in range(M.shape[1]):
        hits = [engine.rule_ids[k] for k in np.flatnonzero(H[r])]
        rid = engine.rule_ids[first[r]] if first[r] >= 0 else None
        selected = engine.rule_actions[first[r]] if rid else None
        oid = over_ids[over_first[r]] if rid and over_first[r] >= 0 else None
        final = None if rid is None else next((o.then for o, _ in c.overrides if o.id == oid), selected)
        cells.append(Cell(tuple(bool(x) for x in T[r]), row(O, I, M, r), hits, rid, selected, oid, final))
    cells.sort(key=lambda cell: (engine.rule_ids.index(cell.rule_id) if cell.rule_id else -1, cell.override_id or "",
                                 tuple(not x for x in cell.truth)))
    result = Analysis(atoms, cells, witnesses_tried=tried)
    for cell in cells:
        if not cell.hits:
            result.findings.append(Finding("gap", "no rule fires", cell.witness))
        elif engine.spec.hit_policy == "UNIQUE" and len(cell.hits) > 1:
            result.findings.append(Finding("overlap", f"rules {cell.hits} all fire under UNIQUE", cell.witness))
    firsts = {cell.rule_id for cell in cells}
    for rid in engine.rule_ids:
        if rid not in firsts:
            masked_by = sorted({cell.rule_id for cell in cells if rid in cell.hits} - {None})
            why = f"masked by {masked_by} under FIRST" if masked_by else "its condition never holds"
            wit = next((cell.witness for cell in cells if rid in cell.hits), None)
            result.findings.append(Finding("masked", f"rule {rid!r} never decides: {why}", wit))
    fired = {cell.override_id for cell in cells}
    for o, _ in c.overrides:
        if o.id not in fired:
            result.findings.append(Finding("unreachable-override", f"override {o.id!r} never fires"))
    return result


def table_rows(engine: Engine, analysis: Analysis) -> tuple[list[str], list[list[str]]]:
    header = [a.text for a in analysis.atoms] + ["rule", "selected", "override", "action"]
    rows = [["T" if t else "F" for t in cell.truth] +
            [cell.rule_id or "(none)", cell.selected or "", cell.override_id or "", cell.action or ""]
            for cell in analysis.cells]
    return header, rows


def atom_lines(atoms: list[Atom]) -> list[str]:
    return [f"P{k + 1}: {a.text}" for k, a in enumerate(atoms)]


__all__ = ["analyse", "Analysis", "Cell", "Finding", "table_rows", "atoms_of", "candidates", "witnesses"]
