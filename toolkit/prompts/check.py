"""`toolkit prompts check`: a static proof that the prompt determines the label.

A dataset is worth training on only if two observations that render the same user prompt get
the same label. What the prompt shows is read off the templates themselves, not declared: the
user template is rendered, in the same sandbox, on access-tracking data (`trace`). Every number
it receives carries the fields it came from through arithmetic; a number that reaches
`describe(NAME)` shows descriptor NAME's bin of the ownship or of one intruder (and must equal
the descriptor's `quantity` there, checked on every traced observation), a number printed as
text shows its exact value, a boolean or string read shows its value (`ahead`, `same_route`,
`next_wpt_type`), and iterating, testing or indexing `intruders` shows how many there are. A
number used any other way (compared in an `if`, rounded, formatted) shows nothing, so the
proof never assumes the prompt says more than it does.

The proof (`check`) puts two observations in one z3 query (smt.Domain with a shared string
numbering), each decided by the exact encoding of the rule spec, and asks for a pair that shows
the same (same count, same raw values, same bin for every describe call) and gets different
final actions. unsat is the proof (exit 0); sat gives a counterexample pair, which is rendered
and decided again by the real renderer and engine: it must share its prompt and differ in its
label (exit 1), with the rule thresholds no descriptor edge carries; unknown within the time-out
is exit 3. The proof is in exact arithmetic over the schema's observation domain; it assumes
the template prints different words or values for different shown values (descriptor words are
distinct by construction).

The `coin` tie-break is the designed ambiguity: observations whose deciding rule draws the coin
are left out of the first observation of the pair (the second is unrestricted, so a coin region
that shares a prompt with a non-coin decision is still caught) and reported as such, with the
share of prompts it covers, estimated on seeded random prompt cells.
"""

from __future__ import annotations

import ast
import random
import time
import types
from dataclasses import dataclass, field
from typing import Any

import z3

from toolkit.prompts.probes import probes
from toolkit.prompts.renderer import Renderer
from toolkit.rules.analysis import atoms_of, changes
from toolkit.rules.codegen import coin_value, compile_scalar, scalar_inputs
from toolkit.rules.engine import Engine
from toolkit.rules.smt import (Budget, Domain, EncodingMismatch, Witnesses, coin_axioms, decision,
                               default_observation, fresh_context, py_number, real)
from toolkit.spec.descriptors import QUANTITY_SLOT, Descriptor, quantity_text
from toolkit.spec.expr import INTRUDER_TYPES, MAX_INTRUDERS, NUM, OWNSHIP_TYPES, Scope, parse
from toolkit.spec.observation import Observation
from toolkit.spec.source import SpecError

TIMEOUT_S = 30.0
TRACE_VARIANTS = 8        # seeded random observations traced besides the probes
COIN_SAMPLES = 200        # random prompt cells the coin share is estimated on
COUNT = "len(intruders)"


# -- access tracking ----------------------------------------------------------------------

class _Trace:
    """What one traced render read and showed."""

    def __init__(self):
        self.raw: set[tuple[int | None, str]] = set()
        self.count = False
        self.opaque: set[tuple[int | None, str]] = set()  # numbers used otherwise: compared, rounded
        self.nulls: list[tuple[int | None, str]] = []   # nullable fields read as null, in order
        self.calls: list[tuple[str, Any, frozenset]] = []  # (descriptor, value passed, its source fields)


_ACTIVE: list[_Trace] = []


class Tracked(float):
    """A number that remembers the observation fields it was computed from. Printing it shows
    those fields raw; arithmetic passes the sources on; anything else drops them."""

    sources: frozenset = frozenset()

    def __new__(cls, value: float, sources: frozenset):
        x = float.__new__(cls, value)
        x.sources = sources
        return x

    def __str__(self) -> str:
        _ACTIVE[-1].raw.update(self.sources)
        return float.__repr__(self)

    __repr__ = __str__

    def __format__(self, spec: str) -> str:
        _ACTIVE[-1].raw.update(self.sources)
        return float.__format__(float(self), spec)


def _arith(name: str):
    op = getattr(float, name)

    def method(self, *other):
        result = op(float(self), *(float(o) for o in other))
        if result is NotImplemented or not isinstance(result, float):
            return result
        sources = self.sources.union(*(getattr(o, "sources", frozenset()) for o in other))
        return Tracked(result, sources)

    method.__name__ = name
    return method


def _opaque(name: str):
    op = getattr(float, name)

    def method(self, *other):
        _ACTIVE[-1].opaque.update(self.sources)
        return op(float(self), *(float(o) if isinstance(o, Tracked) else o for o in other))

    method.__name__ = name
    return method


for _name in ("__add__", "__radd__", "__sub__", "__rsub__", "__mul__", "__rmul__", "__truediv__",
              "__rtruediv__", "__neg__", "__pos__", "__abs__"):
    setattr(Tracked, _name, _arith(_name))
for _name in ("__lt__", "__le__", "__gt__", "__ge__", "__eq__", "__ne__", "__bool__", "__round__", "__int__",
              "__trunc__", "__floor__", "__ceil__", "__floordiv__", "__rfloordiv__", "__mod__", "__rmod__",
              "__pow__", "__rpow__"):
    setattr(Tracked, _name, _opaque(_name))
Tracked.__hash__ = float.__hash__


class _Fields:
    """One drone's fields as a read-only mapping whose reads are recorded (slot None: the ownship)."""

    __slots__ = ("_slot", "_data")

    def __init__(self, slot: int | None, data: dict):
        self._slot, self._data = slot, data

    def __getitem__(self, name):
        value = self._data[name]
        key = (self._slot, name)
        if value is None:
            _ACTIVE[-1].nulls.append(key)
            return None
        if isinstance(value, (bool, str)):
            _ACTIVE[-1].raw.add(key)
            return value
        return Tracked(value, frozenset({key}))

    def __contains__(self, name) -> bool:
        return name in self._data

    def __iter__(self):
        _ACTIVE[-1].raw.update((self._slot, n) for n in self._data)  # iterating shows every field
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)


class _Intruders(tuple):
    """The intruder tuple: iterating, testing, measuring or indexing it shows the count."""

    def __iter__(self):
        _ACTIVE[-1].count = True
        return tuple.__iter__(self)

    def __len__(self) -> int:
        _ACTIVE[-1].count = True
        return tuple.__len__(self)

    def __bool__(self) -> bool:
        _ACTIVE[-1].count = True
        return tuple.__len__(self) > 0

    def __getitem__(self, k):
        _ACTIVE[-1].count = True
        return tuple.__getitem__(self, k)


@dataclass(frozen=True)
class Shown:
    """What the user prompt shows of an observation, found by `trace`."""

    count: bool
    raw: tuple[tuple[int | None, str], ...]          # (slot, field) rendered as its value
    described: tuple[tuple[str, int | None], ...]    # (descriptor, slot) rendered as its word
    opaque: tuple[tuple[int | None, str], ...] = ()  # numbers used otherwise (taken as not shown)

    def lines(self) -> list[str]:
        out = [COUNT] if self.count else []
        out += [f"{_field(slot, name)} (raw)" for slot, name in self.raw]
        out += [f"describe('{d}') of {'the ownship' if slot is None else f'intruders[{slot}]'}"
                for d, slot in self.described]
        return out + [f"{_field(slot, name)} (used, not shown as such)" for slot, name in self.opaque]


def _field(slot: int | None, name: str) -> str:
    return f"ownship.{name}" if slot is None else f"intruders[{slot}].{name}"


def _variants(seed: int = 0) -> list[Observation]:
    """Seeded random observations around the probes, so a template's arithmetic is checked
    against the descriptor quantities on values that are not round."""
    rng = random.Random(seed)
    out = []
    base = probes()
    for k in range(TRACE_VARIANTS):
        obs = base[k % len(base)].model_dump()
        own = obs["ownship"]
        own["min_speed_mps"] = rng.uniform(0, 5)
        own["max_speed_mps"] = rng.uniform(30, 50)
        own["speed_mps"] = rng.uniform(own["min_speed_mps"], own["max_speed_mps"])
        own["desired_speed_mps"] = rng.uniform(own["min_speed_mps"], own["max_speed_mps"])
        own["accel_mps2"] = rng.uniform(0.5, 3)
        own["dist_to_next_wpt_m"] = rng.uniform(0, 3000)
        dist = sorted(rng.uniform(0, 1000) for _ in obs["intruders"])
        for i, d in zip(obs["intruders"], dist):
            i.update(distance_m=d, speed_mps=rng.uniform(0, 50), ahead=rng.random() < 0.5,
                     same_route=rng.random() < 0.5,
                     time_to_collision_s=None if rng.random() < 0.3 else rng.uniform(0, 200))
        out.append(Observation.model_validate(obs))
    return out


_QUANTITIES: dict[tuple, Any] = {}   # compiled quantities, by descriptor name, text and parameters


def quantity_of(descriptor: Descriptor, observation, slot: int | None = None) -> float | None:
    """A descriptor's quantity on an observation (a dict or Observation), about intruder
    `slot`; None when missing (an absent intruder, a null field), as the rule engine computes
    it: what a template must pass to describe()."""
    key = (descriptor.name, descriptor.expanded, tuple(sorted(descriptor.parameters.items())))
    if key not in _QUANTITIES:
        _QUANTITIES[key] = compile_scalar({"q": descriptor.expr}, Scope(descriptor.parameters), 0)["q"]
    own, intruders = scalar_inputs(observation)
    if slot is not None:   # the quantity's `intruder` is compiled as intruders[QUANTITY_SLOT]
        intruders = (*intruders[:QUANTITY_SLOT], intruders[slot], *intruders[QUANTITY_SLOT + 1:])
    x = _QUANTITIES[key](own, intruders, descriptor.parameters, {}, {})
    return None if x != x else x


def trace(renderer: Renderer) -> Shown:
    """Render the user template on access-tracking data (the probes and seeded variants) and
    collect what it shows; a describe call whose value is not its descriptor's quantity, or that
    mixes two intruders, is refused naming the template."""
    count, raw, described, opaque = False, set(), set(), set()
    where = renderer.templates / "user.j2"
    for obs in [*probes(), *_variants()]:
        data = obs.model_dump()
        t = _Trace()

        def on_describe(name: str, value: Any) -> Any:
            if isinstance(value, Tracked):
                sources = value.sources
            elif value is None and t.nulls:
                sources = frozenset({t.nulls[-1]})
            else:
                sources = frozenset()
            t.calls.append((name, value, sources))
            return float(value) if isinstance(value, Tracked) else value  # the descriptor sees a plain number

        _ACTIVE.append(t)
        try:
            renderer.traced_user_prompt(_Fields(None, data["ownship"]),
                                        _Intruders(_Fields(k, i) for k, i in enumerate(data["intruders"])),
                                        on_describe)
        finally:
            _ACTIVE.pop()
        count |= t.count
        raw |= t.raw
        opaque |= t.opaque
        for name, value, sources in t.calls:
            slots = sorted({s for s, _ in sources if s is not None})
            if len(slots) > 1:
                raise SpecError(f"describe('{name}') is passed a value computed from intruders "
                                f"{' and '.join(map(str, slots))}; a descriptor describes one intruder", where)
            slot = slots[0] if slots else None
            d = renderer.descriptors[name]
            expected = quantity_of(d, obs, slot)
            got = None if value is None else float(value)
            if got != expected:
                about = "the ownship" if slot is None else f"intruders[{slot}]"
                raise SpecError(f"describe('{name}') of {about} is passed {got!r}, but the descriptor's quantity "
                                f"`{d.quantity}` is {expected!r} on the same observation: pass exactly the "
                                f"quantity (in its order of operations) or change the quantity", where)
            described.add((name, slot))
    order = lambda item: (item[1] is not None, item[1] or 0, item[0])  # noqa: E731
    fields = lambda keys: tuple(sorted(keys, key=lambda k: (k[0] is not None, k[0] or 0, k[1])))  # noqa: E731
    return Shown(count, fields(raw), tuple(sorted(described, key=order)), fields(opaque - raw))


# -- the z3 encoding of "shows the same" ---------------------------------------------------

def _word(descriptor, value) -> z3.ArithRef:
    """The index of the word a descriptor gives a z3 value: -1 missing, then the bins, then the points."""
    if descriptor.closed == "right":
        above = [z3.If(value.value > real(e), 1, 0) for e in descriptor.edges]
    else:
        above = [z3.If(value.value >= real(e), 1, 0) for e in descriptor.edges]
    word = z3.Sum(above) if len(above) > 1 else above[0]
    for j, (p, _) in enumerate(descriptor.points):
        word = z3.If(value.value == real(p), len(descriptor.labels) + j, word)
    return z3.If(value.known, word, -1)


@dataclass
class _Item:
    """One thing the prompt shows, on one observation: shown where `guard` holds, as `value`;
    `words`: the values it can take when it is a descriptor's word (what the coin share samples)."""

    guard: z3.BoolRef
    value: z3.ExprRef
    words: tuple[int, ...] = ()


@dataclass
class _Side:
    """One observation of the pair: its domain, decision and shown terms."""

    domain: Domain
    dec: Any
    items: list[_Item] = field(default_factory=list)
    renderable: list[z3.BoolRef] = field(default_factory=list)


def _side(prefix: str, codes: dict, engine: Engine, renderer: Renderer, shown: Shown, coin, pairs: set) -> _Side:
    domain = Domain(prefix, codes)
    dec = decision(engine.compiled, domain, coin, pairs)
    side = _Side(domain, dec)
    enc, params = dec.encoder, engine.parameters
    if shown.count:
        side.items.append(_Item(z3.BoolVal(True), domain.count))
    for slot, name in shown.raw:
        v = enc.encode(parse(_field(slot, name), Scope(params)).tree)
        side.items.append(_Item(v.known, v.value))
    for dname, slot in shown.described:
        d = renderer.descriptors[dname]
        v = enc.encode(parse(quantity_text(d.expanded, slot or 0), Scope(params)).tree)
        present = z3.BoolVal(True) if slot is None else domain.present[slot]
        words = tuple(range(len(d.labels) + len(d.points))) + ((-1,) if d.missing is not None else ())
        side.items.append(_Item(present, _word(d, v), words))
        if d.missing is None:  # the renderer refuses a missing value: no such prompt exists
            side.renderable.append(z3.Implies(present, v.known))
    return side


def _same(a: _Side, b: _Side) -> list[z3.BoolRef]:
    return [z3.And(x.guard == y.guard, z3.Implies(x.guard, x.value == y.value)) for x, y in zip(a.items, b.items)]


def _reads_coin(node: ast.AST, features: dict) -> bool:
    for n in ast.walk(node):
        if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "coin":
            return True
        if isinstance(n, ast.Name) and n.id in features and _reads_coin(features[n.id].tree, features):
            return True
    return False


# -- the report -----------------------------------------------------------------------------

@dataclass
class Counterexample:
    observations: tuple[dict, dict]
    changes: tuple[list[str], list[str]]
    prompt: str
    actions: tuple[str, str]
    rules: tuple[str, str]
    suggestions: list[str]


@dataclass
class CoinShare:
    rules: list[str]
    sampled: int      # feasible prompt cells sampled
    coin: int         # of which the coin decides

    @property
    def share(self) -> float | None:
        return self.coin / self.sampled if self.sampled else None


@dataclass
class CheckReport:
    status: str                       # proven | counterexample | unknown
    shown: Shown
    seconds: float
    counterexample: Counterexample | None = None
    coin: CoinShare | None = None
    reason: str = ""

    @property
    def exit_code(self) -> int:
        return {"proven": 0, "counterexample": 1, "unknown": 3}[self.status]

    def verdict(self) -> dict[str, Any]:
        """The summary a dataset card records (no timing: same spec, same bytes)."""
        out: dict[str, Any] = {"status": self.status}
        if self.coin:
            out["coin"] = {"rules": self.coin.rules, "sampled_prompts": self.coin.sampled,
                           "coin_prompts": self.coin.coin, "share": self.coin.share}
        if self.counterexample:
            out["suggestions"] = self.counterexample.suggestions
        if self.reason:
            out["reason"] = self.reason
        return out

    def text(self) -> str:
        lines = ["the user prompt shows: " + "; ".join(self.shown.lines())]
        if self.status == "proven":
            lines.append("proven: two observations that render the same user prompt get the same label"
                         + (" (outside the coin's designed ambiguity)" if self.coin else ""))
        elif self.status == "unknown":
            lines.append(f"unknown: the solver did not decide within the time-out ({self.reason})")
        else:
            c = self.counterexample
            lines.append("counterexample: two observations render the same user prompt and get different labels")
            for k in range(2):
                lines.append(f"  observation {k + 1}: {c.actions[k]} by {c.rules[k]}; "
                             f"{', '.join(c.changes[k]) or 'the default observation'}")
            lines.append("  the prompt they share:")
            lines += ["    " + line for line in c.prompt.splitlines() if line.strip()]
            lines += [f"  suggestion: {s}" for s in c.suggestions]
        if self.coin:
            share = "n/a" if self.coin.share is None else f"{100 * self.coin.share:.1f}%"
            lines.append(f"designed ambiguity: rules {', '.join(self.coin.rules)} draw coin(...) on ids the prompt "
                         f"does not show; they decide {self.coin.coin} of {self.coin.sampled} sampled prompt cells "
                         f"({share})")
        lines.append(f"{self.seconds:.2f} s")
        return "\n".join(lines)


# -- the check ------------------------------------------------------------------------------

class _Pair:
    def __init__(self, engine: Engine, renderer: Renderer, shown: Shown, budget: Budget):
        self.engine, self.renderer, self.shown, self.budget = engine, renderer, shown, budget
        self.codes: dict[str, int] = {}
        self.coin = z3.Function("coin", z3.IntSort(), z3.IntSort(), z3.BoolSort())
        self.pairs: set = set()
        self.a = _side("a:", self.codes, engine, renderer, shown, self.coin, self.pairs)
        self.b = _side("b:", self.codes, engine, renderer, shown, self.coin, self.pairs)
        compiled = engine.compiled
        self.coin_rules = [r.id for r, e in compiled.rules if _reads_coin(e.tree, compiled.features)]
        self.solver = z3.Solver()
        for s in (self.a, self.b):
            self.solver.add(*s.domain.constraints, *s.domain.free_strings(), *s.renderable, s.dec.decided)
        self.solver.add(*coin_axioms(self.coin, self.pairs))

    def coin_decided(self, side: _Side) -> z3.BoolRef:
        ids = [r.id for r, _ in self.engine.compiled.rules]
        return z3.Or([side.dec.first[ids.index(r)] for r in self.coin_rules] or [z3.BoolVal(False)])

    def check(self, query: list, assumptions=(), share: float = 0.5):
        left = self.budget.left()
        if left <= 0:
            return z3.unknown, None, "time-out"
        self.solver.set("timeout", max(1, int(1000 * left * share)))
        self.solver.push()
        try:
            self.solver.add(*query)
            r = self.solver.check(*assumptions)
            return (r, self.solver.model() if r == z3.sat else None, self.solver.reason_unknown())
        finally:
            self.solver.pop()


def check(engine: Engine, renderer: Renderer, timeout: float = TIMEOUT_S, coin_samples: int = COIN_SAMPLES
          ) -> CheckReport:
    t0 = time.perf_counter()
    fresh_context()   # same spec, same counterexample, whatever ran in this process before
    shown = trace(renderer)
    budget = Budget(timeout)
    pair = _Pair(engine, renderer, shown, budget)
    query = [*_same(pair.a, pair.b), pair.a.dec.action != pair.b.dec.action, z3.Not(pair.coin_decided(pair.a))]
    r, model, reason = pair.check(query)
    coin = _coin_share(pair, coin_samples) if pair.coin_rules and r != z3.unknown else None
    if r == z3.unsat:
        return CheckReport("proven", shown, time.perf_counter() - t0, coin=coin)
    if r != z3.sat:
        return CheckReport("unknown", shown, time.perf_counter() - t0, coin=coin, reason=reason or "time-out")
    model = _minimise(pair, query, model, default_observation(engine.compiled.spec))
    cx = _counterexample(pair, model)
    return CheckReport("counterexample", shown, time.perf_counter() - t0, cx, coin)


def _default(base: dict, slot: int | None, name: str):
    return (base["ownship"] if slot is None else base["intruders"][slot])[name]


def _minimise(pair: _Pair, query: list, model, base: dict):
    """Pins that keep the pair short and alike: fewest intruders, the first observation at the
    default values, the second equal to the first, round numbers, where the query allows."""
    pins: list[z3.BoolRef] = []
    a, b = pair.a.domain, pair.b.domain

    def attempt(extra: list) -> bool:
        nonlocal model
        r, m, _ = pair.check(query, pins + extra, share=0.05)
        if r == z3.sat:
            model = m
            pins.extend(extra)
            return True
        return False

    next((k for k in range(MAX_INTRUDERS + 1) if attempt([a.count == k, b.count == k])), None)
    for key, v in sorted(a.vars.items(), key=lambda kv: (kv[0][0] is not None, kv[0][0] or 0, kv[0][1])):
        slot, name = key
        default = _default(base, slot, name)
        types_ = OWNSHIP_TYPES if slot is None else INTRUDER_TYPES
        if types_[name] == NUM:
            attempt([v == real(default)])
        elif z3.is_bool(v):
            attempt([v == z3.BoolVal(default)])
        elif str(default) in a.codes:
            attempt([v == a.string(str(default))])
    for key, flag in a.nulls.items():
        attempt([z3.Not(flag)])
    for key, v in b.vars.items():
        if key in a.vars:
            attempt([v == a.vars[key]])
    for key, flag in b.nulls.items():
        if key in a.nulls:
            attempt([flag == a.nulls[key]])
    for d in (a, b):
        for key, v in d.vars.items():
            if z3.is_real(v):
                value = py_number(model.eval(v, model_completion=True))
                for digits in (0, 1, 2):
                    r = round(value, digits)
                    if r == value or attempt([v == real(r)]):
                        break
    return model


def _own_pairs(domain: Domain, pairs: set) -> set:
    ids = {v.get_id() for v in domain.vars.values()}
    return {(x, y) for x, y in pairs if all(z3.is_int_value(t) or t.get_id() in ids for t in (x, y))}


def _counterexample(pair: _Pair, model) -> Counterexample:
    engine, renderer = pair.engine, pair.renderer
    base = default_observation(engine.compiled.spec)
    obs = []
    for side in (pair.a, pair.b):
        problem = types.SimpleNamespace(domain=side.domain, coin=pair.coin,
                                        coin_pairs=_own_pairs(side.domain, pair.pairs))
        obs.append(Witnesses(problem, base, engine.seed, coin_value).observation(model))
    prompts = [renderer.user_prompt(o) for o in obs]
    decisions = [engine.decide(Observation.model_validate(o)) for o in obs]
    if prompts[0] != prompts[1] and pair.shown.opaque:
        used = ", ".join(_field(*k) for k in pair.shown.opaque)
        raise SpecError(f"the user template uses {used} other than by `describe` or printing it (compared, "
                        f"rounded, formatted), which the proof takes as not shown; the pair it found differs "
                        f"there: describe it with a descriptor", renderer.templates / "user.j2")
    if prompts[0] != prompts[1] or decisions[0].action == decisions[1].action:
        raise EncodingMismatch(f"the counterexample pair does not reproduce (same prompt: {prompts[0] == prompts[1]}, "
                               f"actions {decisions[0].action} and {decisions[1].action}): {obs}")
    rules = tuple(d.rule_id + (f" then override {d.override_id}" if d.override_id else "") for d in decisions)
    return Counterexample((obs[0], obs[1]), (changes(base, obs[0]), changes(base, obs[1])), prompts[0],
                          (decisions[0].action, decisions[1].action), rules, _suggest(pair, model))


def _fields(node: ast.AST, features: dict) -> set[str]:
    """The observation fields an expression reads, through the features it names."""
    out = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Attribute):
            out.add(n.attr)
        elif isinstance(n, ast.Name) and n.id in features:
            out |= _fields(features[n.id].tree, features)
    return out


def _owner(compiled, text: str) -> str:
    for name, e in compiled.features.items():
        if text in ast.unparse(e.tree):
            return f"feature `{name}`"
    for r, e in [*compiled.rules, *compiled.overrides]:
        if text in ast.unparse(e.tree):
            return f"rule `{r.id}`"
    return "a rule"


def _suggest(pair: _Pair, model) -> list[str]:
    """For each atomic predicate that tells the pair apart, the comparison in it that the prompt
    does not carry: a threshold that is no edge (or point) of the descriptor of that quantity,
    or a field the prompt does not show at all."""
    compiled, renderer, shown = pair.engine.compiled, pair.renderer, pair.shown
    ev = lambda t: model.eval(t, model_completion=True)  # noqa: E731
    raw = {name for _, name in shown.raw}
    out: list[str] = []
    for atom in atoms_of(compiled):
        states = []
        for side in (pair.a, pair.b):
            v = side.dec.encoder.encode(atom.expr.tree, action=side.dec.selected if atom.override else None)
            states.append((z3.is_true(ev(v.known)), z3.is_true(ev(v.value))))
        if states[0] == states[1]:
            continue
        for cmp in (n for n in ast.walk(atom.expr.tree) if isinstance(n, ast.Compare) and len(n.ops) == 1):
            out += _suggest_compare(compiled, renderer, shown, cmp)
        for n in ast.walk(atom.expr.tree):  # booleans and strings read directly
            if isinstance(n, ast.Attribute) and getattr(n, "_type", NUM) != NUM and n.attr not in raw:
                out.append(f"{_owner(compiled, ast.unparse(n))} reads `{ast.unparse(n)}`, which the user "
                           f"template does not show")
    return list(dict.fromkeys(out)) or ["the pair differs in a rule condition the prompt carries no word for"]


def _suggest_compare(compiled, renderer: Renderer, shown: Shown, cmp: ast.Compare) -> list[str]:
    left, right = cmp.left, cmp.comparators[0]
    owner, features = _owner(compiled, ast.unparse(cmp)), compiled.features
    what = f"{owner} compares `{ast.unparse(left)}` with `{ast.unparse(right)}`"
    fields = _fields(cmp, features)
    if not fields:
        return []
    described = [renderer.descriptors[d] for d in sorted({d for d, _ in shown.described})]
    reads = {d.name: _fields(d.expr.tree, {}) for d in described}
    matches = [d for d in described if reads[d.name] == fields] or \
        [d for d in described if fields <= reads[d.name]]  # the descriptors of exactly these fields, else any
    if not matches:
        if fields <= {name for _, name in shown.raw}:
            return []
        return [f"{what}; no descriptor the user template calls describes it, and it is not shown raw"]
    constant = right if not _fields(right, features) else left if not _fields(left, features) else None
    equality = isinstance(cmp.ops[0], (ast.Eq, ast.NotEq))
    out = []
    for d in matches:
        # a threshold on one side, else two observed values compared: the edge is where they are equal
        value = 0.0 if constant is None else _evaluate(compiled, constant)
        if value in (dict(d.points) if equality else (*d.edges, *dict(d.points))):
            continue
        text = "" if constant is None else ast.unparse(constant)
        at = ("where they are equal (0)" if constant is None else
              f"at {text}" if text == f"{value:g}" else f"at {text} = {value:g}")
        edges = ", ".join(t if t == f"{e:g}" else f"{t} = {e:g}" for t, e in zip(d.edge_text, d.edges))
        out.append(f"{what}; descriptor `{d.name}` (quantity `{d.quantity}`) has no "
                   f"{'point' if equality else 'edge'} {at} (its edges: {edges})")
    return out


def _evaluate(compiled, node: ast.AST) -> float:
    e = parse(ast.unparse(node), Scope(compiled.parameters), NUM)
    return float(compile_scalar({"x": e}, Scope(compiled.parameters), 0)["x"]({}, (), compiled.parameters, {}, {}))


def _coin_share(pair: _Pair, samples: int) -> CoinShare:
    """The share of prompt cells the coin decides: seeded random cells (a random value for every
    shown item: a word of each descriptor, a count, a raw boolean or string value), each asked
    for a realising observation; the cell counts when one exists, and for the coin when the
    coin's rules decide it."""
    rng = random.Random(0)
    side = pair.a
    coin = pair.coin_decided(side)
    feasible = hits = 0
    for _ in range(samples):
        pins = []
        count = rng.randrange(MAX_INTRUDERS + 1)
        pins.append(side.domain.count == count)
        for item in side.items:
            if item.words:
                pins.append(z3.Implies(item.guard, item.value == rng.choice(item.words)))
            elif z3.is_bool(item.value):
                pins.append(z3.Implies(item.guard, item.value == z3.BoolVal(rng.random() < 0.5)))
        r, model, _ = pair.check(pins, share=0.02)
        if r == z3.sat:
            feasible += 1
            hits += z3.is_true(model.eval(coin, model_completion=True))
    return CoinShare(pair.coin_rules, feasible, hits)


__all__ = ["CheckReport", "CoinShare", "Counterexample", "Shown", "check", "trace"]
