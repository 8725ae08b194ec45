"""One property across every evaluator: generated conditions, generated observations, one truth value.

Hypothesis draws a condition from the grammar of the condition language (comparison chains,
arithmetic, `x if c else y`, any/all with and without `if`, len, min/max/abs, known, coin,
parameters, features, `intruders[k]` and loop fields, string and boolean comparisons) and
observations with 0, 1 or 2 intruders, null times to collision and equal values (ties,
division by zero); every evaluator of tests.rules.evaluators (scalar, batch kernel,
durable_rules, the analysis's z3 encoding) must give the same value: true, false or missing.
"""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.rules.evaluators import EVALUATORS, FEATURES, PARAMETERS, probe_spec, values
from toolkit.spec.observation import Observation

OWN_NUM = ["ownship.speed_mps", "ownship.dist_to_next_wpt_m", "ownship.desired_speed_mps"]
INTR_NUM = ["distance_m", "time_to_collision_s", "speed_mps"]
NUM_FEATURES = [k for k in FEATURES if k == "ttc_margin"]
BOOL_FEATURES = [k for k in FEATURES if k == "urgent"]


def numbers(loop: bool, depth: int):
    leaves = [st.sampled_from(OWN_NUM), st.sampled_from(["0", "5", "20", "300", "-2.5"]),
              st.sampled_from(list(PARAMETERS) + NUM_FEATURES + ["len(intruders)"]),
              st.builds(lambda k, f: f"intruders[{k}].{f}", st.integers(0, 1), st.sampled_from(INTR_NUM))]
    if loop:
        leaves.append(st.sampled_from([f"i.{f}" for f in INTR_NUM]))
    leaf = st.one_of(*leaves)
    if depth == 0:
        return leaf
    sub = numbers(loop, depth - 1)
    return st.one_of(
        leaf,
        st.builds(lambda a, op, b: f"({a} {op} {b})", sub, st.sampled_from("+-*/"), sub),
        st.builds(lambda fn, xs: f"{fn}({', '.join(xs)})", st.sampled_from(["min", "max"]), st.lists(sub, min_size=2, max_size=3)),
        st.builds(lambda a: f"abs({a})", sub),
        st.builds(lambda a: f"-{a}", sub),
        st.builds(lambda a, c, b: f"({a} if {c} else {b})", sub, conditions(loop, depth - 1, loops=False), sub),
    )


def conditions(loop: bool, depth: int, loops: bool = True):
    ids = ["ownship.id", "intruders[0].id", "intruders[1].id"] + (["i.id"] if loop else [])
    domains = [("ownship.next_wpt_type", "Merge"), ("intruders[0].config", "X"), ("intruders[1].next_wpt_type", "Route")]
    domains += [("i.config", "Y")] if loop else []
    strings = st.one_of(
        st.builds(lambda fv, op: f"{fv[0]} {op} {fv[1]!r}", st.sampled_from(domains), st.sampled_from(["==", "!="])),
        st.builds(lambda a, b: f"{a} != {b}", st.sampled_from(["ownship.route_id", "intruders[0].route_id"]),
                  st.sampled_from(["intruders[1].route_id"] + (["i.route_id"] if loop else []))),
    )
    flags = ["ownship.had_nmac", "intruders[0].ahead", "intruders[1].same_route", "true", "false"] + BOOL_FEATURES
    leaves = [st.sampled_from(flags + (["i.ahead", "i.same_route"] if loop else [])),
              st.builds(lambda a, b: f"coin({a}, {b})", st.sampled_from(ids), st.sampled_from(ids)),
              st.builds(lambda x: f"known({x})", numbers(loop, 0))]
    num = numbers(loop, min(depth, 1))
    comparisons = st.one_of(
        st.builds(lambda a, op, b: f"{a} {op} {b}", num, st.sampled_from(["<", "<=", ">", ">=", "==", "!="]), num),
        st.builds(lambda a, b, c: f"{a} <= {b} < {c}", num, num, num),
        strings,
    )
    leaf = st.one_of(*leaves, comparisons)
    if depth == 0:
        return leaf
    sub = conditions(loop, depth - 1, loops)
    options = [
        leaf,
        st.builds(lambda a: f"not ({a})", sub),
        st.builds(lambda xs, op: "(" + f" {op} ".join(xs) + ")", st.lists(sub, min_size=2, max_size=3),
                  st.sampled_from(["and", "or"])),
        st.builds(lambda a, c, b: f"({a} if {c} else {b})", sub, sub, sub),
        st.builds(lambda a, b: f"(({a}) == ({b}))", sub, sub),
    ]
    if loops and not loop:  # loops do not nest
        body = conditions(True, depth - 1, loops=False)
        options.append(st.builds(lambda fn, e, c: f"{fn}({e} for i in intruders{' if ' + c if c else ''})",
                                 st.sampled_from(["any", "all"]), body, st.one_of(st.none(), body)))
    return st.one_of(*options)


@st.composite
def intruder(draw, k: int):
    return {"id": draw(st.sampled_from(["B01", "C02"])) + str(k), "type": "t", "config": draw(st.sampled_from("XY")),
            "lat": 33.15, "lon": -96.82, "alt_m": 120.0, "heading_deg": 0.0,
            "speed_mps": draw(st.sampled_from([0.0, 5.0, 20.0])), "route_id": draw(st.sampled_from(["R1", "R2"])),
            "next_wpt_id": "W", "next_wpt_type": draw(st.sampled_from(["Merge", "Route"])),
            "dist_to_next_wpt_m": 200.0, "last_action": "hold",
            "distance_m": draw(st.sampled_from([0.0, 5.0, 300.0, 301.0])),
            "time_to_collision_s": draw(st.sampled_from([None, None, 0.0, 5.0, 20.0])),
            "same_route": draw(st.booleans()), "ahead": draw(st.booleans())}


@st.composite
def observations(draw):
    own = {"id": draw(st.sampled_from(["A01", "B010"])), "type": "t", "config": "X", "lat": 33.15, "lon": -96.82,
           "alt_m": 120.0, "heading_deg": 0.0, "speed_mps": draw(st.sampled_from([0.0, 5.0, 20.0])),
           "min_speed_mps": 0.0, "max_speed_mps": 44.88, "accel_mps2": 1.71,
           "desired_speed_mps": draw(st.sampled_from([5.0, 20.0])), "route_id": draw(st.sampled_from(["R1", "R2"])),
           "next_wpt_id": "W", "next_wpt_type": draw(st.sampled_from(["Merge", "Intersection"])),
           "dist_to_next_wpt_m": draw(st.sampled_from([0.0, 300.0, 301.0])), "sensing_range_m": 1000.0,
           "last_action": "hold", "had_nmac": draw(st.booleans())}
    intr = sorted([draw(intruder(k)) for k in range(draw(st.integers(0, 2)))], key=lambda i: i["distance_m"])
    return Observation.model_validate({"ownship": own, "intruders": intr})


@settings(max_examples=120, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large])
@given(condition=conditions(False, 2), batch=st.lists(observations(), min_size=1, max_size=4))
def test_every_evaluator_gives_the_same_truth_value(tmp_path, condition, batch):
    compiled = probe_spec(condition, tmp_path / "probe.yaml")
    for observation in batch:
        got = values(compiled, observation)
        assert len(set(got.values())) == 1, (condition, observation.model_dump(), got)


def test_the_registry_has_every_engine():
    assert {"scalar", "batch", "smt"} <= set(EVALUATORS)
