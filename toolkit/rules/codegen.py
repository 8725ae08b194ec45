"""Compile checked condition trees to Python source, scalar and numpy-batched.

Scalar: `O` ownship dict, `I` tuple of intruder dicts (missing slots are MISSING), `P`
parameters, `F` features, `X` extras; one generated function per expression. Batch: the
same names bound to numpy arrays, O[f] of shape (n,), I[f] and the presence mask M
slot-major, shape (2, n); one straight-line kernel per table (features + rules, or the
overrides).

Both follow the language's three-valued logic (README, "The condition language"): a
missing number is NaN, a missing condition is None in the scalar path and "neither true
nor false" in the batch path, which carries each condition as two masks. Only trees that
toolkit.spec.expr checked reach `compile`, so this is not `eval` of arbitrary Python.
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

from toolkit.spec.expr import (ARITH, BOOL, CMP, INTRUDER_TYPES, MAX_INTRUDERS, NUM, OWNSHIP_TYPES, STR, Expr, ExprError,
                               Scope, arith_chain)


@functools.lru_cache(maxsize=1 << 16)
def coin_value(seed: int, a: str, b: str) -> bool:
    """Seeded fair coin on the unordered pair {a, b}; the two orders get opposite values."""
    lo, hi = sorted((a, b))
    bit = hashlib.sha256(f"{seed}\x1f{lo}\x1f{hi}".encode()).digest()[0] & 1
    return bool(bit) == (a == lo) if a != b else False


MISSING = {f: (math.nan if t == NUM else None) for f, t in INTRUDER_TYPES.items()}
"""An absent intruder slot in the scalar path: NaN numbers, None strings and booleans. The
batch columns of an absent slot hold NaN, False and None (see batch_inputs); the presence
mask M, not the fill, is what makes them missing."""


def _div(a, b):
    """Division with the language's semantics: by zero (or a missing operand) is missing."""
    return math.nan if b == 0 else a / b


def _min(*values):
    """min skipping missing operands, as SQL's MIN (and numpy's fmin): missing only if all are."""
    present = [v for v in values if v == v]
    return min(present) if present else math.nan


def _max(*values):
    present = [v for v in values if v == v]
    return max(present) if present else math.nan


def always_known(node: ast.AST, loop: str | None = None) -> bool:
    """Whether a checked expression can never be missing, whatever the observation: what lets
    both code generators drop a missing-value test. Conservative: arithmetic may overflow
    into NaN (inf - inf) and an input number may be NaN, so only constants, parameters and
    `len` are known numbers; strings and booleans are known unless read from a fixed
    intruder slot; features count as maybe missing."""
    if isinstance(node, ast.Constant):
        return True
    if isinstance(node, ast.Name):
        return node.id in ("true", "false", "intruders") or getattr(node, "_kind", None) in ("P", "X") \
            or node.id == loop
    if isinstance(node, ast.Attribute):
        base = node.value
        if node._type == NUM:  # type: ignore[attr-defined]
            return False
        return isinstance(base, ast.Name) and base.id in ("ownship", loop)
    if isinstance(node, ast.Call):
        fn = node.func.id  # type: ignore[attr-defined]
        if fn in ("len", "known"):
            return True
        if fn in ("any", "all"):
            gen = node.args[0]  # type: ignore[attr-defined]
            var = gen.generators[0].target.id
            return all(always_known(c, var) for c in [*gen.generators[0].ifs, gen.elt])
        return fn == "coin" and all(always_known(a, loop) for a in node.args)
    if isinstance(node, (ast.Compare, ast.BoolOp, ast.IfExp)) or \
            isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
        return all(always_known(c, loop) for c in ast.iter_child_nodes(node) if isinstance(c, ast.expr))
    return False  # arithmetic, min, max, abs


class _Leaves:
    """Constants, names and observation fields, which both flavours read the same way but for
    where an intruder's field lives (`loop_field`, `slot_field`) and what a name means (`name`).
    Numbers are floats (an integer literal too), so both flavours compute in IEEE doubles."""

    loop_field = "_I[{attr!r}]"
    slot_field = "I[{k}][{attr!r}]"

    def name(self, node: ast.Name, loop: str | None) -> str:
        return f"{node._kind}[{node.id!r}]"  # type: ignore[attr-defined]

    def leaf(self, node: ast.AST, loop: str | None) -> str | None:
        if isinstance(node, ast.Constant):
            v = node.value
            return repr(v) if isinstance(v, (bool, str)) else repr(float(v))
        if isinstance(node, ast.Name):
            return str(node.id == "true") if node.id in ("true", "false") else self.name(node, loop)
        if isinstance(node, ast.Attribute):
            if isinstance(node.value, ast.Name) and node.value.id == "ownship":
                return f"O[{node.attr!r}]"
            if isinstance(node.value, ast.Name) and node.value.id == loop:
                return self.loop_field.format(attr=node.attr)
            return self.slot_field.format(k=node.value.slice.value, attr=node.attr)
        return None


class _Scalar(_Leaves):
    """One observation: the statements of a Python function over plain dicts and floats, in
    three-valued logic (a missing boolean is None, a missing number NaN, a missing string
    None). Every intermediate value goes into a local, and `and`/`or` chains, comparison
    chains and arithmetic chains become flat sequences of statements, so neither the length
    of a chain nor the size of an expression nests the generated code (compile time grows
    linearly, and no parser limit on nested parentheses is met); only the spec's own nesting
    nests `if` blocks, and expr.MAX_DEPTH bounds it. `and`/`or` and the loops stop early
    where the result is decided, as Python does."""

    def __init__(self):
        self.lines: list[str] = []
        self.depth, self.count = 1, 0

    def put(self, line: str) -> None:
        self.lines.append("    " * self.depth + line)

    def tmp(self, value: str | None = None) -> str:
        self.count += 1
        name = f"_v{self.count}"
        if value is not None:
            self.put(f"{name} = {value}")
        return name

    def name(self, node: ast.Name, loop: str | None) -> str:
        return "_I" if node.id == loop else "I" if node.id == "intruders" else super().name(node, loop)

    def __call__(self, node: ast.AST, loop: str | None = None) -> str:
        """Statements computing `node`; returns a name or a leaf holding its value."""
        if (leaf := self.leaf(node, loop)) is not None:
            return leaf
        if isinstance(node, ast.BoolOp):
            return self.kleene([lambda v=v: self(v, loop) for v in node.values], isinstance(node.op, ast.And))
        if isinstance(node, ast.UnaryOp):
            v = self(node.operand, loop)
            if isinstance(node.op, ast.Not):
                return self.tmp(f"None if {v} is None else not {v}")
            return self.tmp(f"-{v}" if isinstance(node.op, ast.USub) else f"+{v}")
        if isinstance(node, ast.BinOp):
            first, chain = arith_chain(node)
            acc = self(first, loop)
            for op, right in chain:
                r = self(right, loop)
                acc = self.tmp(f"_div({acc}, {r})" if isinstance(op, ast.Div) else f"{acc} {ARITH[type(op)]} {r}")
            return acc
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
            values = [self(operands[0], loop)]

            def part(k):
                values.append(self(operands[k + 1], loop))
                return self.compare(operands[k], node.ops[k], operands[k + 1], values[k], values[k + 1], loop)
            return self.kleene([lambda k=k: part(k) for k in range(len(node.ops))], True)
        if isinstance(node, ast.IfExp):
            c, out = self(node.test, loop), self.tmp()
            missing = "_nan" if node._type == NUM else "None"  # type: ignore[attr-defined]
            for head, branch in ((f"if {c} is True:", node.body), (f"elif {c} is False:", node.orelse)):
                if head.startswith("elif") and always_known(node.test, loop):
                    head = "else:"
                self.put(head)
                self.depth += 1
                self.put(f"{out} = {self(branch, loop)}")
                self.depth -= 1
            if not always_known(node.test, loop):
                self.put(f"else: {out} = {missing}")
            return out
        if isinstance(node, ast.Call):
            return self.call(node, loop)
        raise ExprError("internal: unexpected node", ast.unparse(node))

    def kleene(self, operands, conj: bool) -> str:
        """Kleene `and` (conj) or `or` of thunks that emit an operand and return its value;
        an operand is computed only while the result is undecided."""
        stop, keep = ("False", "True") if conj else ("True", "False")
        first = operands[0]()
        if len(operands) == 1:
            return first
        acc = first if re.fullmatch(r"_v\d+", first) else self.tmp(first)  # a fresh local of ours: reuse it
        for operand in operands[1:]:
            self.put(f"if {acc} is not {stop}:")
            self.depth += 1
            v = operand()
            self.put(f"if {v} is not {keep}: {acc} = {v}")
            self.depth -= 1
        return acc

    def compare(self, left, op, right, a: str, b: str, loop) -> str:
        """`a op b`: missing if an operand is (NaN for numbers, None otherwise)."""
        test = " or ".join(f"{v} != {v}" if left._type == NUM else f"{v} is None"  # type: ignore[attr-defined]
                           for v, n in ((a, left), (b, right)) if not always_known(n, loop))
        value = f"{a} {CMP[type(op)]} {b}"
        return self.tmp(f"None if {test} else {value}" if test else value)

    def call(self, node: ast.Call, loop) -> str:
        fn = node.func.id  # type: ignore[attr-defined]
        if fn in ("any", "all"):
            gen = node.args[0]
            var = gen.generators[0].target.id
            decided = "True" if fn == "any" else "False"
            acc = self.tmp("False" if fn == "any" else "True")
            self.put("for _I in I:")
            self.depth += 1
            self.put("if _I is MISSING: continue")
            for c in gen.generators[0].ifs:  # an intruder counts only where the `if` is true
                self.put(f"if {self(c, var)} is not True: continue")
            e = self(gen.elt, var)
            self.put(f"if {e} is {decided}:")
            self.put(f"    {acc} = {decided}")
            self.put("    break")
            self.put(f"if {e} is None: {acc} = None")
            self.depth -= 1
            return acc
        if fn == "len":
            return self.tmp(f"float({' + '.join(f'(I[{k}] is not MISSING)' for k in range(MAX_INTRUDERS))})")
        args = [self(a, loop) for a in node.args]
        if fn == "known":
            return self.tmp(f"{args[0]} == {args[0]}")
        if fn == "coin":
            test = " or ".join(f"{v} is None" for v, n in zip(args, node.args) if not always_known(n, loop))
            value = f"_coin({args[0]}, {args[1]})"
            return self.tmp(f"None if {test} else {value}" if test else value)
        return self.tmp(f"{'_' + fn if fn != 'abs' else fn}({', '.join(args)})")


def _has_coin(node: ast.AST) -> bool:
    return any(isinstance(n, ast.Call) and getattr(n.func, "id", None) == "coin" for n in ast.walk(node))


class _Kernel(_Leaves):
    """Many observations: one straight-line numpy function for a whole table of expressions.

    A condition is two masks, where it is true (`t`) and where it is false (`f`); where
    neither holds it is missing. Comparisons of NaN (a missing number) are false in IEEE
    arithmetic, so `a < b` is true where `a < b` and false where `a >= b`, with no test for
    missing values at all; `not` swaps the two masks; Kleene `and` is (t1 & t2, f1 | f2).
    Each mask is generated only when something asks for it (a rule needs only `t`; `not
    near` needs the `f` of `near`).

    Every distinct subexpression is computed once (value numbering on the generated source),
    so an atom shared by several features, or a feature shared by several rules, costs one
    numpy pass. Intruder columns are slot-major, shape (slots, n), so every pass over a slot
    is contiguous and ownship columns (n,) broadcast against them as they are.
    """

    loop_field = "I[{attr!r}]"
    slot_field = "I[{attr!r}][{k}]"

    def __init__(self, actions: list[str]):
        self.actions = actions  # the spec's, in order: what X['action_code'] indexes
        self.lines: list[str] = []
        self.memo: dict[str, str] = {}
        self.features: dict[str, ast.AST] = {}  # feature name -> its tree, computed in the kernel
        self.where = "None"  # the rows an enclosing `and` still needs (for the coin)

    def emit(self, src: str) -> str:
        name = self.memo.get(src)
        if name is None:
            name = self.memo[src] = f"_t{len(self.memo)}"
            self.lines.append(f"{name} = {src}")
        return name

    def _fold(self, op: str, parts: list[str]) -> str:
        acc = parts[0]
        for p in parts[1:]:
            acc = self.emit(f"({acc} {op} {p})")
        return acc

    def feature(self, name: str, gen: Callable[[ast.AST], str]) -> str:
        """A feature's column, for every row (not only those an enclosing `and` leaves open),
        so that every rule shares one computation and the exported value is complete."""
        outer, self.where = self.where, "None"
        try:
            return gen(self.features[name])
        finally:
            self.where = outer

    # -- numbers and strings -------------------------------------------------------------
    def num(self, node: ast.AST, loop: str | None = None) -> str:
        """A float array, NaN where missing."""
        if isinstance(node, ast.Name) and getattr(node, "_kind", None) == "F" and node.id in self.features:
            return self.feature(node.id, self.num)
        if (leaf := self.leaf(node, loop)) is not None:
            return leaf
        if isinstance(node, ast.UnaryOp):
            return self.emit(f"({'-' if isinstance(node.op, ast.USub) else '+'}{self.num(node.operand, loop)})")
        if isinstance(node, ast.BinOp):
            first, chain = arith_chain(node)
            acc = self.num(first, loop)
            for op, right in chain:
                r = self.num(right, loop)
                acc = self.emit(f"({acc} / _np.where({r} == 0, _np.nan, {r}))" if isinstance(op, ast.Div)
                                else f"({acc} {ARITH[type(op)]} {r})")
            return acc
        if isinstance(node, ast.IfExp):
            body, orelse = self.num(node.body, loop), self.num(node.orelse, loop)
            if always_known(node.test, loop):
                return self.emit(f"_np.where({self.t(node.test, loop)}, {body}, {orelse})")
            return self.emit(f"_np.where({self.t(node.test, loop)}, {body}, "
                             f"_np.where({self.f(node.test, loop)}, {orelse}, _np.nan))")
        fn = node.func.id  # type: ignore[attr-defined]
        if fn == "len":
            return self.emit("M.sum(axis=0, dtype=_np.float64)")
        args = [self.num(a, loop) for a in node.args]  # type: ignore[attr-defined]
        if fn == "abs":
            return self.emit(f"_np.abs({args[0]})")
        npfn = {"min": "_np.fmin", "max": "_np.fmax"}[fn]  # skip NaN operands, as SQL's MIN/MAX
        acc = args[0]
        for a in args[1:]:
            acc = self.emit(f"{npfn}({acc}, {a})")
        return acc

    def string(self, node: ast.AST, loop: str | None) -> tuple[str, str | None]:
        """A string column and the mask where it is present (None: everywhere)."""
        value = self.leaf(node, loop)
        assert value is not None
        if isinstance(node, ast.Attribute) and not always_known(node, loop):
            return value, f"M[{node.value.slice.value}]"  # type: ignore[attr-defined]
        return value, None

    # -- conditions ------------------------------------------------------------------------
    def t(self, node: ast.AST, loop: str | None = None) -> str:
        """The mask where the condition is true."""
        return self.truth(node, loop, True)

    def f(self, node: ast.AST, loop: str | None = None) -> str:
        """The mask where the condition is false."""
        return self.truth(node, loop, False)

    def truth(self, node: ast.AST, loop: str | None, pol: bool) -> str:
        if isinstance(node, ast.Constant) or isinstance(node, ast.Name) and node.id in ("true", "false"):
            value = node.value if isinstance(node, ast.Constant) else node.id == "true"
            return str(bool(value) == pol)
        if isinstance(node, ast.Name):
            if node._kind == "F" and node.id in self.features:  # type: ignore[attr-defined]
                return self.feature(node.id, lambda tree: self.truth(tree, None, pol))
            return f"{self.name(node, loop)}[{0 if pol else 1}]"  # a feature computed before: (t, f)
        if isinstance(node, ast.Attribute):
            v = self.leaf(node, loop)
            mask = None if always_known(node, loop) else f"M[{node.value.slice.value}]"  # type: ignore
            v = v if pol else self.emit(f"_np.logical_not({v})")
            return v if mask is None else self.emit(f"({v} & {mask})")
        if isinstance(node, ast.UnaryOp):  # not
            return self.truth(node.operand, loop, not pol)
        if isinstance(node, ast.BoolOp):
            conj = isinstance(node.op, ast.And) == pol  # t of `and`, f of `or`: every operand
            if not conj:
                return self._fold("|", [self.truth(v, loop, pol) for v in node.values])
            # pure operands first, so a coin runs only on the rows they leave open
            values = sorted(node.values, key=_has_coin)
            acc = self.truth(values[0], loop, pol)
            for v in values[1:]:
                outer = self.where
                if loop is None and _has_coin(v):
                    self.where = acc if outer == "None" else self.emit(f"({acc} & {outer})")
                right, self.where = self.truth(v, loop, pol), outer
                acc = self.emit(f"({acc} & {right})")
            return acc
        if isinstance(node, ast.Compare):
            parts, left = [], node.left
            for op, right in zip(node.ops, node.comparators):
                parts.append(self.compare(left, op, right, loop, pol))
                left = right
            return self._fold("&" if pol else "|", parts)
        if isinstance(node, ast.IfExp):
            c_t, c_f = self.t(node.test, loop), self.f(node.test, loop)
            b, o = self.truth(node.body, loop, pol), self.truth(node.orelse, loop, pol)
            return self.emit(f"(({c_t} & {b}) | ({c_f} & {o}))")
        if isinstance(node, ast.Call):
            return self.call(node, loop, pol)
        raise ExprError("internal: unexpected node", ast.unparse(node))

    def compare(self, left, op, right, loop, pol: bool) -> str:
        sym = CMP[type(op)]
        typ = left._type  # type: ignore[attr-defined]
        if typ == BOOL:  # equal where both are true or both false; missing if either is
            a_t, a_f, b_t, b_f = self.t(left, loop), self.f(left, loop), self.t(right, loop), self.f(right, loop)
            same = pol == (sym == "==")
            return self.emit(f"(({a_t} & {b_t}) | ({a_f} & {b_f}))" if same else f"(({a_t} & {b_f}) | ({a_f} & {b_t}))")
        if typ == STR:
            code = _action_code(left, right, self.actions)
            if code is not None:
                return self.emit(f"(X['action_code'] {sym if pol else _NEG[sym]} {code})")
            (a, ka), (b, kb) = self.string(left, loop), self.string(right, loop)
            out = self.emit(f"({a} {sym if pol else _NEG[sym]} {b})")
            for k in {ka, kb} - {None}:
                out = self.emit(f"({out} & {k})")
            return out
        a, b = self.num(left, loop), self.num(right, loop)
        # IEEE: every comparison with NaN is false, so t and f of < <= > >= need no test;
        # `a != b` is true with NaN, so where an operand may be missing, != reads a < b or a > b
        if sym in ("==", "!=") and (sym == "==") != pol and not (always_known(left, loop) and always_known(right, loop)):
            return self.emit(f"(({a} < {b}) | ({a} > {b}))")
        return self.emit(f"({a} {sym if pol else _NEG[sym]} {b})")

    def call(self, node: ast.Call, loop, pol: bool) -> str:
        fn = node.func.id  # type: ignore[attr-defined]
        if fn in ("any", "all"):
            gen = node.args[0]
            var = gen.generators[0].target.id
            guard = "M"  # an intruder counts where it is present and its `if` is true
            for c in gen.generators[0].ifs:
                guard = self.emit(f"({guard} & {self.t(c, var)})")
            elt = self.truth(gen.elt, var, pol)
            if (fn == "any") == pol:  # any is true / all is false: some counted intruder says so
                return self.emit(f"_np.logical_or.reduce({self.emit(f'({guard} & {elt})')}, axis=0)")
            return self.emit(f"_np.logical_and.reduce({self.emit(f'(~{guard} | {elt})')}, axis=0)")
        if fn == "known":
            x = self.num(node.args[0], loop)
            return self.emit(f"_np.logical_not(_np.isnan({x}))" if pol else f"_np.isnan({x})")
        # coin: codes 1 true, 0 false, -1 missing (or a row the enclosing `and` has settled)
        (a, ka), (b, kb) = (self.string(x, loop) for x in node.args)
        known = " & ".join(sorted({ka, kb, "M" if loop else None} - {None})) or "None"  # a loop: present slots
        codes = self.emit(f"_coin({a}, {b}, {'None' if loop else self.where}, {known})")
        return self.emit(f"({codes} {'>' if pol else '=='} 0)")


_NEG = {"<": ">=", "<=": ">", ">": "<=", ">=": "<", "==": "!=", "!=": "=="}


def _action_code(left: ast.AST, right: ast.AST, actions: list[str]) -> int | None:
    """`action == '<name>'` in a batch compares small integer codes (indices into the spec's
    actions), not strings (~10x faster)."""
    for name, const in ((left, right), (right, left)):
        if isinstance(name, ast.Name) and name.id == "action" and getattr(name, "_kind", None) == "X" \
                and isinstance(const, ast.Constant) and isinstance(const.value, str):
            return actions.index(const.value) if const.value in actions else -1
    return None


def mark_kinds(tree: ast.AST, scope: Scope) -> None:
    """Tag each free name with the table it reads from: P parameters, F features, X extras."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            node._kind = "F" if node.id in scope.features else "X" if node.id in scope.extra else "P"  # type: ignore


def compile_scalar(exprs: dict[str, Expr], scope: Scope, seed: int) -> dict[str, Callable]:
    """name -> f(O, I, P, F, X) evaluating one observation: True, False or None (missing) for
    a condition, a float (NaN: missing) for a number."""
    env = {"_div": _div, "_min": _min, "_max": _max, "_nan": math.nan, "MISSING": MISSING,
           "_coin": lambda a, b: coin_value(seed, a, b)}
    out = {}
    for name, e in exprs.items():
        mark_kinds(e.tree, scope)
        gen = _Scalar()
        result = gen(e.tree)
        src = "def f(O, I, P, F, X):\n" + "".join(line + "\n" for line in gen.lines) + f"    return {result}\n"
        namespace = dict(env)
        exec(compile(src, f"<{name}>", "exec"), namespace)  # checked tree only
        out[name] = namespace["f"]
        out[name].source = src
    return out


def compile_table(exprs: dict[str, Expr], scope: Scope, seed: int,
                  features: dict[str, Expr] | None = None, export: set[str] | None = None) -> Callable:
    """One kernel f(O, I, M, P, F, X) -> (features, [one column per expression]).

    The columns are where each condition is true (a rule holds only there), shape (n,).
    `features` (in spec order) are computed inside the kernel as they are needed, and those
    in `export` (default all) returned, so rules share them and the override kernel can read
    them; without them the kernel reads precomputed ones from F. A numeric feature is a
    float column (NaN: missing); a condition feature is a pair (true mask, false mask).
    """
    memo: dict[tuple[str, str], bool] = {}

    def coin(a, b, where, known):
        """int8 codes of coin(a, b): 1 true, 0 false, -1 missing or outside `where`."""
        masks = [m for m in (where, known) if m is not None]
        shape = np.broadcast_shapes(np.shape(a), np.shape(b), *(np.shape(m) for m in masks))
        a, b = np.broadcast_to(a, shape), np.broadcast_to(b, shape)
        out = np.full(shape, -1, np.int8)
        need = np.broadcast_to(True, shape)
        for mask in masks:
            need = need & mask
        rows = np.flatnonzero(need)
        a, b, flat = a.reshape(-1), b.reshape(-1), out.reshape(-1)
        pairs = list(zip(a[rows].tolist(), b[rows].tolist()))
        if len(memo) > 1 << 16:  # bounded, for engines that live over many episodes
            memo.clear()
        for p in set(pairs).difference(memo):
            memo[p] = coin_value(seed, *p)
        flat[rows] = [memo[p] for p in pairs]
        return out

    k = _Kernel(list(scope.actions))
    for name, e in (features or {}).items():
        mark_kinds(e.tree, scope)
        k.features[name] = e.tree
    outputs = []
    for e in exprs.values():
        mark_kinds(e.tree, scope)
        outputs.append(k.t(e.tree))
    exported = {}
    for name, e in (features or {}).items():
        if export is None or name in export:
            exported[name] = ((k.t(e.tree), k.f(e.tree)) if e.type == BOOL else (k.num(e.tree),))
    keep = {*outputs, *(t for ts in exported.values() for t in ts)}
    body = "".join(f"        {line}\n" for line in _free_dead(k.lines, keep)) or "        pass\n"
    feats = ", ".join(f"{name!r}: " + (f"(_b({ts[0]}, n), _b({ts[1]}, n))" if len(ts) == 2 else f"_b({ts[0]}, n)")
                      for name, ts in exported.items())
    src = (f"def kernel(O, I, M, P, F, X):\n    n = M.shape[1]\n    with _np.errstate(all='ignore'):\n{body}"
           f"    return {{{feats}}}, [{', '.join(f'_b({t}, n)' for t in outputs)}]\n")
    env = {"_np": np, "_coin": coin, "_b": lambda v, n: np.broadcast_to(v, (n,))}
    exec(compile(src, "<rule kernel>", "exec"), env)  # checked trees only
    env["kernel"].source = src
    return env["kernel"]


def truth_values(features: dict[str, Any]) -> dict[str, np.ndarray]:
    """A kernel's features as plain columns: numbers as they are, conditions as floats 1.0
    (true), 0.0 (false), NaN (missing): for display and for comparing with the scalar path."""
    return {name: (np.where(v[0], 1.0, np.where(v[1], 0.0, np.nan)) if isinstance(v, tuple) else v)
            for name, v in features.items()}


def _free_dead(lines: list[str], keep: set[str]) -> list[str]:
    """`del` each temporary after its last use: a smaller working set stays in cache (~25%)."""
    last: dict[str, int] = {}
    for k, line in enumerate(lines):
        for name in re.findall(r"\b_t\d+\b", line.split(" = ", 1)[1]):
            last[name] = k
    dies: dict[int, list[str]] = {}
    for name, k in last.items():
        if name not in keep:
            dies.setdefault(k, []).append(name)
    out = []
    for k, line in enumerate(lines):
        out.append(line)
        if k in dies:
            out.append(f"del {', '.join(sorted(dies[k], key=lambda v: int(v[2:])))}")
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
