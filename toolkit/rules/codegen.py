"""Compile checked condition trees to Python source, scalar and numpy-batched.

Scalar: `O` ownship dict, `I` tuple of intruder dicts (missing slots are MISSING), `P`
parameters, `F` features, `X` extras; one lambda per expression. Batch: the same names
bound to numpy arrays, O[f] of shape (n,), I[f] and the presence mask M slot-major, shape
(2, n); one straight-line kernel per table (features + rules, or the overrides).

Missing values (an absent intruder slot, a null time to collision) are NaN: every
comparison with NaN is false in both flavours, so the two agree by construction. Only
trees that toolkit.spec.expr checked reach `compile`, so this is not `eval` of arbitrary
Python.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import math
import re
from operator import itemgetter
from typing import Any, Callable

import numpy as np

from toolkit.spec.observation import ACTIONS
from toolkit.spec.expr import ARITH, BOOL, CMP, INTRUDER_TYPES, MAX_INTRUDERS, NUM, OWNSHIP_TYPES, STR, ExprError, Expr, Scope


@functools.lru_cache(maxsize=1 << 16)
def coin_value(seed: int, a: str, b: str) -> bool:
    """Seeded fair coin on the unordered pair {a, b}; the two orders get opposite values."""
    lo, hi = sorted((a, b))
    bit = hashlib.sha256(f"{seed}\x1f{lo}\x1f{hi}".encode()).digest()[0] & 1
    return bool(bit) == (a == lo) if a != b else False


MISSING = {f: (False if t == BOOL else "" if t == STR else math.nan) for f, t in INTRUDER_TYPES.items()}


def _div(a, b):
    try:
        return a / b
    except ZeroDivisionError:
        return math.nan if a == 0 or a != a else math.copysign(math.inf, a) * math.copysign(1, b)


class _Leaves:
    """Constants, names and observation fields, which both flavours read the same way but for
    where an intruder's field lives (`loop_field`, `slot_field`) and what a name means (`name`)."""

    loop_field = "_I[{attr!r}]"
    slot_field = "I[{k}][{attr!r}]"

    def name(self, node: ast.Name, loop: str | None) -> str:
        return f"{node._kind}[{node.id!r}]"  # type: ignore[attr-defined]

    def leaf(self, node: ast.AST, loop: str | None) -> str | None:
        if isinstance(node, ast.Constant):
            return repr(node.value)
        if isinstance(node, ast.Name):
            return str(node.id == "true") if node.id in ("true", "false") else self.name(node, loop)
        if isinstance(node, ast.Attribute):
            if isinstance(node.value, ast.Name) and node.value.id == "ownship":
                return f"O[{node.attr!r}]"
            if isinstance(node.value, ast.Name) and node.value.id == loop:
                return self.loop_field.format(attr=node.attr)
            return self.slot_field.format(k=node.value.slice.value, attr=node.attr)
        return None


class _Gen(_Leaves):
    """One observation: a Python expression over plain dicts and floats."""

    def name(self, node: ast.Name, loop: str | None) -> str:
        return "_I" if node.id == loop else "I" if node.id == "intruders" else super().name(node, loop)

    def __call__(self, node: ast.AST, loop: str | None = None) -> str:
        g = self
        if (leaf := self.leaf(node, loop)) is not None:
            return leaf
        if isinstance(node, ast.BoolOp):
            op = " and " if isinstance(node.op, ast.And) else " or "
            return "(" + op.join(g(v, loop) for v in node.values) + ")"
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.Not):
                return f"(not {g(node.operand, loop)})"
            return f"({'-' if isinstance(node.op, ast.USub) else '+'}{g(node.operand, loop)})"
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.Div):
                return f"_div({g(node.left, loop)}, {g(node.right, loop)})"
            return f"({g(node.left, loop)} {ARITH[type(node.op)]} {g(node.right, loop)})"
        if isinstance(node, ast.Compare):
            parts, left = [], node.left
            for op, right in zip(node.ops, node.comparators):
                parts.append(f"({g(left, loop)} {CMP[type(op)]} {g(right, loop)})")
                left = right
            return "(" + " and ".join(parts) + ")"
        if isinstance(node, ast.IfExp):
            return f"({g(node.body, loop)} if {g(node.test, loop)} else {g(node.orelse, loop)})"
        if isinstance(node, ast.Call):
            fn = node.func.id
            if fn in ("any", "all"):
                gen = node.args[0]
                var = gen.generators[0].target.id
                ifs = "".join(f" if {g(c, var)}" for c in gen.generators[0].ifs)
                return f"{fn}({g(gen.elt, var)} for _I in I if _I is not MISSING{ifs})"
            if fn == "len":
                return "sum(1 for _I in I if _I is not MISSING)"
            args = [g(a, loop) for a in node.args]
            if fn == "known":
                return f"({args[0]} == {args[0]})"
            return f"{'_coin' if fn == 'coin' else fn}({', '.join(args)})"
        raise ExprError("internal: unexpected node", ast.unparse(node))


def _has_coin(node: ast.AST) -> bool:
    return any(isinstance(n, ast.Call) and getattr(n.func, "id", None) == "coin" for n in ast.walk(node))


class _Kernel(_Leaves):
    """Many observations: one straight-line numpy function for a whole table of expressions.

    Every distinct subexpression is computed once (value numbering on the generated source),
    so an atom shared by several features, or a feature shared by several rules, costs one
    numpy pass. Intruder columns are slot-major, shape (slots, n), so every pass over a slot
    is contiguous and ownship columns (n,) broadcast against them as they are.
    """

    loop_field = "I[{attr!r}]"
    slot_field = "I[{attr!r}][{k}]"

    def __init__(self):
        self.lines: list[str] = []
        self.memo: dict[str, str] = {}
        self.features: dict[str, str] = {}  # feature name -> its temporary
        self.where = "None"  # the rows an enclosing `and` still needs (for the coin)

    def emit(self, src: str) -> str:
        name = self.memo.get(src)
        if name is None:
            name = self.memo[src] = f"_t{len(self.memo)}"
            self.lines.append(f"{name} = {src}")
        return name

    def name(self, node: ast.Name, loop: str | None) -> str:
        if node._kind == "F" and node.id in self.features:  # type: ignore[attr-defined]
            return self.features[node.id]
        return super().name(node, loop)

    def __call__(self, node: ast.AST, loop: str | None = None) -> str:
        g = self
        if (leaf := self.leaf(node, loop)) is not None:
            return leaf
        if isinstance(node, ast.BoolOp) and isinstance(node.op, ast.And):
            # pure operands first, so a coin runs only on the rows they leave open
            values = sorted(node.values, key=_has_coin)
            acc = g(values[0], loop)
            for v in values[1:]:
                outer = self.where
                if loop is None and _has_coin(v):
                    self.where = acc if outer == "None" else self.emit(f"({acc} & {outer})")
                right, self.where = g(v, loop), outer
                acc = self.emit(f"({acc} & {right})")
            return acc
        if isinstance(node, ast.BoolOp):
            acc = g(node.values[0], loop)
            for v in node.values[1:]:
                acc = self.emit(f"({acc} | {g(v, loop)})")
            return acc
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.Not):
                return self.emit(f"_np.logical_not({g(node.operand, loop)})")
            return self.emit(f"({'-' if isinstance(node.op, ast.USub) else '+'}{g(node.operand, loop)})")
        if isinstance(node, ast.BinOp):
            return self.emit(f"({g(node.left, loop)} {ARITH[type(node.op)]} {g(node.right, loop)})")
        if isinstance(node, ast.Compare):
            acc, left = None, node.left
            for op, right in zip(node.ops, node.comparators):
                code = _action_code(left, right)
                part = self.emit(f"(X['action_code'] {CMP[type(op)]} {code})" if code is not None else
                                 f"({g(left, loop)} {CMP[type(op)]} {g(right, loop)})")
                acc = part if acc is None else self.emit(f"({acc} & {part})")
                left = right
            return acc
        if isinstance(node, ast.IfExp):
            return self.emit(f"_np.where({g(node.test, loop)}, {g(node.body, loop)}, {g(node.orelse, loop)})")
        if isinstance(node, ast.Call):
            fn = node.func.id
            if fn in ("any", "all"):
                gen = node.args[0]
                var = gen.generators[0].target.id
                guard = "M"
                for c in gen.generators[0].ifs:
                    guard = self.emit(f"({guard} & {g(c, var)})")
                elt = g(gen.elt, var)
                if fn == "any":
                    return self.emit(f"_np.logical_or.reduce({self.emit(f'({guard} & {elt})')}, axis=0)")
                return self.emit(f"_np.logical_and.reduce({self.emit(f'(~{guard} | {elt})')}, axis=0)")
            if fn == "len":
                return self.emit("M.sum(axis=0, dtype=_np.float64)")  # a number, as in the scalar path
            args = [g(a, loop) for a in node.args]
            if fn == "coin":
                return self.emit(f"_coin({args[0]}, {args[1]}, {'None' if loop else self.where})")
            if fn == "known":
                return self.emit(f"_np.logical_not(_np.isnan({args[0]}))")
            npfn = {"min": "_np.minimum", "max": "_np.maximum", "abs": "_np.abs"}[fn]
            acc = args[0] if fn != "abs" else self.emit(f"_np.abs({args[0]})")
            for a in args[1:]:
                acc = self.emit(f"{npfn}({acc}, {a})")
            return acc
        raise ExprError("internal: unexpected node", ast.unparse(node))


def _action_code(left: ast.AST, right: ast.AST) -> int | None:
    """`action == 'hold'` in a batch compares small integer codes, not strings (~10x faster)."""
    for name, const in ((left, right), (right, left)):
        if isinstance(name, ast.Name) and name.id == "action" and getattr(name, "_kind", None) == "X" \
                and isinstance(const, ast.Constant) and isinstance(const.value, str):
            return ACTIONS.index(const.value) if const.value in ACTIONS else -1
    return None


def mark_kinds(tree: ast.AST, scope: Scope) -> None:
    """Tag each free name with the table it reads from: P parameters, F features, X extras."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            node._kind = "F" if node.id in scope.features else "X" if node.id in scope.extra else "P"  # type: ignore


def compile_scalar(exprs: dict[str, Expr], scope: Scope, seed: int) -> dict[str, Callable]:
    """name -> f(O, I, P, F, X) evaluating one observation."""
    env = {"_div": _div, "MISSING": MISSING, "_coin": lambda a, b: coin_value(seed, a, b)}
    out = {}
    for name, e in exprs.items():
        mark_kinds(e.tree, scope)
        src = f"lambda O, I, P, F, X: {_Gen()(e.tree)}"
        out[name] = eval(compile(src, f"<{name}>", "eval"), dict(env))  # checked tree only
        out[name].source = src
    return out


def compile_table(exprs: dict[str, Expr], scope: Scope, seed: int,
                  features: dict[str, Expr] | None = None) -> Callable:
    """One kernel f(O, I, M, P, F, X) -> (features, [one column per expression]).

    `features` (in spec order) are computed inside the kernel and returned, so rules share
    them; without them the kernel reads precomputed ones from F. Columns have shape (n,).
    """
    memo: dict[tuple[str, str], bool] = {}

    def coin(a, b, where):
        a, b = np.broadcast_arrays(a, b)
        out = np.zeros(a.shape, bool)
        rows = np.flatnonzero(np.broadcast_to(True if where is None else where, a.shape))
        a, b, flat = a.reshape(-1), b.reshape(-1), out.reshape(-1)
        pairs = list(zip(a[rows].tolist(), b[rows].tolist()))
        if len(memo) > 1 << 16:  # bounded, for engines that live over many episodes
            memo.clear()
        for p in set(pairs).difference(memo):
            memo[p] = coin_value(seed, *p)
        flat[rows] = [memo[p] for p in pairs]
        return out

    k = _Kernel()
    for name, e in (features or {}).items():
        mark_kinds(e.tree, scope)
        k.features[name] = k(e.tree)
    outputs = []
    for e in exprs.values():
        mark_kinds(e.tree, scope)
        outputs.append(k(e.tree))
    body = "".join(f"        {line}\n" for line in _free_dead(k.lines, {*k.features.values(), *outputs})) \
        or "        pass\n"
    feats = ", ".join(f"{name!r}: _b({t}, n)" for name, t in k.features.items())
    src = (f"def kernel(O, I, M, P, F, X):\n    n = M.shape[1]\n    with _np.errstate(all='ignore'):\n{body}"
           f"    return {{{feats}}}, [{', '.join(f'_b({t}, n)' for t in outputs)}]\n")
    env = {"_np": np, "_coin": coin, "_b": lambda v, n: np.broadcast_to(v, (n,))}
    exec(compile(src, "<rule kernel>", "exec"), env)  # checked trees only
    env["kernel"].source = src
    return env["kernel"]


def _free_dead(lines: list[str], keep: set[str]) -> list[str]:
    """`del` each temporary after its last use: a smaller working set stays in cache (~25%)."""
    last = {}
    for k, line in enumerate(lines):
        for name in re.findall(r"\b_t\d+\b", line.split(" = ", 1)[1]):
            last[name] = k
    out = []
    for k, line in enumerate(lines):
        out.append(line)
        dead = sorted((v for v, j in last.items() if j == k and v not in keep), key=lambda v: int(v[2:]))
        if dead:
            out.append(f"del {', '.join(dead)}")
    return out


def fields_of(exprs) -> tuple[list[str], list[str]]:
    """The ownship and intruder fields that these expressions read (what batch_inputs needs)."""
    own, intr = set(), set()
    for e in exprs:
        for node in ast.walk(e.tree):
            if isinstance(node, ast.Attribute):
                (own if isinstance(node.value, ast.Name) and node.value.id == "ownship" else intr).add(node.attr)
    return [f for f in OWNSHIP_TYPES if f in own], [f for f in INTRUDER_TYPES if f in intr]


def _dtype(t: str):
    return bool if t == BOOL else object if t == STR else float


def _columns(rows: list[dict], fields: list[str], types: dict[str, str]) -> dict[str, np.ndarray]:
    """Columns of these fields, read row by row (each row's dict once: ~2x faster than a pass
    per field over 100,000 scattered objects), one array per dtype, None -> NaN in floats."""
    out = {}
    for t in (NUM, BOOL, STR):
        group = [f for f in fields if types[f] == t]
        if group:
            table = np.array(list(map(itemgetter(*group), rows)), dtype=_dtype(t)).reshape(len(rows), len(group))
            out.update({f: np.ascontiguousarray(table[:, j]) for j, f in enumerate(group)})
    return {f: out[f] for f in fields}


def batch_inputs(observations, fields: tuple[list[str], list[str]] | None = None
                 ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    """Column arrays (O, I, M) of a list of Observation (or dicts of the same shape, every
    field present).

    O[f] has shape (n,); intruder columns I[f] and the presence mask M are slot-major,
    shape (MAX_INTRUDERS, n). `fields` (ownship, intruder names; see fields_of) limits the
    columns to those a spec reads. Missing values are MISSING (NaN for numbers).
    """
    own_fields, intr_fields = fields or (list(OWNSHIP_TYPES), list(INTRUDER_TYPES))
    owns: list[dict] = []
    slots: list[list[dict]] = [[] for _ in range(MAX_INTRUDERS)]
    counts: list[int] = []
    for o in observations:  # appends only: no new container per row for the collector to scan
        own, intr = (o["ownship"], o["intruders"]) if isinstance(o, dict) else (o.ownship.__dict__, o.intruders)
        owns.append(own)
        counts.append(len(intr))
        for k in range(min(len(intr), MAX_INTRUDERS)):
            slots[k].append(intr[k] if isinstance(intr[k], dict) else intr[k].__dict__)
    n = len(owns)
    O = _columns(owns, own_fields, OWNSHIP_TYPES)
    M = np.arange(MAX_INTRUDERS)[:, None] < np.array(counts, dtype=np.int64).reshape(1, n)
    I = {f: np.full((MAX_INTRUDERS, n), MISSING[f], dtype=_dtype(INTRUDER_TYPES[f])) for f in intr_fields}
    for k in range(MAX_INTRUDERS):
        rows = np.flatnonzero(M[k])
        for f, col in _columns(slots[k], intr_fields, INTRUDER_TYPES).items():
            I[f][k, rows] = col
    return O, I, M


def scalar_inputs(observation) -> tuple[dict[str, Any], tuple[dict[str, Any], ...]]:
    row = observation if isinstance(observation, dict) else observation.model_dump()
    intr = [{f: (math.nan if v is None else v) for f, v in i.items()} for i in row["intruders"]]
    intr += [MISSING] * (MAX_INTRUDERS - len(intr))
    return row["ownship"], tuple(intr)
