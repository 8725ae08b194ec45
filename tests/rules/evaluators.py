"""Every evaluator of the condition language, behind one signature, for the cross-evaluator tests.

An evaluator is `fn(compiled, observation) -> True | False | None`: the three-valued truth
of the condition of rule `probe` of a compiled spec (see `probe_spec`). Adding an evaluator is
one more entry in EVALUATORS.

`probe_spec` also declares rule `probe_not: not (<condition>)`, so an evaluator that only
says which rules hold (durable_rules) still shows all three values: the condition is true
where `probe` holds, false where `probe_not` holds, missing where neither does.
"""

from __future__ import annotations

import importlib.util
import textwrap

from toolkit.rules import Engine
from toolkit.rules.codegen import batch_inputs, compile_table, truth_values
from toolkit.spec.rules import CompiledSpec, load_rulespec

FEATURES = {  # what generated conditions may name besides the observation
    "ttc_margin": "intruders[0].time_to_collision_s - 10",
    "urgent": "any(i.time_to_collision_s < 30 for i in intruders)",
}
PARAMETERS = {"radius_m": 300}


def probe_spec(condition: str, path, features: dict[str, str] | None = None, hit_policy: str = "FIRST") -> CompiledSpec:
    feats = FEATURES if features is None else features
    text = textwrap.dedent(f"""\
        name: probe
        hit_policy: {hit_policy}
        parameters:
        """) + "".join(f"  {k}: {{value: {v}, unit: m}}\n" for k, v in PARAMETERS.items()) + \
        ("features:\n" + "".join(f"  {k}: {v!r}\n" for k, v in feats.items()) if feats else "") + \
        textwrap.dedent(f"""\
        rules:
          - {{id: probe, when: {condition!r}, then: accelerate}}
          - {{id: probe_not, when: {'not (' + condition + ')'!r}, then: decelerate}}
          - {{id: rest, when: 'true', then: hold}}
        """)
    path.write_text(text)
    return load_rulespec(path)


def _from_hits(hits) -> bool | None:
    probe, probe_not = "probe" in hits, "probe_not" in hits
    assert not (probe and probe_not), "a condition and its negation both hold"
    return True if probe else False if probe_not else None


_ENGINES: dict[int, Engine] = {}


def _native(compiled: CompiledSpec) -> Engine:
    key = id(compiled)
    if key not in _ENGINES:
        _ENGINES.clear()  # one spec at a time
        _ENGINES[key] = Engine(compiled, seed=1)
    return _ENGINES[key]


def scalar(compiled: CompiledSpec, observation) -> bool | None:
    """The scalar path's own value (`rules test`, `explain`), checked against its hits."""
    engine = _native(compiled)
    value = engine.truths(observation)["probe"]
    assert value is _from_hits(engine.hits(observation))
    return value


def batch(compiled: CompiledSpec, observation) -> bool | None:
    """The numpy kernel (`decide_batch`, labels, the simulation): the probe's true and false masks."""
    (_, expr), = [(r, e) for r, e in compiled.rules if r.id == "probe"]
    engine = _native(compiled)
    kernel = compile_table({}, compiled.scope, engine.seed, features={**compiled.features, "_probe": expr},
                           export={"_probe"})
    value = truth_values(kernel(*batch_inputs([observation]), compiled.parameters, {}, {})[0])["_probe"][0]
    hits = engine.evaluate(*batch_inputs([observation]))[1]
    assert _from_hits([rid for rid, h in zip(engine.rule_ids, hits) if h[0]]) == (None if value != value else bool(value))
    return None if value != value else bool(value)


def durable(compiled: CompiledSpec, observation) -> bool | None:
    """durable_rules: which of probe / probe_not the ruleset fires."""
    from toolkit.rules.durable import DurableEngine
    with DurableEngine(compiled, seed=1) as engine:
        return _from_hits(engine.hits(observation))


def smt(compiled: CompiledSpec, observation) -> bool | None:
    """The static analysis's z3 encoding, with the observation's values pinned."""
    from toolkit.rules.codegen import coin_value
    from toolkit.rules.smt import truths
    return truths(compiled, observation, 1, coin_value)["probe"]


EVALUATORS = {"scalar": scalar, "batch": batch, "smt": smt}
if importlib.util.find_spec("durable") is not None:  # durable-rules builds on Python 3.11-3.12 only
    EVALUATORS["durable"] = durable


def values(compiled: CompiledSpec, observation) -> dict[str, bool | None]:
    """Every evaluator's value of the probe on one observation."""
    return {name: fn(compiled, observation) for name, fn in EVALUATORS.items()}
