"""The written semantics of missing values (README, "The condition language"), row by row, in
every evaluator; DMN-TCK-style ternary cases; and the load-time checks of conditions."""

from __future__ import annotations

import time

import pytest
from typer.testing import CliRunner

from tests.rules.evaluators import EVALUATORS, probe_spec, values
from toolkit.cli import app
from toolkit.rules import load_engine
from toolkit.spec.observation import Observation
from toolkit.spec.rules import SpecError, load_rulespec

OWN = {"id": "A01", "type": "t", "config": "X", "lat": 33.15, "lon": -96.82, "alt_m": 120.0, "heading_deg": 0.0,
       "speed_mps": 20.0, "min_speed_mps": 0.0, "max_speed_mps": 44.88, "accel_mps2": 1.71,
       "desired_speed_mps": 25.0, "route_id": "R1", "next_wpt_id": "W", "next_wpt_type": "Merge",
       "dist_to_next_wpt_m": 300.0, "sensing_range_m": 1000.0, "last_action": "hold", "had_nmac": False}
INTR = {"id": "B01", "type": "t", "config": "Y", "lat": 33.15, "lon": -96.82, "alt_m": 120.0, "heading_deg": 0.0,
        "speed_mps": 20.0, "route_id": "R1", "next_wpt_id": "W", "next_wpt_type": "Merge",
        "dist_to_next_wpt_m": 200.0, "last_action": "hold", "distance_m": 300.0, "time_to_collision_s": 20.0,
        "same_route": True, "ahead": True}


def obs(*ttcs, **own) -> Observation:
    """An observation with one intruder per given time to collision (None: null)."""
    intr = [{**INTR, "id": f"B0{k}", "distance_m": 300.0 + k, "time_to_collision_s": t} for k, t in enumerate(ttcs)]
    return Observation.model_validate({"ownship": {**OWN, **own}, "intruders": intr})


EMPTY, NULL, NULLS = obs(), obs(None), obs(None, None)
MISSING = "intruders[0].ahead"  # a missing condition when the sky is empty
ROWS = [
    # comparisons, == and != included, with a missing operand are missing
    ("intruders[0].distance_m != 300", EMPTY, None),
    ("intruders[0].distance_m == 300", EMPTY, None),
    ("intruders[0].distance_m < 300 < 400", EMPTY, None),
    ("not intruders[0].ahead", EMPTY, None),
    ("intruders[0].ahead == false", EMPTY, None),
    ("intruders[0].config != 'X'", EMPTY, None),
    ("intruders[0].id == intruders[1].id", EMPTY, None),
    ("intruders[0].time_to_collision_s > 0", NULL, None),
    ("intruders[0].time_to_collision_s + 1 > 0", NULL, None),
    # coin with a missing operand
    ("coin(ownship.id, intruders[0].id)", EMPTY, None),
    ("not coin(ownship.id, intruders[0].id)", EMPTY, None),
    ("coin(ownship.id, intruders[0].id) != coin(intruders[0].id, ownship.id)", NULL, True),
    # min/max skip missing operands; missing only when all are
    ("min(intruders[0].time_to_collision_s, 10) == 10", NULL, True),
    ("min(10, intruders[0].time_to_collision_s) == 10", NULL, True),
    ("max(intruders[1].time_to_collision_s, 3, intruders[0].time_to_collision_s) == 3", NULL, True),
    ("known(min(intruders[0].time_to_collision_s, intruders[1].time_to_collision_s))", NULLS, False),
    ("min(intruders[0].time_to_collision_s, intruders[1].time_to_collision_s) > 0", NULLS, None),
    ("abs(intruders[0].time_to_collision_s) >= 0", NULL, None),
    # division by zero is missing
    ("ownship.speed_mps / (ownship.speed_mps - ownship.speed_mps) > 0", EMPTY, None),
    ("known(ownship.speed_mps / 0)", EMPTY, False),
    ("ownship.speed_mps / 4 == 5", EMPTY, True),
    # x if c else y with c missing is missing
    ("(1 if intruders[0].ahead else 2) > 0", EMPTY, None),
    ("(1 if len(intruders) > 0 else 2) == 2", EMPTY, True),
    (f"(true if {MISSING} else true)", EMPTY, None),
    # known() and len() are never missing
    ("known(intruders[0].time_to_collision_s)", EMPTY, False),
    ("not known(intruders[0].time_to_collision_s)", NULL, True),
    ("len(intruders) == 0", EMPTY, True),
    # any/all over the intruders present
    ("any(i.time_to_collision_s < 5 for i in intruders)", EMPTY, False),
    ("all(i.time_to_collision_s < 5 for i in intruders)", EMPTY, True),
    ("any(i.time_to_collision_s < 5 for i in intruders)", NULL, None),
    ("all(i.time_to_collision_s < 5 for i in intruders)", NULL, None),
    ("any(i.time_to_collision_s < 5 for i in intruders)", obs(None, 1.0), True),
    ("all(i.time_to_collision_s < 5 for i in intruders)", obs(None, 1.0), None),
    ("any(i.time_to_collision_s < 5 for i in intruders)", obs(None, 100.0), None),
    ("all(i.time_to_collision_s < 5 for i in intruders)", obs(None, 100.0), False),
    ("all(i.distance_m < 5 for i in intruders)", obs(None, 100.0), False),
    ("any(i.ahead for i in intruders)", obs(None), True),
    # an `if` that is missing leaves the intruder out (SQL's WHERE)
    ("any(i.distance_m < 500 for i in intruders if i.time_to_collision_s < 5)", NULL, False),
    ("all(i.distance_m > 500 for i in intruders if i.time_to_collision_s < 5)", NULL, True),
    # features and parameters carry missing values through
    ("ttc_margin > 0", NULL, None),
    ("not urgent", NULL, None),
    ("urgent or ownship.speed_mps > 0", NULL, True),
    ("ownship.dist_to_next_wpt_m <= radius_m", EMPTY, True),
]

# DMN TCK style ternary logic: `and`, `or`, `not` over true/false/null (here: a missing condition)
TERNARY = {"true": True, "false": False, MISSING: None}
KLEENE_AND = {(True, True): True, (True, False): False, (True, None): None, (False, False): False,
              (False, None): False, (None, None): None}


def _kleene(a, b, op):
    key = (a, b) if (a, b) in KLEENE_AND else (b, a)
    if op == "and":
        return KLEENE_AND[key]
    nots = {True: False, False: True, None: None}  # a or b == not (not a and not b)
    return nots[_kleene(nots[a], nots[b], "and")]


TERNARY_ROWS = [(f"({x}) {op} ({y})", _kleene(TERNARY[x], TERNARY[y], op))
                for x in TERNARY for y in TERNARY for op in ("and", "or")]
TERNARY_ROWS += [(f"not ({x})", {True: False, False: True, None: None}[v]) for x, v in TERNARY.items()]


@pytest.mark.parametrize("condition, observation, expected", ROWS, ids=[r[0] + f" [{len(r[1].intruders)}]" for r in ROWS])
def test_semantics_row(tmp_path, condition, observation, expected):
    compiled = probe_spec(condition, tmp_path / "probe.yaml")
    assert values(compiled, observation) == {name: expected for name in EVALUATORS}


@pytest.mark.parametrize("condition, expected", TERNARY_ROWS, ids=[r[0] for r in TERNARY_ROWS])
def test_ternary_logic(tmp_path, condition, expected):
    compiled = probe_spec(condition, tmp_path / "probe.yaml", features={})
    assert values(compiled, EMPTY) == {name: expected for name in EVALUATORS}


MERGE_SPEC = """\
name: empty merge
rules:
  - {id: yield_to_traffic, when: "ownship.next_wpt_type == 'Merge' and not intruders[0].ahead", then: decelerate}
  - {id: follow_far, when: "intruders[0].distance_m != 300 and ownship.next_wpt_type == 'Merge'", then: decelerate}
  - {id: tie_break, when: "coin(ownship.id, intruders[0].id)", then: decelerate}
  - {id: empty_merge, when: "ownship.next_wpt_type == 'Merge' and len(intruders) == 0", then: hold}
  - {id: rest, when: "true", then: accelerate}
"""


@pytest.mark.parametrize("engine", ["native", "durable"])
def test_at_a_merge_with_an_empty_sky_hold(tmp_path, engine):
    if engine == "durable":
        pytest.importorskip("durable")
    path = tmp_path / "merge.yaml"
    path.write_text(MERGE_SPEC)
    e = load_engine(path, engine=engine)
    d = e.decide(EMPTY)
    assert (d.action, d.rule_id) == ("hold", "empty_merge")
    busy = obs(None, 5.0)  # intruders at 300 and 301 m, the first one ahead
    assert [x.rule_id for x in e.decide_batch([EMPTY, busy])] == ["empty_merge", "tie_break"]
    busy.intruders[0].ahead = False
    assert e.decide(busy).rule_id == "yield_to_traffic"


def test_shipped_spec_is_complete_under_three_valued_logic():
    """Every shipped feature is known whenever the observation is valid (the `len > 0`
    guards make `collision_risk` false, not missing, with no intruder), so no rule is lost."""
    engine = load_engine("rulespecs/deconfliction.yaml")
    for o in (EMPTY, NULL, NULLS, obs(None, 3.0, dist_to_next_wpt_m=1000.0)):
        assert all(v is not None for v in engine.features(o).values())
        engine.decide(o)


# ---- load-time checks ---------------------------------------------------------------------
def _load_error(tmp_path, when: str, extra: str = "") -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(f"name: bad\nrules:\n  - {{id: a, when: {when!r}, then: hold}}\n{extra}")
    with pytest.raises(SpecError) as exc:
        load_rulespec(path)
    return str(exc.value)


@pytest.mark.parametrize("when, message", [
    ("ownship.speed_mps > 1e999", "a number must be finite"),
    ("ownship.speed_mps > " + "9" * 400, "at most 2^53"),
    ("ownship.config == 'Z'", "'Z' is not a value of ownship.config (one of X, Y); did you mean 'Y'?"),
    ("intruders[1].next_wpt_type != 'merge'", "did you mean 'Merge'?"),
    ("'hodl' == ownship.last_action", "did you mean 'hold'?"),
    ("-" * 60 + "ownship.speed_mps > 0", "nested too deeply"),
    ("abs(" * 45 + "ownship.speed_mps" + ")" * 45 + " > 0", "nested too deeply"),
])
def test_bad_conditions_are_load_errors_naming_the_line(tmp_path, when, message):
    text = _load_error(tmp_path, when)
    assert "bad.yaml:3: rules[0].when:" in text and message in text, text


def test_action_constants_checked_against_the_spec_actions(tmp_path):
    text = _load_error(tmp_path, "true", "overrides:\n  - {id: o, when: \"action == 'accelerat'\", then: hold}\n")
    assert "bad.yaml:5: overrides[0].when: 'accelerat' is not a value of action" in text
    assert "did you mean 'accelerate'?" in text


def test_non_finite_parameter_is_an_error(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("name: p\nparameters:\n  d: {value: .nan, unit: m}\nrules:\n  - {id: a, when: 'd > 0', then: hold}\n")
    with pytest.raises(SpecError, match=r"p.yaml:3: parameters.d.value: .*finite"):
        load_rulespec(path)


def test_a_50000_term_chain_is_refused_quickly_and_a_300_term_sum_compiles(tmp_path):
    from toolkit.spec.expr import ExprError, Scope, parse
    t = time.perf_counter()  # the expression layer (a 1.5 MB YAML scalar itself takes pyyaml seconds)
    with pytest.raises(ExprError, match="expression too long"):
        parse(" and ".join(f"ownship.speed_mps > {k}" for k in range(50_000)), Scope({}))
    with pytest.raises(ExprError, match="expression too large"):
        parse(" and ".join(["x"] * 3_000), Scope({}))
    assert time.perf_counter() - t < 5
    nodes = " and ".join(f"ownship.speed_mps > {k}" for k in range(450))
    assert "more than 2,000 syntax nodes" in _load_error(tmp_path, nodes)
    total = " + ".join(["ownship.speed_mps"] * 300) + " == 6000"
    compiled = probe_spec(total, tmp_path / "sum.yaml", features={})
    assert values(compiled, EMPTY) == {name: True for name in EVALUATORS}
    # compile time grows linearly with an and-chain's length (no quadratic step)
    times = []
    for n in (60, 240):
        cond = " and ".join(f"ownship.speed_mps > {k}" for k in range(n))
        t = time.perf_counter()
        load_engine(probe_spec(cond, tmp_path / f"c{n}.yaml", features={}).file)
        times.append(time.perf_counter() - t)
    assert times[1] < 4 * times[0] * 2, times  # x4 terms: at most ~x8 time (noise), not x16


def test_yaml_boolean_condition_is_accepted(tmp_path):
    path = tmp_path / "t.yaml"
    path.write_text("name: t\nfeatures: {always: true}\nrules:\n  - {id: a, when: false, then: hold}\n"
                    "  - {id: b, when: always, then: accelerate}\n")
    assert load_engine(path).decide(EMPTY).rule_id == "b"


# ---- CLI messages -------------------------------------------------------------------------
GAP_SPEC = """\
name: gappy
hit_policy: {policy}
rules:
  - {{id: slow, when: "ownship.speed_mps < 10", then: accelerate}}
  - {{id: fast, when: "ownship.speed_mps > 30", then: decelerate}}
examples:
  defaults: {{ownship: {own}}}
  cases:
    - {{name: a gap, given: {{ownship: {{speed_mps: 20}}}}, expect: hold}}
    - {{name: slow one, given: {{ownship: {{speed_mps: 5}}}}, expect: accelerate}}
"""


def test_rules_test_names_the_failing_example_and_runs_the_rest(tmp_path):
    import json
    path = tmp_path / "gap.yaml"
    path.write_text(GAP_SPEC.format(policy="FIRST", own=json.dumps(OWN)))
    r = CliRunner().invoke(app, ["rules", "test", str(path)])
    assert r.exit_code == 1, r.output
    assert "FAIL  a gap: expected hold, got no decision: no rule fires" in r.output
    assert "PASS  slow one" in r.output and "1 passed, 1 failed" in r.output


@pytest.mark.parametrize("policy, words", [("FIRST", "(first hit)"), ("UNIQUE", "(the only hit)")])
def test_explain_says_first_hit_only_under_first(tmp_path, policy, words):
    import json
    path = tmp_path / "gap.yaml"
    path.write_text(GAP_SPEC.format(policy=policy, own=json.dumps(OWN)))
    data = tmp_path / "obs.jsonl"
    data.write_text(obs(None, speed_mps=5.0).model_dump_json() + "\n")
    r = CliRunner().invoke(app, ["rules", "explain", str(path), "-i", str(data)])
    assert r.exit_code == 0, r.output
    assert f"decision: accelerate by slow {words}" in r.output
    assert ("first hit" in r.output) == (policy == "FIRST")


def test_features_doubling_each_other_are_refused_at_load(tmp_path):
    """f1 = f0 + f0, f2 = f1 + f1, ...: written out (as durable_rules inlines features) the
    condition doubles per feature; the load refuses it at the feature that crosses the bound."""
    feats = "  f0: ownship.speed_mps + ownship.speed_mps\n" + "".join(f"  f{k}: f{k - 1} + f{k - 1}\n" for k in range(1, 30))
    path = tmp_path / "bomb.yaml"
    path.write_text("name: b\nfeatures:\n" + feats + "rules:\n  - {id: a, when: 'f29 > 0', then: hold}\n")
    t = time.perf_counter()
    with pytest.raises(SpecError, match=r"bomb.yaml:14: features.f11: with its features written out .*at most 20,000"):
        load_rulespec(path)
    assert time.perf_counter() - t < 2
