"""The durable_rules backend: a compiled spec as a real durable_rules ruleset.

`DurableEngine(compiled, seed)` has the interface of the native `Engine` (`decide`,
`decide_batch`, `hits`, `rule_ids`, `parameters`, `spec`) and agrees with it on every
observation with finite values. Each spec becomes one durable_rules ruleset:

* Stage 1 (selection): one durable rule per spec rule, `pri` = its position (1, 2, ...),
  each matching events with `_stage == 1`. A decision posts the observation as one event;
  under FIRST the highest-priority matching rule fires and consumes the event, so no other
  rule sees it (durable's own conflict resolution, not a Python loop).
* Stage 2 (overrides): the stage-1 action posts a second event (`_stage == 2`, `action` =
  the selected action, and the fields the override conditions read) into the same ruleset
  from inside durable's action loop (forward chaining). Override rules have `pri` 1, 2, ...
  in spec order, and a catch-all `o_none` rule with the lowest priority handles the rest.
* UNIQUE and `hits`: the observation is asserted as a fact (every matching rule fires, in
  priority order, once per satisfied `$or` branch), the firing rules are collected as a
  set, and the fact is retracted. Under UNIQUE, two firing rules are an EngineError.
`definition` is the JSON ruleset given to durable, `fields` the two stages' event fields,
`precomputed` the texts of what Python computes for durable.

What durable evaluates (the event's conditions), and what is computed in Python first:

* Every rule's and override's boolean structure (and/or/not, with `not` pushed into the
  atoms), with boolean features inlined, `any`/`all` over intruders expanded over the two
  intruder slots (`i0_present`, `i1_present`), and `x if c else y` split into cases.
* Every comparison of numbers, strings and booleans, including `+ - *` arithmetic on event
  fields (durable's `$add/$sub/$mul`, evaluated in C doubles, exactly like Python),
  `len(intruders)` (the field `n_intruders`) and `known(x)` (the fields `<x>_known`).
  Numeric features are inlined as arithmetic. Parameters are constants in the ruleset.
* Precomputed in Python by the native scalar code generator (toolkit.rules.codegen), each as
  one boolean event field `_p<n>` that durable tests: `coin(...)`, and any comparison that
  uses `/`, `min`, `max` or `abs`, or has arithmetic on both sides (durable's left operand
  must be a plain field). A comparison with arithmetic on one side and a constant on the
  other puts the constant in an event field `_k<n>` instead.
* Missing values follow the language's three-valued logic (README): each condition is
  translated twice, into a formula for "it is true" and one for "it is false" (`cond(node,
  pol)`); where it is missing, neither holds, and a rule fires only on its "true" formula.
  A missing number (an absent intruder slot, a null time to collision, a NaN input) travels
  as 0.0 plus `<field>_known: false`, and a comparison is true or false only where all its
  numeric fields are known; a boolean or string field of a fixed slot `intruders[k]` is
  guarded by `i<k>_present` (an absent slot posts false and ''). `known(x)` is false exactly
  where it is not true. What an `if` of a loop excludes (false or missing) is the negation
  of its "true" formula. Precomputed fields hold whether the native value is true (or
  false, or not true), so the native code decides missing values there. Infinite inputs
  cannot be carried (JSON) and raise ValueError.

The durable_rules 2.0.28 pitfalls are handled here, so callers never meet them:
* every decision uses the engine's one session id (no growth towards the 1024-session limit
  and its MemoryError/segfault), and posts events, which are consumed (facts, used only by
  UNIQUE/`hits`, are retracted right after);
* every event and fact carries a unique `id` (no MessageObservedException);
* durable's C JSON parser rejects exponents (`1e-09` is error 204) and reads digits without
  a point as 64-bit integers, so events are written by our own exact encoder (shortest
  round-trip digits, positional, always with a point) and asserted on the ruleset's handle,
  and ruleset constants that json.dumps would write with an exponent travel in the event;
* every engine gets its own Host and a unique ruleset name (spec hash + counter), and frees
  the C ruleset when collected or closed;
* actions take exactly one argument and record their result in Python, keyed by the event
  id; the Host runs without its background dispatch threads (no timers are used), and if an
  action still was not run by `post` it is dispatched here, so `post` returning None never
  loses a decision;
* the package is imported lazily, with a clear error where it is not installed (Python
  3.13+ has no build of durable-rules 2.0.28).
"""

from __future__ import annotations

import ast
import contextlib
import copy
import decimal
import hashlib
import itertools
import json
import math
import sys
import threading
from typing import Any, Sequence

from toolkit.rules.codegen import MISSING, compile_scalar, scalar_inputs
from toolkit.rules.engine import Decision, EngineError
from toolkit.spec.expr import (BOOL, INTRUDER_TYPES, MAX_INTRUDERS, MAX_NODES, NUM, OWNSHIP_TYPES, STR, Expr, Scope,
                               arith_chain)
from toolkit.spec.rules import CompiledSpec

__all__ = ["DurableEngine", "DurableUnavailable"]


class DurableUnavailable(ImportError):
    """durable-rules is not installed (it builds on Python 3.11-3.12 only)."""


_MODULES: dict[str, Any] = {}


def _durable():
    """The durable.engine module and the C extension, imported on first use."""
    if not _MODULES:
        try:
            from durable import engine as durable_engine
            import durable_rules_engine
        except ImportError as exc:  # pragma: no cover - depends on the interpreter
            raise DurableUnavailable(
                "the durable backend needs durable-rules 2.0.28, which builds on Python 3.11-3.12 "
                "only (pip install 'durable-rules==2.0.28'); use --engine native otherwise") from exc
        _MODULES.update(engine=durable_engine, c=durable_rules_engine)
    return _MODULES["engine"], _MODULES["c"]


# ------------------------------------------------------------------------------------------
# Boolean formulas in negation normal form, and their durable JSON
# ------------------------------------------------------------------------------------------
TRUE, FALSE = ("true",), ("false",)
_DOP = {"<": "$lt", "<=": "$lte", ">": "$gt", ">=": "$gte", "!=": "$neq"}
_FLIP = {"<": ">", "<=": ">=", ">": "<", ">=": "<=", "==": "==", "!=": "!="}   # a op b == b flip(op) a
_NEG = {"<": ">=", "<=": ">", ">": "<=", ">=": "<", "==": "!=", "!=": "=="}    # for known operands
_PYOP = {"<": lambda a, b: a < b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b,
         ">=": lambda a, b: a >= b, "==": lambda a, b: a == b, "!=": lambda a, b: a != b}
_AOP = {ast.Add: ("$add", lambda a, b: a + b), ast.Sub: ("$sub", lambda a, b: a - b),
        ast.Mult: ("$mul", lambda a, b: a * b)}
_CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}


def _and(*parts):
    out = []
    for p in parts:
        if p == FALSE:
            return FALSE
        if p == TRUE:
            continue
        out.extend(x for x in (p[1] if p[0] == "and" else [p]) if x not in out)
    return TRUE if not out else out[0] if len(out) == 1 else ("and", out)


def _or(*parts):
    out = []
    for p in parts:
        if p == TRUE:
            return TRUE
        if p == FALSE:
            continue
        out.extend(x for x in (p[1] if p[0] == "or" else [p]) if x not in out)
    return FALSE if not out else out[0] if len(out) == 1 else ("or", out)


DNF_LIMIT = 128
ARITH_LIMIT = 16  # longer arithmetic chains are computed natively


@contextlib.contextmanager
def _recursion_room():
    """Room for the standard library's recursive AST copy and unparse on a long chain (a few
    frames per link; Python-to-Python calls do not grow the C stack on 3.11+)."""
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * MAX_NODES))
    try:
        yield
    finally:
        sys.setrecursionlimit(limit)


def _dnf(f) -> int:
    """How many alternatives (conjunctions) the formula has in disjunctive normal form."""
    if f[0] == "and":
        return math.prod(_dnf(x) for x in f[1])
    if f[0] == "or":
        return sum(_dnf(x) for x in f[1])
    return 1


def _test(field: str, op: str, rhs) -> tuple:
    """An atomic durable test `field op rhs` (rhs: a constant or a durable operand)."""
    return ("test", {field: rhs} if op == "==" else {_DOP[op]: {field: rhs}})


def _flag(field: str, value: bool) -> tuple:
    return _test(field, "==", value)


def _referenced(obj) -> set[str]:
    """Event fields a durable JSON condition reads (keys that are not operators, and $m refs)."""
    out: set[str] = set()
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "$m" and isinstance(v, str):
                out.add(v)
                continue
            if not k.startswith("$") and k not in ("all", "m", "pri"):
                out.add(k)
            out |= _referenced(v)
    elif isinstance(obj, list):
        for v in obj:
            out |= _referenced(v)
    return out


def _neg(f):
    """The negation of a formula, in negation normal form (each atom's test flipped)."""
    if f == TRUE or f == FALSE:
        return FALSE if f == TRUE else TRUE
    if f[0] in ("and", "or"):
        return (_or if f[0] == "and" else _and)(*[_neg(x) for x in f[1]])
    (key, inner), = f[1].items()
    if not key.startswith("$"):  # equality: a flag flips its value, anything else is $neq
        return _flag(key, not inner) if isinstance(inner, bool) else _test(key, "!=", inner)
    (field, rhs), = inner.items()
    op = next(o for o, d in _DOP.items() if d == key)
    return _test(field, _NEG[op], rhs)


NOT_TRUE = "not true"  # the third polarity: a condition that is false or missing


def _to_json(f) -> dict:
    if f[0] == "test":
        return f[1]
    if f[0] in ("and", "or"):
        return {f"${f[0]}": [_to_json(x) for x in f[1]]}
    raise AssertionError(f)  # TRUE/FALSE are simplified away by the callers


class _Precompute(Exception):
    """This subtree is beyond durable's DSL: compute it natively into a boolean field."""


# ------------------------------------------------------------------------------------------
# The translator: checked condition trees -> formulas over flattened event fields
# ------------------------------------------------------------------------------------------
class _Fields:
    """The event's fields and how each is computed from (O, I) = codegen.scalar_inputs(obs)."""

    def __init__(self):
        self.specs: dict[str, tuple] = {}

    def own(self, f: str) -> str:
        name = f"ownship_{f}"
        self.specs.setdefault(name, ("own", f, OWNSHIP_TYPES[f]))
        return name

    def intr(self, k: int, f: str) -> str:
        name = f"i{k}_{f}"
        self.specs.setdefault(name, ("intr", k, f, INTRUDER_TYPES[f]))
        return name

    def present(self, k: int) -> str:
        name = f"i{k}_present"
        self.specs.setdefault(name, ("present", k))
        return name

    def count(self) -> str:
        self.specs.setdefault("n_intruders", ("count",))
        return "n_intruders"

    def known(self, field: str) -> str | None:
        """The `<field>_known` flag of a numeric field (None for an always-known one)."""
        spec = self.specs[field]
        if spec[0] not in ("own", "intr"):
            return None
        name = f"{field}_known"
        self.specs.setdefault(name, ("known", field))
        return name

    def const(self, value: float) -> str:
        for name, spec in self.specs.items():
            if spec[0] == "const" and spec[1] == value and math.copysign(1, spec[1]) == math.copysign(1, value):
                return name
        name = f"_k{sum(1 for s in self.specs.values() if s[0] == 'const')}"
        self.specs[name] = ("const", value)
        return name

    def precomputed(self, key: str, fn, extra: dict) -> str:
        for name, spec in self.specs.items():
            if spec[0] == "pre" and spec[1] == key:
                return name
        name = f"_p{sum(1 for s in self.specs.values() if s[0] == 'pre')}"
        self.specs[name] = ("pre", key, fn, extra)
        return name


class _Translator:
    """Checked trees of one scope -> NNF formulas whose atoms are durable tests."""

    def __init__(self, compiled: CompiledSpec, scope: Scope, fields: _Fields, seed: int):
        self.compiled, self.scope, self.fields, self.seed = compiled, scope, fields, seed

    # -- booleans ---------------------------------------------------------------------------
    def not_true(self, node: ast.AST, env: dict[str, int]):
        """Formula true exactly when `node` is false or missing (what an `if` of a loop excludes)."""
        f = _neg(self.cond(node, True, env))
        return self.precompute(node, NOT_TRUE, env) if _dnf(f) > DNF_LIMIT else f

    def cond(self, node: ast.AST, pol: bool, env: dict[str, int]):
        """Formula true exactly when `node` (a condition) is `pol` (True or False) in the
        three-valued logic; where the condition is missing, neither formula holds.

        durable_rules' matching time grows with the number of alternatives of a condition
        (its disjunctive normal form: 65,536 of them take seconds per event), so a
        sub-condition with more than DNF_LIMIT alternatives is computed natively instead."""
        f = self._cond(node, pol, env)
        if _dnf(f) > DNF_LIMIT and not isinstance(node, ast.BoolOp):  # BoolOps split below
            f = self.precompute(node, pol, env)
        return f

    def _cond(self, node: ast.AST, pol: bool, env: dict[str, int]):
        if isinstance(node, ast.BoolOp):
            parts = [[v, self.cond(v, pol, env)] for v in node.values]
            combine = _and if isinstance(node.op, ast.And) == pol else _or
            f = combine(*[p for _, p in parts])
            while _dnf(f) > DNF_LIMIT:  # the largest operand goes native until it fits
                big = max(parts, key=lambda p: _dnf(p[1]))
                if _dnf(big[1]) == 1:  # too many plain operands: all of it goes native
                    return self.precompute(node, pol, env)
                big[1] = self.precompute(big[0], pol, env)
                f = combine(*[p for _, p in parts])
            return f
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            return self.cond(node.operand, not pol, env)
        if isinstance(node, ast.Constant):
            return TRUE if bool(node.value) == pol else FALSE
        if isinstance(node, ast.Name):
            if node.id in ("true", "false"):
                return TRUE if (node.id == "true") == pol else FALSE
            if node.id in self.scope.features:
                return self.cond(self.compiled.features[node.id].tree, pol, {})
            raise AssertionError(f"unexpected boolean name {node.id!r}")
        if isinstance(node, ast.Attribute):
            return _and(*self.present_guard(node), _flag(self.leaf(node, env), pol))
        if isinstance(node, ast.IfExp):
            t, f = self.cond(node.test, True, env), self.cond(node.test, False, env)
            return _or(_and(t, self.cond(node.body, pol, env)), _and(f, self.cond(node.orelse, pol, env)))
        if isinstance(node, ast.Compare):
            left, pairs = node.left, []
            for op, right in zip(node.ops, node.comparators):
                pairs.append(self.compare(left, _CMPOPS[type(op)], right, pol, env))
                left = right
            return _and(*pairs) if pol else _or(*pairs)
        if isinstance(node, ast.Call):
            return self.call(node, pol, env)
        raise AssertionError(f"unexpected condition node {ast.dump(node)}")

    def call(self, node: ast.Call, pol: bool, env):
        fn = node.func.id
        if fn in ("any", "all"):
            gen = node.args[0]
            var, ifs = gen.generators[0].target.id, gen.generators[0].ifs
            terms = []
            for k in range(MAX_INTRUDERS):
                inner = {**env, var: k}
                present = _flag(self.fields.present(k), True)
                absent = _flag(self.fields.present(k), False)
                # a slot counts where it is present and every `if` is true
                counted = _and(present, *[self.cond(c, True, inner) for c in ifs])
                skipped = _or(absent, *[self.not_true(c, inner) for c in ifs])
                if (fn == "any") == pol:  # any true / all false: some counted slot says so
                    terms.append(_and(counted, self.cond(gen.elt, pol, inner)))
                else:  # any false / all true: every slot is skipped or says so
                    terms.append(_or(skipped, self.cond(gen.elt, pol, inner)))
            return (_or if (fn == "any") == pol else _and)(*terms)
        if fn == "known":
            try:
                cases = self.num(node.args[0], env)
            except _Precompute:
                return self.precompute(node, pol, env)
            out = []  # known(x) is never missing: false wherever it is not true
            for guard, _, leaves in cases:
                flags = [self.fields.known(x) for x in sorted(leaves)]
                out.append(_and(guard, *[_flag(x, True) for x in flags if x]))
            return _or(*out) if pol else _neg(_or(*out))
        # coin(...) and anything else boolean that durable cannot compute
        return self.precompute(node, pol, env)

    # -- comparisons ------------------------------------------------------------------------
    def compare(self, left, op: str, right, pol: bool, env):
        t = left._type  # type: ignore[attr-defined]  (set by the checker; both sides agree)
        if op == "!=":  # native `a != b` is `not (a == b)`, also with NaN
            op, pol = "==", not pol
        if t == BOOL:
            a, na = self.cond(left, True, env), self.cond(left, False, env)
            b, nb = self.cond(right, True, env), self.cond(right, False, env)
            return _or(_and(a, b), _and(na, nb)) if pol else _or(_and(a, nb), _and(na, b))
        if t == STR:  # a string of an absent intruder slot is missing
            lo, ro = self.string(left, env), self.string(right, env)
            guard = [*self.present_guard(left), *self.present_guard(right)]
            return _and(*guard, self.core(lo, op if pol else _NEG[op], ro))
        try:
            lcases, rcases = self.num(left, env), self.num(right, env)
            out = []
            for (gl, lo, ll), (gr, ro, lr) in itertools.product(lcases, rcases):
                flags = [x for x in (self.fields.known(f) for f in sorted(ll | lr)) if x]
                # true or false only where every operand is known (three-valued logic)
                out.append(_and(gl, gr, *[_flag(x, True) for x in flags], self.core(lo, op if pol else _NEG[op], ro)))
            return _or(*out)
        except _Precompute:
            tree = ast.Compare(left=left, ops=[{v: k for k, v in _CMPOPS.items()}[op]()], comparators=[right])
            return self.precompute(tree, pol, env)

    def core(self, lo, op: str, ro):
        """`lo op ro` on known operands: a folded constant or one durable test."""
        if lo[0] == "c" and ro[0] == "c":
            return TRUE if _PYOP[op](lo[1], ro[1]) else FALSE
        if lo == ro and lo[0] == "f":  # a known field against itself (durable refuses the test)
            return TRUE if op in ("<=", ">=", "==") else FALSE
        if any(o[0] == "c" and isinstance(o[1], float) and not math.isfinite(o[1]) for o in (lo, ro)):
            raise _Precompute  # an infinite or NaN parameter: JSON cannot carry it
        if lo[0] != "f" and ro[0] == "f":
            lo, op, ro = ro, _FLIP[op], lo
        if lo[0] != "f":
            if ro[0] == "c":  # arithmetic vs constant: the constant becomes a field
                lo, op, ro = ("f", self.fields.const(ro[1])), _FLIP[op], lo
            elif lo[0] == "c":
                lo = ("f", self.fields.const(lo[1]))
            else:
                raise _Precompute
        return _test(lo[1], op, self.operand(ro))

    def operand(self, o):
        if o[0] == "c":
            if not isinstance(o[1], float):
                return o[1]  # a string or boolean constant
            if not math.isfinite(o[1]):
                raise _Precompute  # JSON has no inf/nan
            # durable reads the ruleset through json.dumps, which writes 1e-05 (and durable
            # rejects exponents): such constants travel in the event instead, encoded exactly
            return o[1] if _plain(o[1]) else {"$m": self.fields.const(o[1])}
        if o[0] == "f":
            return {"$m": o[1]}
        return {o[1]: {"$l": self.operand(o[2]), "$r": self.operand(o[3])}}

    def string(self, node, env):
        if isinstance(node, ast.Constant):
            return ("c", node.value)
        if isinstance(node, ast.Name):
            if node.id == "action" and "action" in self.scope.extra:
                return ("f", "action")
            raise AssertionError(f"unexpected string name {node.id!r}")
        return ("f", self.leaf(node, env))

    # -- numbers ----------------------------------------------------------------------------
    def num(self, node, env) -> list[tuple[Any, tuple, frozenset]]:
        """Cases (guard, operand, numeric fields read) of a number; the guards partition."""
        one = lambda o, leaves=frozenset(): [(TRUE, o, leaves)]  # noqa: E731
        if isinstance(node, ast.Constant):
            return one(("c", float(node.value)))
        if isinstance(node, ast.Name):
            if node.id in self.scope.parameters and node.id not in self.scope.features:
                return one(("c", float(self.scope.parameters[node.id])))
            if node.id in self.scope.features:
                return self.num(self.compiled.features[node.id].tree, {})
            raise AssertionError(f"unexpected numeric name {node.id!r}")
        if isinstance(node, ast.Attribute):
            f = self.leaf(node, env)
            return one(("f", f), frozenset([f]))
        if isinstance(node, ast.UnaryOp):
            cases = self.num(node.operand, env)
            if isinstance(node.op, ast.UAdd):
                return cases
            return [(g, ("c", -o[1]) if o[0] == "c" else ("a", "$mul", o, ("c", -1.0)), lv) for g, o, lv in cases]
        if isinstance(node, ast.BinOp):
            first, chain = arith_chain(node)
            if len(chain) > ARITH_LIMIT:
                raise _Precompute  # a long chain would nest durable's JSON that deep
            cases = self.num(first, env)
            for op, right in chain:
                if type(op) not in _AOP:
                    raise _Precompute  # division: durable's C division differs on 0 and NaN
                dop, pyop = _AOP[type(op)]
                out = []
                for (gl, lo, ll), (gr, ro, lr) in itertools.product(cases, self.num(right, env)):
                    g = _and(gl, gr)
                    if g == FALSE:
                        continue
                    o = ("c", pyop(lo[1], ro[1])) if lo[0] == ro[0] == "c" else ("a", dop, lo, ro)
                    out.append((g, o, ll | lr))
                cases = out
            return cases
        if isinstance(node, ast.IfExp):
            t, f = self.cond(node.test, True, env), self.cond(node.test, False, env)
            out = [(_and(t, g), o, lv) for g, o, lv in self.num(node.body, env)]
            out += [(_and(f, g), o, lv) for g, o, lv in self.num(node.orelse, env)]
            return [c for c in out if c[0] != FALSE]
        if isinstance(node, ast.Call) and node.func.id == "len":
            return one(("f", self.fields.count()))
        raise _Precompute  # min, max, abs

    def present_guard(self, node) -> list:
        """[`i<k>_present`] for a field of a fixed slot `intruders[k]` (a loop's slot is
        present by its own guard), else []."""
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Subscript):
            return [_flag(self.fields.present(node.value.slice.value), True)]
        return []

    def leaf(self, node: ast.Attribute, env) -> str:
        base = node.value
        if isinstance(base, ast.Name) and base.id == "ownship":
            return self.fields.own(node.attr)
        if isinstance(base, ast.Name):
            return self.fields.intr(env[base.id], node.attr)
        return self.fields.intr(base.slice.value, node.attr)

    # -- the native fallback --------------------------------------------------------------
    def precompute(self, node, pol, env):
        """A boolean event field computed by the native scalar code: whether `node` is `pol`
        (True, False, or NOT_TRUE: false or missing)."""
        with _recursion_room():  # an arithmetic chain (up to expr.MAX_NODES long) recurses here
            tree = _Inline(self.compiled, env).visit(copy.deepcopy(node))
            ast.fix_missing_locations(tree)
            text = ast.unparse(tree)
        expr = Expr(text, tree, BOOL, set())
        value = compile_scalar({"_p": expr}, self.scope, self.seed)["_p"]
        if pol == NOT_TRUE:
            def fn(O, I, P, F, X):
                return value(O, I, P, F, X) is not True
        else:
            def fn(O, I, P, F, X):
                return value(O, I, P, F, X) is pol
        key = f"{text} @{pol}"
        if "action" in self.scope.extra and any(isinstance(n, ast.Name) and n.id == "action" for n in ast.walk(tree)):
            # it reads the selected action, which only durable's stage 2 knows: one field per
            # possible action, and durable picks the one of the event's `action`
            return _or(*[_and(_test("action", "==", a),
                              _flag(self.fields.precomputed(f"{key} @action={a}", fn, {"action": a}), True))
                         for a in self.compiled.actions.names])
        return _flag(self.fields.precomputed(key, fn, {}), True)


class _Inline(ast.NodeTransformer):
    """Loop variables -> intruders[k]; features -> their expressions (for codegen)."""

    def __init__(self, compiled: CompiledSpec, env: dict[str, int]):
        self.compiled, self.env = compiled, env

    def visit_Name(self, node):
        if node.id in self.env:
            return ast.Subscript(value=ast.Name(id="intruders", ctx=ast.Load()),
                                 slice=ast.Constant(self.env[node.id]), ctx=ast.Load())
        if node.id in self.compiled.features:
            return _Inline(self.compiled, {}).visit(copy.deepcopy(self.compiled.features[node.id].tree))
        return node

    def visit_GeneratorExp(self, node):  # a loop variable shadows nothing outside its loop
        var = node.generators[0].target.id
        saved, self.env = self.env, {k: v for k, v in self.env.items() if k != var}
        self.generic_visit(node)
        self.env = saved
        return node


# ------------------------------------------------------------------------------------------
# The engine
# ------------------------------------------------------------------------------------------
_COUNTER = itertools.count(1)
_STAGE, _HITS = "_stage", "_hits"


def _number(v: float) -> str:
    """A float as JSON that durable_rules parses exactly: its C parser rejects exponents
    (`1e-09` is error 204) and reads digits without a point as a 64-bit integer."""
    text = repr(v)
    if "e" in text:
        text = format(decimal.Decimal(text), "f")
    return text if "." in text else text + ".0"


def _num_field(v, where: str) -> str:
    """A numeric observation field as JSON: NaN (missing) -> 0.0 (its `_known` flag is false)."""
    text = repr(float(v))
    if "e" in text or "n" in text:  # exponent, inf or nan
        if v != v:
            return "0.0"
        if v in (math.inf, -math.inf):
            raise ValueError(f"the durable backend cannot carry the infinite value {where} = {v}; "
                             "use the native engine")
        return _number(v)
    return text


def _plain(v: float) -> bool:
    """Whether json.dumps (used by durable for the ruleset itself) writes v so durable reads it."""
    return math.isfinite(v) and "e" not in repr(v)


class DurableEngine:
    """The spec's rules and overrides as one durable_rules ruleset (see the module docstring)."""

    backend = "durable"

    def __init__(self, compiled: CompiledSpec, seed: int = 0):
        durable_engine, self._c = _durable()
        self.compiled, self.seed = compiled, seed
        self.spec, self.parameters = compiled.spec, compiled.parameters
        self.rule_ids = [r.id for r, _ in compiled.rules]
        self.rule_actions = [r.then for r, _ in compiled.rules]
        self.override_ids = [r.id for r, _ in compiled.overrides]
        # each stage's event carries only the fields its conditions read
        self._fields = (_Fields(), _Fields())
        sel = _Translator(compiled, compiled.scope, self._fields[0], seed)
        ovr = _Translator(compiled, compiled.override_scope, self._fields[1], seed)
        self._conditions = {r.id: sel.cond(e.tree, True, {}) for r, e in compiled.rules}
        self._override_conditions = {r.id: ovr.cond(e.tree, True, {}) for r, e in compiled.overrides}
        self._lock = threading.RLock()
        self._ids = itertools.count(1)
        self._body = ""  # the stage-2 fields of the observation being decided, as JSON
        self._selected: dict[int, int] = {}
        self._overridden: dict[int, int | None] = {}
        self._hits: dict[int, list[int]] = {}

        self.definition = self._definition()  # the JSON ruleset given to durable (no actions)
        # fields of sub-conditions that later went native as a whole are not posted
        used = [_referenced({k: v for k, v in self.definition.items() if k[0] == stage}) for stage in "ro"]
        self.fields = [[n for n in f.specs if n in u] for f, u in zip(self._fields, used)]  # + _stage, id, action
        self.precomputed = []  # the texts of what Python computes for durable
        for f, names in zip(self._fields, self.fields):
            for n in names:
                text = f.specs[n][1].split(" @")[0] if f.specs[n][0] == "pre" else None
                if text and text not in self.precomputed:
                    self.precomputed.append(text)
        digest = hashlib.sha256(json.dumps(self.definition, sort_keys=True).encode()).hexdigest()[:10]
        self.ruleset_name = f"toolkit_{_safe(self.spec.name)}_{digest}_{next(_COUNTER)}"
        rules = copy.deepcopy(self.definition)
        for name, rule in rules.items():
            rule["run"] = self._action(name)

        class _Host(durable_engine.Host):
            def _run(self):  # no background dispatch/timer threads: every action runs in `post`
                pass

        self._host = _Host()
        self._host.register_rulesets({self.ruleset_name: rules})
        self._ruleset = self._host.get_ruleset(self.ruleset_name)
        self._encoders = tuple(self._make_encoder(f, stage) for stage, f in enumerate(self._fields, 1))
        self._not_handled = durable_engine.MessageNotHandledException
        self._closed = False

    # -- building -------------------------------------------------------------------------
    def _definition(self) -> dict[str, dict]:
        defs: dict[str, dict] = {}
        for k, rid in enumerate(self.rule_ids):
            f = self._conditions[rid]
            if f == FALSE:
                continue  # can never fire; durable needs no rule for it
            defs[f"r{k}"] = {"all": [{"m": _to_json(_and(_flag(_STAGE, 1), f))}], "pri": k + 1}
        if self.override_ids:
            for j, oid in enumerate(self.override_ids):
                f = self._override_conditions[oid]
                if f != FALSE:
                    defs[f"o{j}"] = {"all": [{"m": _to_json(_and(_flag(_STAGE, 2), f))}], "pri": j + 1}
            defs["o_none"] = {"all": [{"m": _to_json(_flag(_STAGE, 2))}], "pri": len(self.override_ids) + 1}
        return defs

    def _action(self, name: str):
        """The durable action of rule `name` (one argument: durable's closure)."""
        selected, overridden, hits = self._selected, self._overridden, self._hits
        chain = bool(self.override_ids)
        if name.startswith("r"):
            k = int(name[1:])
            head = f'"action":{json.dumps(self.rule_actions[k])}'

            def select(c):
                m = c._m["m"]
                if m.get(_HITS):
                    hits.setdefault(m["id"], []).append(k)
                    return
                selected[m["id"]] = k
                if chain:  # forward-chain the override stage inside durable (what c.post does)
                    text = f'{{"{_STAGE}":2,"id":{-m["id"]},{head}{self._body}}}'
                    self._ruleset._handle_result(self._c.assert_event(self._ruleset._handle, text), text)
            return select

        j = None if name == "o_none" else int(name[1:])

        def override(c):
            overridden[-c._m["m"]["id"]] = j
        return override

    # -- events ---------------------------------------------------------------------------
    def event(self, observation, stage: int = 1) -> dict[str, Any]:
        """The flattened observation that `decide` posts to a stage (besides `_stage`, `id`,
        and `action` in stage 2); missing numbers are NaN here, 0.0 in the posted JSON."""
        return dict(self._values(observation, self._fields[stage - 1]))

    def _values(self, observation, fields: _Fields):
        O, I = scalar_inputs(observation)
        out = []
        for name in self.fields[self._fields.index(fields)]:
            spec = fields.specs[name]
            kind = spec[0]
            if kind == "own" or kind == "intr":
                v = O[spec[1]] if kind == "own" else I[spec[1]][spec[2]]
                if spec[-1] == NUM:
                    v = float(v)
                    if v in (math.inf, -math.inf):
                        where = f"ownship.{spec[1]}" if kind == "own" else f"intruders[{spec[1]}].{spec[2]}"
                        raise ValueError(f"the durable backend cannot carry the infinite value {where} = {v}; "
                                         "use the native engine")
            elif kind == "known":
                src = fields.specs[spec[1]]
                v = O[src[1]] if src[0] == "own" else I[src[1]][src[2]]
                v = v == v
            elif kind == "present":
                v = I[spec[1]] is not MISSING
            elif kind == "count":
                v = float(sum(1 for x in I if x is not MISSING))
            elif kind == "const":
                v = spec[1]
            else:  # "pre": a boolean computed by the native scalar code
                v = bool(spec[2](O, I, self.parameters, {}, spec[3]))
            out.append((name, v))
        return out

    def _make_encoder(self, fields: _Fields, stage: int):
        """A function (O, I) -> JSON text of the fields, generated once per engine: this is
        the hot path of every decision. The generated code only indexes the inputs with
        the spec's checked field names and calls the helpers below."""
        env: dict[str, Any] = {"_num": _num_field, "_str": json.dumps, "_MISSING": MISSING, "_P": self.parameters}
        lines, parts = [], []  # parts: `"name":{vN}` with every value computed into vN first
        tf = '"true" if {} else "false"'
        for n, name in enumerate(self.fields[stage - 1]):
            spec = fields.specs[name]
            kind, var = spec[0], f"v{n}"
            if kind in ("own", "intr", "known"):
                src = fields.specs[spec[1]] if kind == "known" else spec
                ref = f"O[{src[1]!r}]" if src[0] == "own" else f"I[{src[1]}][{src[2]!r}]"
                where = f"ownship.{src[1]}" if src[0] == "own" else f"intruders[{src[1]}].{src[2]}"
                if kind == "known":
                    value = tf.format(f"{ref} == {ref}")
                elif src[-1] == NUM:
                    value = f"_num({ref}, {where!r})"
                elif src[-1] == BOOL:
                    value = tf.format(ref)
                else:  # an absent slot's string (None) travels as '' (its slot's flag says absent)
                    value = f"_str({ref} or '', ensure_ascii=False)"
            elif kind == "present":
                value = tf.format(f"I[{spec[1]}] is not _MISSING")
            elif kind == "count":
                value = "str(sum(1 for x in I if x is not _MISSING)) + '.0'"
            elif kind == "const":
                value = repr(_number(spec[1]))
            else:  # "pre": a boolean computed by the native scalar code
                env[f"_pre{n}"], env[f"_x{n}"] = spec[2], spec[3]
                value = tf.format(f"_pre{n}(O, I, _P, {{}}, _x{n})")
            lines.append(f"    {var} = {value}")
            parts.append(f'"{name}":{{{var}}}')
        # the text starts with a comma (it follows `"_stage":..,"id":..`) unless it is empty
        src = "def encode(O, I):\n" + "\n".join(lines + ["    return f'" + "".join("," + p for p in parts) + "'"]) + "\n"
        exec(compile(src, f"<durable stage-{stage} event of {self.spec.name}>", "exec"), env)  # our own field code
        encode = env["encode"]
        encode.source = src
        return encode

    def _assert(self, text: str, kind: str = "event") -> bool:
        """Post an event (assert or retract a fact) and run the actions it triggers, as
        Host.post does, but with our own exact JSON; False when no rule handles it."""
        rs = self._ruleset
        fn = {"event": self._c.assert_event, "fact": self._c.assert_fact, "retract": self._c.retract_fact}[kind]
        try:
            state = rs._handle_result(fn(rs._handle, text), text)
        except self._not_handled:
            return False
        except self._c.error as exc:
            raise RuntimeError(f"durable_rules rejected {text[:300]}: {exc}") from None
        errors: list = []
        rs.do_actions(state, lambda e, _: errors.append(e))
        if errors and errors[0] is not None:
            raise RuntimeError(f"durable_rules failed to run an action: {errors[0]}")
        return True

    def _settle(self, done) -> None:
        """Make sure the decision's actions ran: durable's `post` returns None when another
        dispatcher took them, and an action that raised leaves its error in the state."""
        for _ in range(100):
            if done():
                return
            self._check_state()
            self._ruleset.dispatch()
        raise RuntimeError("durable_rules did not run the action of a decision "
                           f"(state {self._host.get_state(self.ruleset_name, '0')})")

    def _check_state(self) -> None:
        state = self._host.get_state(self.ruleset_name, "0")
        if "exception" in state:
            message = state.pop("exception")
            self._c.delete_state(self._ruleset._handle, "0")  # start the session clean
            raise RuntimeError(f"a durable_rules action failed: {message}")

    # -- the interface ----------------------------------------------------------------------
    def hits(self, observation) -> list[str]:
        """Ids of every rule whose condition holds, in spec order (durable fires each once)."""
        with self._lock:
            self._live()
            return [self.rule_ids[k] for k in self._fire_all(self._encoders[0](*scalar_inputs(observation)))]

    def _fire_all(self, body: str) -> list[int]:
        seq = next(self._ids)
        fact = f'{{"{_STAGE}":1,"{_HITS}":true,"id":{seq}{body}}}'
        if self._assert(fact, "fact"):
            self._assert(fact, "retract")
        return sorted(set(self._hits.pop(seq, [])))  # durable fires once per satisfied `$or` branch

    def decide(self, observation) -> Decision:
        with self._lock:
            self._live()
            O, I = scalar_inputs(observation)
            body = self._encoders[0](O, I)
            self._body = self._encoders[1](O, I) if self.override_ids else ""
            seq = next(self._ids)
            if self.spec.hit_policy == "UNIQUE":
                fired = self._fire_all(body)
                if len(fired) > 1:
                    raise EngineError(f"rules {self.rule_ids[fired[0]]!r} and {self.rule_ids[fired[1]]!r} "
                                      "both fire under UNIQUE")
                if not fired:
                    raise self._gap(observation)
                self._selected[seq] = k = fired[0]
                if self.override_ids:
                    action = json.dumps(self.rule_actions[k])
                    self._assert(f'{{"{_STAGE}":2,"id":{-seq},"action":{action}{self._body}}}')
            elif not self._assert(f'{{"{_STAGE}":1,"id":{seq}{body}}}'):
                raise self._gap(observation)
            ovr = bool(self.override_ids)
            self._settle(lambda: seq in self._selected and (not ovr or seq in self._overridden))
            k = self._selected.pop(seq)
            j = self._overridden.pop(seq, None)
        selected = self.rule_actions[k]
        if j is None:
            return Decision(selected, self.rule_ids[k], selected, None)
        r = self.compiled.overrides[j][0]
        return Decision(r.then, self.rule_ids[k], selected, r.id)

    def _gap(self, observation) -> EngineError:
        O, _ = scalar_inputs(observation)
        return EngineError(f"no rule fires for ownship {O['id']!r} (a gap: run `toolkit rules check`)")

    def decide_batch(self, observations: Sequence) -> list[Decision]:
        return [self.decide(o) for o in observations]

    def _live(self) -> None:
        if self._closed:
            raise RuntimeError("this DurableEngine is closed")

    def close(self) -> None:
        """Free the C ruleset (also done when the engine is garbage collected)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    self._c.delete_ruleset(self._ruleset._handle)
                except Exception:  # pragma: no cover - interpreter shutdown
                    pass

    def __del__(self):
        if getattr(self, "_ruleset", None) is not None and not getattr(self, "_closed", True):
            self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name)[:40]
