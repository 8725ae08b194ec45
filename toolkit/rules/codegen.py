"""Compile checked condition trees to Python source, scalar and numpy-batched.

Scalar: `O` ownship dict, `I` tuple of intruder dicts (missing slots are MISSING), `P`
parameters, `F` features, `X` extras. Batch: the same names bound to numpy arrays, O[f]
of shape (n,), I[f] of shape (n, 2), M the (n, 2) presence mask.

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
from typing import Any, Callable

import numpy as np

from toolkit.spec.observation import ACTIONS
from toolkit.spec.expr import ARITH, BOOL, CMP, INTRUDER_TYPES, MAX_INTRUDERS, OWNSHIP_TYPES, STR, ExprError, Expr, Scope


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


class _Gen:
    def __init__(self, batch: bool):
        self.batch = batch
        self.where = "None"  # batch: name of the rows an enclosing `and` still needs

    def __call__(self, node: ast.AST, loop: str | None = None) -> str:
        g, b = self, self.batch
        if isinstance(node, ast.Constant):
            return repr(node.value)
        if isinstance(node, ast.Name):
            n = node.id
            if n == loop:
                return "_I"
            if n in ("true", "false"):
                return str(n == "true")
            if n == "intruders":
                return "I"
            ref = f"{node._kind}[{n!r}]"  # type: ignore[attr-defined]
            return f"_np.asarray({ref})[..., None]" if b and loop and node._kind != "P" else ref  # type: ignore
        if isinstance(node, ast.Attribute):
            if isinstance(node.value, ast.Name) and node.value.id == "ownship":
                return f"O[{node.attr!r}][:, None]" if b and loop else f"O[{node.attr!r}]"
            if isinstance(node.value, ast.Name) and node.value.id == loop:
                return f"I[{node.attr!r}]" if b else f"_I[{node.attr!r}]"
            k = node.value.slice.value
            sub = f"I[{node.attr!r}][:, {k}]" if b else f"I[{k}][{node.attr!r}]"
            return f"{sub}[:, None]" if b and loop else sub
        if isinstance(node, ast.BoolOp) and b and not loop and isinstance(node.op, ast.And):
            outer, self.where = self.where, "_W"
            parts = [f"lambda _W: {g(v, loop)}" for v in node.values]
            self.where = outer
            return f"_seq_and({outer}, [{', '.join(parts)}])"
        if isinstance(node, ast.BoolOp):
            op = (" & " if isinstance(node.op, ast.And) else " | ") if b else \
                (" and " if isinstance(node.op, ast.And) else " or ")
            return "(" + op.join(g(v, loop) for v in node.values) + ")"
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.Not):
                return f"(~{g(node.operand, loop)})" if b else f"(not {g(node.operand, loop)})"
            return f"({'-' if isinstance(node.op, ast.USub) else '+'}{g(node.operand, loop)})"
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.Div) and not b:
                return f"_div({g(node.left, loop)}, {g(node.right, loop)})"
            return f"({g(node.left, loop)} {ARITH[type(node.op)]} {g(node.right, loop)})"
        if isinstance(node, ast.Compare):
            parts, left = [], node.left
            for op, right in zip(node.ops, node.comparators):
                code = _action_code(left, right) if b else None
                parts.append(f"(X['action_code'] {CMP[type(op)]} {code})" if code is not None else
                             f"({g(left, loop)} {CMP[type(op)]} {g(right, loop)})")
                left = right
            return "(" + (" & " if b else " and ").join(parts) + ")"
        if isinstance(node, ast.IfExp):
            if b:
                return f"_np.where({g(node.test, loop)}, {g(node.body, loop)}, {g(node.orelse, loop)})"
            return f"({g(node.body, loop)} if {g(node.test, loop)} else {g(node.orelse, loop)})"
        if isinstance(node, ast.Call):
            fn = node.func.id
            if fn in ("any", "all"):
                gen = node.args[0]
                var = gen.generators[0].target.id
                conds = [gen.elt, *gen.generators[0].ifs]
                if b:
                    body = " & ".join(f"_np.broadcast_to({g(c, var)}, M.shape)" for c in conds[1:])
                    elt = f"_np.broadcast_to({g(gen.elt, var)}, M.shape)"
                    guard = f"(M & {body})" if body else "M"
                    return f"_any2({guard} & {elt})" if fn == "any" else f"_all2(~{guard} | {elt})"
                ifs = "".join(f" if {g(c, var)}" for c in conds[1:])
                return f"{fn}({g(gen.elt, var)} for _I in I if _I is not MISSING{ifs})"
            if fn == "len":
                return ("_len2(M)[:, None]" if loop else "_len2(M)") if b else "sum(1 for _I in I if _I is not MISSING)"
            args = [g(a, loop) for a in node.args]
            if fn == "coin":
                return f"_coin({', '.join(args)}, {'None' if loop else self.where})" if b else f"_coin({', '.join(args)})"
            if fn == "known":
                return f"(~_np.isnan({args[0]}))" if b else f"({args[0]} == {args[0]})"
            if b:
                npfn = {"min": "_np.minimum", "max": "_np.maximum", "abs": "_np.abs"}[fn]
                out = args[0]
                for a in args[1:]:
                    out = f"{npfn}({out}, {a})"
                return out if fn != "abs" else f"_np.abs({args[0]})"
            return f"{fn}({', '.join(args)})"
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
    return _compile(exprs, scope, _Gen(False), env)


def compile_batch(exprs: dict[str, Expr], scope: Scope, seed: int) -> dict[str, Callable]:
    """name -> f(O, I, M, P, F, X) evaluating arrays of observations."""
    def coin(a, b, where):
        a, b = np.broadcast_arrays(a, b)
        out = np.zeros(a.shape, bool)
        rows = np.ones(a.shape, bool) if where is None else np.broadcast_to(where, a.shape)
        out[rows] = [coin_value(seed, x, y) for x, y in zip(a[rows], b[rows])]
        return out

    env = {"_np": np, "_coin": coin, "_seq_and": _seq_and, "_any2": _any2, "_all2": _all2,
           "_len2": _len2}
    return _compile(exprs, scope, _Gen(True), env)


def _any2(v: np.ndarray) -> np.ndarray:
    """Reduce over the two intruder slots; column ops are ~25x faster than .any(axis=1)."""
    return v[:, 0] | v[:, 1]


def _all2(v: np.ndarray) -> np.ndarray:
    return v[:, 0] & v[:, 1]


def _len2(m: np.ndarray) -> np.ndarray:
    return m[:, 0].astype(np.int8) + m[:, 1]


def _seq_and(where, parts):
    """`a and b and ...` over arrays, telling each operand which rows can still be true.

    Expensive operands (the coin) then run only on those rows; rows outside `where` are
    don't-cares, since an enclosing `and` already rules them out.
    """
    acc = None
    for part in parts:
        rows = where if acc is None else acc if where is None else acc & where
        value = part(rows)
        acc = value if acc is None else acc & value
    return acc


def _compile(exprs, scope, gen, env) -> dict[str, Callable]:
    args = "O, I, M, P, F, X" if gen.batch else "O, I, P, F, X"
    out = {}
    for name, e in exprs.items():
        mark_kinds(e.tree, scope)
        src = f"lambda {args}: {gen(e.tree)}"
        out[name] = eval(compile(src, f"<{name}>", "eval"), dict(env))  # checked tree only
        out[name].source = src
    return out


def _dtype(t: str):
    return bool if t == BOOL else object if t == STR else float


def batch_inputs(observations) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    """Column arrays (O, I, M) of a list of Observation (or dicts of the same shape)."""
    rows = [o if isinstance(o, dict) else o.model_dump() for o in observations]
    own = [r["ownship"] for r in rows]
    O = {f: np.array([o[f] for o in own], dtype=_dtype(t)) for f, t in OWNSHIP_TYPES.items()}
    M = np.array([[k < len(r["intruders"]) for k in range(MAX_INTRUDERS)] for r in rows], dtype=bool)
    M = M.reshape(len(rows), MAX_INTRUDERS)
    I = {}
    for f, t in INTRUDER_TYPES.items():
        miss = MISSING[f]
        col = [[(miss if (v := i.get(f, miss)) is None else v) for i in r["intruders"][:MAX_INTRUDERS]]
               + [miss] * (MAX_INTRUDERS - len(r["intruders"])) for r in rows]
        I[f] = np.array(col, dtype=_dtype(t)).reshape(len(rows), MAX_INTRUDERS)
    return O, I, M


def scalar_inputs(observation) -> tuple[dict[str, Any], tuple[dict[str, Any], ...]]:
    row = observation if isinstance(observation, dict) else observation.model_dump()
    intr = [{f: (math.nan if v is None else v) for f, v in i.items()} for i in row["intruders"]]
    intr += [MISSING] * (MAX_INTRUDERS - len(intr))
    return row["ownship"], tuple(intr)
