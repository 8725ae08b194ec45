"""The exact encoding of a rule spec in z3: observations, three-valued conditions, decisions.

Why a solver: the analysis must *decide* questions such as "is there an observation no rule
holds on", including regions that need several fields to move together (a mean of two
intruders' values, two equal speeds) that no search over candidate values is sure to reach.

The observation domain is what the schema declares: one z3 variable per field read, typed
(reals, booleans, strings; a string field with a finite declared domain ranges over it, other
strings are free), with the ranges a simulated observation has (non-negative distances and
speeds, `min_speed <= speed <= max_speed`, a positive acceleration and sensing range), 0-2
intruders sorted closest first, ids distinct, nullable fields with an `is null` flag.

Every checked sub-expression (toolkit.spec.expr trees) encodes to a pair of z3 terms
(value, known), which is the written semantics of missing values (SQL-style three-valued
logic, as in README's condition language): a comparison, arithmetic, `coin` or a field of an
absent intruder with a missing operand is missing; `and`/`or`/`not` are Kleene; `min`/`max`
skip missing operands; division by zero is missing; `x if c else y` with `c` missing is
missing; `any`/`all` range over the present intruders whose `if` filter holds; `known(x)`
is never missing. A condition holds when it is known and true.

`coin(a, b)` is an uninterpreted predicate with the antisymmetry the native coin has
(`coin(a, b) == not coin(b, a)`, `coin(a, a)` false), instantiated on every pair of its
argument terms; a witness gets concrete ids whose real (seeded) coin values are the model's.
"""

from __future__ import annotations

import ast
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Callable, Literal, get_args, get_origin

import z3

from toolkit.spec.expr import BOOL, INTRUDER_TYPES, MAX_INTRUDERS, NUM, OWNSHIP_TYPES, STR
from toolkit.spec.observation import Intruder, Ownship

MEMORY_MB = 1536  # z3's own allocation cap: a query past it answers unknown, never a swap storm
NONNEGATIVE = {"dist_to_next_wpt_m", "distance_m", "speed_mps", "min_speed_mps", "max_speed_mps",
               "desired_speed_mps", "time_to_collision_s", "alt_m"}
POSITIVE = {"accel_mps2", "sensing_range_m"}
RANGES = {"lat": (-90, 90), "lon": (-180, 180), "heading_deg": (0, 360)}
NULLABLE = {f for f, info in Intruder.model_fields.items() if not info.is_required() and info.default is None}
# A realistic observation: witnesses are shown as changes from it (and a spec's
# examples.defaults, when it has them, replace these values).
BASE_OWNSHIP = dict(id="A01", type="generic", config="X", lat=33.15, lon=-96.82, alt_m=121.92, heading_deg=0.0,
                    speed_mps=20.0, min_speed_mps=0.0, max_speed_mps=40.0, accel_mps2=1.5,
                    desired_speed_mps=25.0, route_id="R1", next_wpt_id="WP1", next_wpt_type="Intersection",
                    dist_to_next_wpt_m=2000.0, sensing_range_m=1000.0, last_action=None, had_nmac=False)
BASE_INTRUDER = dict(id="B01", type="generic", config="Y", lat=33.151, lon=-96.82, alt_m=121.92, heading_deg=0.0,
                     speed_mps=15.0, route_id="R1", next_wpt_id="WP1", next_wpt_type="Intersection",
                     dist_to_next_wpt_m=1500.0, last_action=None, distance_m=500.0,
                     time_to_collision_s=60.0, same_route=True, ahead=True)
FRESH = 1 << 20  # codes of strings no condition names start here (see Domain.free_strings)
SECOND_INTRUDER = {"id": "C01", "distance_m": 800.0}  # the second slot's default, behind the first


def string_domains(model) -> dict[str, tuple[str, ...]]:
    """The string fields whose type declares a finite set of values (a Literal), with it."""
    return {name: tuple(get_args(info.annotation)) for name, info in model.model_fields.items()
            if get_origin(info.annotation) is Literal}


OWNSHIP_DOMAINS, INTRUDER_DOMAINS = string_domains(Ownship), string_domains(Intruder)


@dataclass(frozen=True)
class Val:
    """A sub-expression's z3 terms: its value and whether it is known (not missing)."""

    value: z3.ExprRef
    known: z3.BoolRef

    @property
    def holds(self) -> z3.BoolRef:
        return z3.And(self.known, self.value)


TRUE = z3.BoolVal(True)


def fresh_context() -> None:
    """Start a new z3 context (z3py's main context, which every term below is built in): z3's
    search depends on the ids of the terms its context already holds, so an analysis run in a
    process that ran one before gets other witnesses; in a fresh context the same spec always
    gets the same ones. Terms of earlier analyses stay valid in their own context; they must
    not be mixed with new ones (each analysis builds all of its terms after this call)."""
    global TRUE
    z3.z3._main_ctx = None
    TRUE = z3.BoolVal(True)


def real(x: float) -> z3.ArithRef:
    """An exact z3 real of a Python number (a float is a binary fraction)."""
    return z3.RealVal(Fraction(x))


class Domain:
    """The z3 variables of one observation, created for the fields read, with their constraints."""

    def __init__(self, prefix: str = "", codes: dict[str, int] | None = None):
        """`prefix` names this observation's variables apart from another Domain's, and `codes`,
        shared, gives equal strings equal codes in both: two observations in one query (two
        that render the same prompt, say)."""
        self.prefix = prefix
        self.count = z3.Int(f"{prefix}len(intruders)")
        self.present = [self.count >= k + 1 for k in range(MAX_INTRUDERS)]
        self.vars: dict[tuple[int | None, str], z3.ExprRef] = {}
        self.nulls: dict[tuple[int, str], z3.BoolRef] = {}
        self.constraints: list[z3.BoolRef] = [self.count >= 0, self.count <= MAX_INTRUDERS]
        # strings are integer codes: equality is all the language asks of them
        self.codes: dict[str, int] = {} if codes is None else codes
        self.compared: dict[str, set[str]] = {}  # free string field -> the constants conditions compare it with
        self.linked: list[tuple[str, str]] = []  # free string fields compared with each other

    def free_strings(self) -> list[z3.BoolRef]:
        """A free string field takes a constant's code only if some condition compares that field
        (or one compared with it) with the constant; any other value is a fresh code, at or
        above FRESH. So a model never makes an id equal to an action name by accident, and a
        fresh code can be given any name no constant has."""
        groups = {f: {f} for f in self.compared}
        for a, b in self.linked:
            merged = groups.setdefault(a, {a}) | groups.setdefault(b, {b})
            for f in merged:
                groups[f] = merged
        out = []
        for (slot, name), v in sorted(self.vars.items(), key=_order):
            if z3.is_int(v) and name not in (OWNSHIP_DOMAINS if slot is None else INTRUDER_DOMAINS):
                allowed = sorted({c for f in groups.get(name, {name}) for c in self.compared.get(f, ())})
                out.append(z3.Or([v >= FRESH] + [v == self.string(c) for c in allowed]))
        return out

    def string(self, text: str) -> z3.IntNumRef:
        """The code of a string constant (an injective numbering, fixed on first use)."""
        return z3.IntVal(self.codes.setdefault(text, len(self.codes)))

    def var(self, slot: int | None, name: str) -> z3.ExprRef:
        key = (slot, name)
        if key in self.vars:
            return self.vars[key]
        typ = (OWNSHIP_TYPES if slot is None else INTRUDER_TYPES)[name]
        label = self.prefix + (f"ownship.{name}" if slot is None else f"intruders[{slot}].{name}")
        v = self.vars[key] = (z3.Real if typ == NUM else z3.Bool if typ == BOOL else z3.Int)(label)
        self._constrain(slot, name, v)
        return v

    def known(self, slot: int, name: str) -> z3.BoolRef:
        if name not in NULLABLE:
            return self.present[slot]
        if (slot, name) not in self.nulls:
            self.nulls[(slot, name)] = z3.Bool(f"{self.prefix}intruders[{slot}].{name} is null")
        return z3.And(self.present[slot], z3.Not(self.nulls[(slot, name)]))

    def _constrain(self, slot, name, v) -> None:
        c = self.constraints
        guard = (lambda x: x) if slot is None else (lambda x: z3.Implies(self.present[slot], x))
        if name in NONNEGATIVE:
            c.append(guard(v >= 0))
        if name in POSITIVE:
            c.append(guard(v > 0))
        if name in RANGES:
            lo, hi = RANGES[name]
            c.append(guard(z3.And(v >= lo, v < hi if name == "heading_deg" else v <= hi)))
        domain = (OWNSHIP_DOMAINS if slot is None else INTRUDER_DOMAINS).get(name)
        if domain:
            c.append(guard(z3.Or([v == self.string(s) for s in domain])))
        if slot is None and name in ("speed_mps", "min_speed_mps", "max_speed_mps"):
            lo, s, hi = (self.var(None, f) for f in ("min_speed_mps", "speed_mps", "max_speed_mps"))
            if name == "max_speed_mps":  # the last of the three to exist: constrain once
                c.append(z3.And(lo <= s, s <= hi))
        if slot is not None and name == "distance_m":
            d = [self.var(k, "distance_m") for k in range(MAX_INTRUDERS)]
            if slot == MAX_INTRUDERS - 1:
                c.append(z3.Implies(self.present[1], d[0] <= d[1]))
        if name == "id":  # ids are distinct among the drones present
            for (other_slot, other), w in self.vars.items():
                if other == "id" and other_slot != slot:
                    both = [self.present[k] for k in (slot, other_slot) if k is not None]
                    c.append(z3.Implies(z3.And(both) if both else TRUE, v != w))


class Encoder:
    """Encodes checked trees of one spec over a Domain; features are encoded once."""

    def __init__(self, compiled, domain: Domain, coin: z3.FuncDeclRef, coin_pairs: set):
        self.compiled, self.domain = compiled, domain
        self.coin, self.coin_pairs = coin, coin_pairs
        self.parameters = {k: real(v) for k, v in compiled.parameters.items()}
        self._features: dict[str, Val] = {}

    def feature(self, name: str) -> Val:
        if name not in self._features:
            self._features[name] = self.encode(self.compiled.features[name].tree)
        return self._features[name]

    def encode(self, node: ast.AST, action: z3.ExprRef | None = None, loop: tuple[str, int] | None = None) -> Val:
        return _Visit(self, action, loop)(node)


def kleene_and(vals: list[Val]) -> Val:
    false_any = z3.Or([z3.And(v.known, z3.Not(v.value)) for v in vals])
    true_all = z3.And([v.holds for v in vals])
    return Val(true_all, z3.Or(false_any, true_all))


def kleene_or(vals: list[Val]) -> Val:
    true_any = z3.Or([v.holds for v in vals])
    false_all = z3.And([z3.And(v.known, z3.Not(v.value)) for v in vals])
    return Val(true_any, z3.Or(true_any, false_all))


_CMP = {ast.Lt: lambda a, b: a < b, ast.LtE: lambda a, b: a <= b, ast.Gt: lambda a, b: a > b,
        ast.GtE: lambda a, b: a >= b, ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b}


class _Visit:
    def __init__(self, enc: Encoder, action, loop):
        self.enc, self.action, self.loop = enc, action, loop

    def __call__(self, node: ast.AST) -> Val:
        d = self.enc.domain
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool):
                return Val(z3.BoolVal(v), TRUE)
            return Val(real(v) if isinstance(v, (int, float)) else d.string(v), TRUE)
        if isinstance(node, ast.Name):
            n = node.id
            if n in ("true", "false"):
                return Val(z3.BoolVal(n == "true"), TRUE)
            if n == "action":
                return Val(self.action, TRUE)
            if n in self.enc.compiled.features:
                return self.enc.feature(n)
            return Val(self.enc.parameters[n], TRUE)
        if isinstance(node, ast.Attribute):
            base = node.value
            if isinstance(base, ast.Name) and base.id == "ownship":
                return Val(d.var(None, node.attr), TRUE)
            slot = self.loop[1] if isinstance(base, ast.Name) else base.slice.value
            return Val(d.var(slot, node.attr), d.known(slot, node.attr))
        if isinstance(node, ast.BoolOp):
            vals = [self(v) for v in node.values]
            return kleene_and(vals) if isinstance(node.op, ast.And) else kleene_or(vals)
        if isinstance(node, ast.UnaryOp):
            v = self(node.operand)
            if isinstance(node.op, ast.Not):
                return Val(z3.Not(v.value), v.known)
            return Val(-v.value if isinstance(node.op, ast.USub) else v.value, v.known)
        if isinstance(node, ast.BinOp):
            a, b = self(node.left), self(node.right)
            if isinstance(node.op, ast.Div):
                return Val(z3.If(b.value == 0, real(0), a.value / b.value), z3.And(a.known, b.known, b.value != 0))
            op = {ast.Add: lambda x, y: x + y, ast.Sub: lambda x, y: x - y, ast.Mult: lambda x, y: x * y}
            return Val(op[type(node.op)](a.value, b.value), z3.And(a.known, b.known))
        if isinstance(node, ast.Compare):
            if getattr(node.left, "_type", None) == STR:
                self._note_strings([node.left, *node.comparators])
            sides = [self(x) for x in (node.left, *node.comparators)]
            parts = [Val(_CMP[type(op)](a.value, b.value), z3.And(a.known, b.known))
                     for op, a, b in zip(node.ops, sides, sides[1:])]
            return parts[0] if len(parts) == 1 else kleene_and(parts)
        if isinstance(node, ast.IfExp):
            c, a, b = self(node.test), self(node.body), self(node.orelse)
            return Val(z3.If(c.value, a.value, b.value), z3.And(c.known, z3.If(c.value, a.known, b.known)))
        if isinstance(node, ast.Call):
            return self._call(node)
        raise TypeError(f"not part of the condition language: {ast.unparse(node)}")  # the checker forbids it

    def _note_strings(self, sides: list[ast.AST]) -> None:
        d = self.enc.domain
        fields = [x.attr for x in sides if isinstance(x, ast.Attribute)]
        for c in (x.value for x in sides if isinstance(x, ast.Constant)):
            for f in fields:
                d.compared.setdefault(f, set()).add(c)
        d.linked += list(zip(fields, fields[1:]))

    def _call(self, node: ast.Call) -> Val:
        fn, d = node.func.id, self.enc.domain
        if fn in ("any", "all"):
            gen = node.args[0]
            var = gen.generators[0].target.id
            items = []
            for k in range(MAX_INTRUDERS):
                inner = _Visit(self.enc, self.action, (var, k))
                keep = z3.And([d.present[k]] + [inner(c).holds for c in gen.generators[0].ifs])
                body = inner(gen.elt)
                # an intruder that is absent or filtered out: false for any, true for all
                items.append(Val(z3.If(keep, body.value, z3.BoolVal(fn == "all")), z3.If(keep, body.known, TRUE)))
            return kleene_or(items) if fn == "any" else kleene_and(items)
        if fn == "len":
            return Val(z3.ToReal(d.count), TRUE)
        args = [self(a) for a in node.args]
        if fn == "known":
            return Val(args[0].known, TRUE)
        if fn == "abs":
            v = args[0].value
            return Val(z3.If(v < 0, -v, v), args[0].known)
        if fn == "coin":
            a, b = args
            self.enc.coin_pairs.add((a.value, b.value))
            return Val(self.enc.coin(a.value, b.value), z3.And(a.known, b.known))
        pick = (lambda x, y: x < y) if fn == "min" else (lambda x, y: x > y)
        acc = args[0]
        for b in args[1:]:  # skip missing operands; missing only when all are
            both = z3.And(acc.known, b.known)
            value = z3.If(both, z3.If(pick(b.value, acc.value), b.value, acc.value),
                          z3.If(acc.known, acc.value, b.value))
            acc = Val(value, z3.Or(acc.known, b.known))
        return acc


# -- one spec's decision --------------------------------------------------------------

@dataclass
class Decision:
    """The z3 terms of one spec's decision on the Domain's observation."""

    holds: list[z3.BoolRef]            # per rule, its condition holds
    first: list[z3.BoolRef]            # per rule, it decides (first hit, or the only one under UNIQUE)
    decided: z3.BoolRef                # some rule decides
    selected: z3.ExprRef               # the deciding rule's action (a string term)
    fires: list[z3.BoolRef]            # per override, it is the first to fire on the selected action
    action: z3.ExprRef                 # the final action
    encoder: Encoder


def decision(compiled, domain: Domain, coin, coin_pairs: set) -> Decision:
    enc = Encoder(compiled, domain, coin, coin_pairs)
    holds = [enc.encode(e.tree).holds for _, e in compiled.rules]
    if compiled.spec.hit_policy == "FIRST":
        first = [z3.And([h] + [z3.Not(g) for g in holds[:k]]) for k, h in enumerate(holds)]
    else:
        first = [z3.And([h] + [z3.Not(g) for j, g in enumerate(holds) if j != k]) for k, h in enumerate(holds)]
    decided = z3.Or(first)
    selected = domain.string("")
    for (r, _), f in reversed(list(zip(compiled.rules, first))):
        selected = z3.If(f, domain.string(r.then), selected)
    over = [enc.encode(e.tree, action=selected).holds for _, e in compiled.overrides]
    fires = [z3.And([decided, h] + [z3.Not(g) for g in over[:k]]) for k, h in enumerate(over)]
    action = selected
    for (r, _), f in reversed(list(zip(compiled.overrides, fires))):
        action = z3.If(f, domain.string(r.then), action)
    return Decision(holds, first, decided, selected, fires, action, enc)


def coin_axioms(coin, pairs: set) -> list[z3.BoolRef]:
    """Antisymmetry of the coin on every pair of argument terms that occur."""
    return [coin(a, b) == z3.If(a == b, z3.BoolVal(False), z3.Not(coin(b, a))) for a, b in sorted(pairs, key=str)]


# -- solving with a budget ------------------------------------------------------------

class Budget:
    """An overall time-out shared by many queries: each query gets a slice of what is left,
    so one query the solver gives up on cannot starve the others."""

    def __init__(self, seconds: float):
        self.deadline = time.monotonic() + seconds

    def left(self) -> float:
        return self.deadline - time.monotonic()

    def slice_ms(self, share: float | None = None) -> int:
        left = self.left()
        return max(1, int(1000 * (left if share is None else max(min(left, 0.05), left * share))))


@dataclass
class Outcome:
    status: str                    # "sat" | "unsat" | "unknown"
    model: z3.ModelRef | None = None
    reason: str = ""


class Problem:
    """A solver holding the domain and coin axioms; queries are pushed and popped."""

    def __init__(self, domain: Domain, coin, coin_pairs: set, budget: Budget):
        z3.set_param("memory_max_size", MEMORY_MB)
        self.domain, self.coin, self.coin_pairs, self.budget = domain, coin, coin_pairs, budget
        self.solver = z3.Solver()
        self.solver.set("random_seed", 0)   # fixed, with the fresh context: same spec, same witnesses
        self.solver.add(*domain.constraints, *domain.free_strings(), *coin_axioms(coin, coin_pairs))

    def check(self, *query: z3.BoolRef, share: float | None = 0.25, assumptions=()) -> Outcome:
        if self.budget.left() <= 0:
            return Outcome("unknown", reason="time-out")
        s = self.solver
        s.set("timeout", self.budget.slice_ms(share))
        if query:  # a query without terms runs in the current scope: no push and pop
            s.push()
        try:
            s.add(*query)
            r = s.check(*assumptions)
            if r == z3.sat:
                return Outcome("sat", s.model())
            if r == z3.unsat:
                return Outcome("unsat")
            return Outcome("unknown", reason=s.reason_unknown() or "unknown")
        except z3.Z3Exception as exc:  # out of memory, or a theory z3 cannot handle
            return Outcome("unknown", reason=str(exc))
        finally:
            if query:
                s.pop()


# -- models to observations -----------------------------------------------------------

def py_number(v: z3.ExprRef) -> float:
    if z3.is_algebraic_value(v):
        v = v.approx(20)
    return float(Fraction(v.numerator_as_long(), v.denominator_as_long()))


class Reader:
    """Reads variables' (and terms') values from models through z3's C API, a few calls per variable: a table
    reads thousands of models, and `model.eval` per field, with the Python wrappers around each
    value, was most of its time. A variable the model leaves out is unconstrained, and reads as
    `model_completion` completes it (0, false)."""

    def __init__(self, variables: list[z3.ExprRef]):
        self.decls = {v.get_id(): (v.decl().ast, z3.is_bool(v)) for v in variables}

    def __call__(self, model: z3.ModelRef, v: z3.ExprRef) -> Fraction | bool:
        known = self.decls.get(v.get_id())
        if known is None:  # a constant or a compound term: through the wrappers
            x = model.eval(v, model_completion=True)
            return z3.is_true(x) if z3.is_bool(x) else Fraction(py_number(x))
        ctx, (decl, boolean) = model.ctx.ref(), known
        val = z3.Z3_model_get_const_interp(ctx, model.model, decl)
        if not val:
            return False if boolean else Fraction(0)
        if boolean:
            return z3.Z3_get_bool_value(ctx, val) == z3.Z3_L_TRUE
        if z3.Z3_is_numeral_ast(ctx, val):
            return Fraction(z3.Z3_get_numeral_string(ctx, val))
        return Fraction(py_number(model.eval(v, model_completion=True)))  # an algebraic number (non-linear)


def default_observation(spec) -> dict[str, Any]:
    """The realistic observation witnesses are shown against: examples.defaults over BASE_*,
    with two intruders (the second behind the first, with its own id)."""
    d = spec.examples.defaults
    own = {**BASE_OWNSHIP, **d.get("ownship", {})}
    first = {**BASE_INTRUDER, **d.get("intruder", {})}
    second = {**first, **SECOND_INTRUDER}
    second["distance_m"] = max(second["distance_m"], first["distance_m"])
    return {"ownship": own, "intruders": [first, second]}


def _default_of(base: dict, slot: int | None, name: str):
    return (base["ownship"] if slot is None else base["intruders"][slot])[name]


def _nice(x: float) -> list[float]:
    """Round values to try for a field the model gave an arbitrary number."""
    out = []
    for digits in (0, 2):
        r = float(round(x, digits))
        if r != x and r not in out:
            out.append(r)
    return out


def _type(slot: int | None, name: str) -> str:
    return (OWNSHIP_TYPES if slot is None else INTRUDER_TYPES)[name]


def _order(item) -> tuple:
    (slot, name), _ = item
    return (slot is not None, slot or 0, name)


class Witnesses:
    """Concrete observations from models: as close to the default observation as the query
    allows (each read field pinned to its default, then to a round value, where the query
    stays satisfiable). Strings are codes in the encoding: a code no constant has becomes a
    fresh name, and the names of coin arguments are chosen so that their real (seeded) coin
    values are the model's (renaming a free code changes nothing else, since the language
    only compares strings for equality)."""

    def __init__(self, problem: Problem, base: dict, seed: int, coin_value: Callable[[int, str, str], bool]):
        self.problem, self.base, self.seed, self.coin_value = problem, base, seed, coin_value
        self.model: z3.ModelRef | None = None
        keys = {v.get_id(): k for k, v in problem.domain.vars.items()}
        # per coin application: its arguments' fields (slot, name), None for a constant
        self.coins = [(a, b, problem.coin(a, b), [keys.get(t.get_id()) for t in (a, b)])
                      for a, b in sorted(problem.coin_pairs, key=lambda ab: (ab[0].get_id(), ab[1].get_id()))]
        self.texts = {code: text for text, code in problem.domain.codes.items()}
        d = problem.domain
        self.value = Reader([d.count, *d.vars.values(), *d.nulls.values()])

    def build(self, query: list[z3.BoolRef], model: z3.ModelRef, minimise: bool = True) -> dict[str, Any]:
        """The witness of a model of `query`; the model it was read from is `self.model`."""
        self.model = self._minimise(query, model) if minimise else model
        return self.observation(self.model)

    @staticmethod
    def _present(fields, n: int) -> bool:
        """Whether every argument of a coin is a constant, an ownship field or a present slot's."""
        return all(key is None or key[0] is None or key[0] < n for key in fields)

    def observation(self, model: z3.ModelRef) -> dict[str, Any]:
        d = self.problem.domain
        n = int(self.value(model, d.count))
        live = [(k, v) for k, v in sorted(d.vars.items(), key=_order) if k[0] is None or k[0] < n]
        names = self._names(model, live)
        obs = {"ownship": dict(self.base["ownship"]), "intruders": [dict(i) for i in self.base["intruders"][:n]]}
        for (slot, name), v in live:
            x, typ = self.value(model, v), _type(slot, name)
            (obs["ownship"] if slot is None else obs["intruders"][slot])[name] = \
                x if typ == BOOL else float(x) if typ == NUM else names[int(x)]
        for (slot, name), flag in d.nulls.items():
            if slot < n and self.value(model, flag):
                obs["intruders"][slot][name] = None
        return obs

    def _names(self, model, live) -> dict[int, str]:
        """A string for every code the live string variables take: a constant's own text, else
        a fresh name from the field's default, coin arguments' names searched so that every
        coin the model evaluates between present drones comes out as the seeded coin does."""
        d, ev = self.problem.domain, (lambda t: model.eval(t, model_completion=True))
        names = {code: text for text, code in d.codes.items()}
        used = set(d.codes)
        n = int(self.value(model, d.count))
        required = {(int(self.value(model, a)), int(self.value(model, b))): z3.is_true(ev(c))
                    for a, b, c, fields in self.coins if self._present(fields, n)}
        for (slot, name), v in live:
            if _type(slot, name) != STR:
                continue
            code = int(self.value(model, v))
            if code in names:
                continue
            default = str(_default_of(self.base, slot, name))
            for cand in [default] + [f"{default}-{k}" for k in range(1, 64)]:
                if cand not in used and all(
                        self.coin_value(self.seed, names.get(x, cand), names.get(y, cand)) == want
                        for (x, y), want in required.items()
                        if code in (x, y) and (x == code or x in names) and (y == code or y in names)):
                    break
            else:
                raise EncodingMismatch(f"no name realises the model's coin values for {v}")
            names[code] = cand
            used.add(cand)
        return names

    def _minimise(self, query, model):
        p, d = self.problem, self.problem.domain
        pins: list[z3.BoolRef] = []

        def attempt(extra: list[z3.BoolRef]) -> bool:
            nonlocal model
            if p.budget.left() <= 0:
                return False
            out = p.check(*query, share=0.02, assumptions=pins + extra)
            if out.status == "sat":
                model = out.model
                pins.extend(extra)
                return True
            return False

        n = next((k for k in range(MAX_INTRUDERS + 1) if attempt([d.count == k])),  # fewest intruders first
                 model.eval(d.count, model_completion=True).as_long())
        live = [(k, v) for k, v in sorted(d.vars.items(), key=_order) if k[0] is None or k[0] < n]
        for (slot, name), flag in sorted(d.nulls.items()):
            if slot < n:
                attempt([z3.Not(flag)])
        for (slot, name), v in live:
            default = _default_of(self.base, slot, name)
            if z3.is_int(v):
                # a string whose default no condition names needs no pin: a free code is named
                # after the default anyway
                if str(default) in d.codes:
                    attempt([v == d.string(str(default))])
                continue
            attempt([v == (z3.BoolVal(default) if z3.is_bool(v) else real(default))])
        for a, b, c, fields in self.coins:  # the coin the default ids draw, where the query allows
            if self._present(fields, n):
                a_text, b_text = (self.texts[t.as_long()] if key is None else str(_default_of(self.base, *key))
                                  for t, key in zip((a, b), fields))
                attempt([c == z3.BoolVal(self.coin_value(self.seed, a_text, b_text))])
        for (slot, name), v in live:
            if z3.is_real(v):
                x = py_number(model.eval(v, model_completion=True))
                if x != _default_of(self.base, slot, name):
                    any(attempt([v == real(r)]) for r in _nice(x))
        return model


def truths(compiled, observation, seed: int, coin_value: Callable[[int, str, str], bool]) -> dict[str, bool | None]:
    """Every rule condition's three-valued value (None: missing) on one concrete observation, by
    this encoding alone: the observation's values pinned, each coin fixed to its seeded value.
    The static analysis's entry in the cross-evaluator property test (issue 11 point 2)."""
    obs = observation.model_dump() if hasattr(observation, "model_dump") else observation
    domain = Domain()
    coin = z3.Function("coin", z3.IntSort(), z3.IntSort(), z3.BoolSort())
    pairs: set = set()
    enc = Encoder(compiled, domain, coin, pairs)
    vals = {r.id: enc.encode(e.tree) for r, e in compiled.rules}
    n = len(obs["intruders"])
    pins, texts = [domain.count == n], {}
    for (slot, name), v in list(domain.vars.items()):
        if slot is not None and slot >= n:
            continue
        x = (obs["ownship"] if slot is None else obs["intruders"][slot])[name]
        if slot is not None and name in NULLABLE:
            domain.known(slot, name)  # creates the null flag
            pins.append(domain.nulls[(slot, name)] == z3.BoolVal(x is None))
        if x is None:
            continue
        if isinstance(x, str):
            texts[v.get_id()] = x
        pins.append(v == (z3.BoolVal(x) if isinstance(x, bool) else domain.string(x) if isinstance(x, str) else real(x)))
    names = {c: t for t, c in domain.codes.items()}
    for a, b in pairs:  # an argument is a constant, or a field the observation gives (None: absent)
        sa, sb = (names[t.as_long()] if z3.is_int_value(t) else texts.get(t.get_id()) for t in (a, b))
        if sa is not None and sb is not None:
            pins.append(coin(a, b) == z3.BoolVal(coin_value(seed, sa, sb)))
    solver = z3.Solver()
    solver.add(*pins, *coin_axioms(coin, pairs))
    if solver.check() != z3.sat:
        raise EncodingMismatch(f"the observation contradicts the encoding's axioms: {obs}")
    m = solver.model()
    return {rid: (z3.is_true(m.eval(v.value, model_completion=True))
                  if z3.is_true(m.eval(v.known, model_completion=True)) else None) for rid, v in vals.items()}


class EncodingMismatch(Exception):
    """The z3 encoding and the native engine decide a witness differently: a bug in one of
    them, never a property of the spec (deliberately not a RuntimeError, which the CLI turns
    into a one-line user error)."""


__all__ = ["truths", "Domain", "Encoder", "Val", "Decision", "decision", "Problem", "Budget", "Outcome", "Witnesses",
           "EncodingMismatch", "default_observation", "kleene_and", "kleene_or", "string_domains"]
