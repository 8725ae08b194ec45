"""`rules check` as a decision procedure: planted defects of every kind, found with witnesses the
engines decide as the solver says; clean specs of each kind report nothing; bounds hold."""

import time

import pytest
import yaml
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.rules import load_engine
from toolkit.rules.analysis import EncodingMismatch, check, table
from toolkit.spec.actions import default_action_set
from toolkit.spec.observation import Observation

ACTIONS = default_action_set().names   # the documented default vocabulary

runner = CliRunner()


def spec_file(tmp_path, rules, hit_policy="UNIQUE", features=None, overrides=None, parameters=None, name="planted",
              actions=None):
    """A spec file; its actions are the ones its rules and overrides name unless given."""
    used = {r["then"] for r in rules + (overrides or [])}
    doc = {"name": name, "actions": actions or [a for a in ACTIONS if a in used], "hit_policy": hit_policy,
           "parameters": parameters or {},
           "features": features or {}, "rules": rules, "overrides": overrides or []}
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def findings(path, kind=None, timeout=60):
    engine = load_engine(path)
    report = check(engine, timeout)
    return [f for f in report.findings if kind is None or f.kind == kind], engine


def rule(id_, when, then="hold"):
    return {"id": id_, "when": when, "then": then}


def decided_by_both(path, witness):
    """The witness as an observation, and the native engine, once durable_rules has found the
    same rules holding on it."""
    obs = Observation.model_validate(witness)
    native = load_engine(path)
    with load_engine(path, engine="durable") as durable:
        assert durable.hits(obs) == native.hits(obs), witness
    return obs, native


def three_valued() -> bool:
    """Whether the engines evaluate missing values three-valued (issue 11 point 1): a comparison
    with an absent intruder's field is missing, so `!=` does not hold on an empty sky."""
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as d:
        engine = load_engine(spec_file(Path(d), [rule("x", "intruders[0].distance_m != 300")]))
    own = {"id": "A", "type": "t", "config": "X", "lat": 0, "lon": 0, "alt_m": 0, "heading_deg": 0, "speed_mps": 1,
           "route_id": "R", "next_wpt_id": "W", "next_wpt_type": "Route", "dist_to_next_wpt_m": 1,
           "min_speed_mps": 0, "max_speed_mps": 2, "accel_mps2": 1, "desired_speed_mps": 1, "sensing_range_m": 1}
    return engine.hits(Observation.model_validate({"ownship": own, "intruders": []})) == []


needs_3vl = pytest.mark.skipif(not three_valued(), reason="needs the three-valued evaluators of issue 11 point 1")


# -- two or three fields moving together ---------------------------------------------------

MEAN = "(intruders[0].speed_mps + intruders[1].speed_mps) / 2"


def test_overlap_on_the_mean_of_two_intruders(tmp_path):
    """Both rules hold only when intruders[0] is just under 12 m/s and intruders[1] just under
    29 m/s: the mean must pass 20, which no single field can do alone."""
    p = spec_file(tmp_path, [
        rule("fast_pair", f"len(intruders) == 2 and {MEAN} > 20", "decelerate"),
        rule("slow_lead", "len(intruders) == 2 and intruders[0].speed_mps < 12 and intruders[1].speed_mps < 29",
             "accelerate"),
        rule("rest", f"not (len(intruders) == 2 and {MEAN} > 20) and "
                     "not (len(intruders) == 2 and intruders[0].speed_mps < 12 and intruders[1].speed_mps < 29)"),
    ])
    found, engine = findings(p)
    assert [f.kind for f in found] == ["overlap"]
    assert "'fast_pair' and 'slow_lead'" in found[0].message
    obs, native = decided_by_both(p, found[0].witness)
    s0, s1 = (i.speed_mps for i in obs.intruders)
    assert s0 < 12 and s1 < 29 and s0 + s1 > 40
    assert native.hits(obs) == ["fast_pair", "slow_lead"]
    assert any(c.startswith("intruders[1].speed_mps=") for c in found[0].changes)


def test_gap_on_a_difference_of_three_fields(tmp_path):
    """A gap exactly where own - (i0 + i1) / 2 equals 5: a thin set of three fields."""
    diff = f"ownship.speed_mps - {MEAN}"
    p = spec_file(tmp_path, [
        rule("ahead", f"len(intruders) == 2 and {diff} > 5", "decelerate"),
        rule("behind", f"len(intruders) == 2 and {diff} < 5", "accelerate"),
        rule("fewer", "len(intruders) < 2"),
    ], hit_policy="FIRST")
    found, _ = findings(p, "gap")
    assert found
    obs, native = decided_by_both(p, found[0].witness)
    o, (a, b) = obs.ownship, obs.intruders
    assert o.speed_mps - (a.speed_mps + b.speed_mps) / 2 == 5
    assert native.hits(obs) == []


def test_the_same_spec_without_the_gap_is_clean(tmp_path):
    diff = f"ownship.speed_mps - {MEAN}"
    p = spec_file(tmp_path, [
        rule("ahead", f"len(intruders) == 2 and {diff} > 5", "decelerate"),
        rule("behind", f"len(intruders) == 2 and {diff} <= 5", "accelerate"),
        rule("fewer", "len(intruders) < 2"),
    ])
    assert findings(p)[0] == []


# -- thin sets, strings, coin ------------------------------------------------------------

def test_a_rule_that_holds_only_on_equal_speeds_is_reachable(tmp_path):
    p = spec_file(tmp_path, [
        rule("tie", "len(intruders) > 0 and ownship.speed_mps == intruders[0].speed_mps", "decelerate"),
        rule("other", "not (len(intruders) > 0 and ownship.speed_mps == intruders[0].speed_mps)"),
    ])
    assert findings(p)[0] == []
    tie = next(c for c in table(load_engine(p)).cells if c.rule_id == "tie")
    assert tie.witness["ownship"]["speed_mps"] == tie.witness["intruders"][0]["speed_mps"]


def test_string_predicates_are_explored(tmp_path):
    merge = "ownship.next_wpt_type == 'Merge'"
    clean = spec_file(tmp_path, [rule("merge", merge, "decelerate"), rule("else", f"not ({merge})")], name="clean")
    assert findings(clean)[0] == []
    p = spec_file(tmp_path, [
        rule("merge", merge, "decelerate"),
        rule("route_a", "ownship.route_id == 'A' and ownship.next_wpt_type != 'Route'", "accelerate"),
        rule("else", f"not ({merge}) and not (ownship.route_id == 'A' and ownship.next_wpt_type != 'Route')"),
    ])
    found, _ = findings(p)
    assert [f.kind for f in found] == ["overlap"]
    obs, native = decided_by_both(p, found[0].witness)
    assert (obs.ownship.next_wpt_type, obs.ownship.route_id) == ("Merge", "A")
    assert native.hits(obs) == ["merge", "route_a"]


def test_coin_is_antisymmetric_so_go_and_yield_cover_the_pair(tmp_path):
    go, give = "coin(ownship.id, intruders[0].id)", "coin(intruders[0].id, ownship.id)"
    p = spec_file(tmp_path, [rule("go", go, "accelerate"), rule("yield", give, "decelerate"),
                             rule("alone", "len(intruders) == 0")])
    assert findings(p)[0] == []
    bad = spec_file(tmp_path, [rule("go", go, "accelerate"), rule("fast_go", f"{go} and ownship.speed_mps > 30"),
                               rule("yield", give, "decelerate"), rule("alone", "len(intruders) == 0")], name="bad")
    found, _ = findings(bad)
    assert [f.kind for f in found] == ["overlap"]
    obs, native = decided_by_both(bad, found[0].witness)
    assert native.hits(obs) == ["go", "fast_go"]  # the witness's ids really win the seeded coin


# -- missing values ----------------------------------------------------------------------

@needs_3vl
def test_a_comparison_with_an_absent_intruder_is_missing(tmp_path):
    """`!=` and `not` on an absent intruder do not hold: an empty sky is a gap."""
    p = spec_file(tmp_path, [rule("not_300", "intruders[0].distance_m != 300"),
                             rule("at_300", "intruders[0].distance_m == 300", "decelerate"),
                             rule("behind", "not intruders[0].ahead and intruders[0].distance_m > 1e6")],
                  hit_policy="FIRST")
    gaps, native = findings(p, "gap")
    assert gaps and Observation.model_validate(gaps[0].witness).intruders == []
    assert native.hits(Observation.model_validate(gaps[0].witness)) == []


def test_a_null_time_to_collision_is_its_own_case(tmp_path):
    p = spec_file(tmp_path, [rule("soon", "any(i.time_to_collision_s < 20 for i in intruders)", "decelerate"),
                             rule("later", "all(i.time_to_collision_s >= 20 for i in intruders)")],
                  hit_policy="FIRST")
    gaps, native = findings(p, "gap")
    assert gaps
    obs = Observation.model_validate(gaps[0].witness)
    assert [i.time_to_collision_s for i in obs.intruders] == [None]
    soon = "any(known(i.time_to_collision_s) and i.time_to_collision_s < 20 for i in intruders)"
    fixed = spec_file(tmp_path, [rule("soon", soon, "decelerate"), rule("later", f"not {soon}")],
                      hit_policy="FIRST", name="fixed")
    assert findings(fixed)[0] == []


# -- FIRST, overrides, actions -----------------------------------------------------------

def test_masked_and_never_holding_rules_under_first(tmp_path):
    p = spec_file(tmp_path, [
        rule("slow", "ownship.speed_mps < 10", "accelerate"),
        rule("fast", "ownship.speed_mps >= 10", "decelerate"),
        rule("very_slow", "ownship.speed_mps < 5"),
        rule("impossible", "ownship.speed_mps < 0"),
    ], hit_policy="FIRST", actions=list(ACTIONS))
    found, native = findings(p)
    assert [(f.kind, f.message) for f in found] == [
        ("masked", "rule 'very_slow' never decides: masked by ['slow'] under FIRST"),
        ("never-holds", "rule 'impossible' never holds: its condition is unsatisfiable"),
        ("unreachable-action", "no observation gets action 'hold'"),
    ]
    obs = Observation.model_validate(found[0].witness)
    assert native.hits(obs) == ["slow", "very_slow"] and native.decide(obs).rule_id == "slow"
    assert "ownship.speed_mps < 5" in found[0].predicates


def test_overrides_that_never_fire_and_unreachable_actions(tmp_path):
    p = spec_file(tmp_path, [rule("slow", "ownship.speed_mps < 10", "accelerate"),
                             rule("fast", "ownship.speed_mps >= 10", "accelerate")], hit_policy="FIRST",
                  overrides=[rule("limit", "action == 'accelerate' and ownship.speed_mps >= ownship.max_speed_mps"),
                             rule("also_limit", "action == 'accelerate' and ownship.speed_mps > ownship.max_speed_mps"),
                             rule("brake", "action == 'decelerate'", "decelerate")], actions=list(ACTIONS))
    found, _ = findings(p)
    assert [(f.kind, f.message) for f in found] == [
        ("override-never-fires", "override 'also_limit' never fires on any selected action"),  # speed <= max
        ("override-never-fires", "override 'brake' never fires on any selected action"),
        ("unreachable-action", "no observation gets action 'decelerate'"),
    ]


def test_an_override_masked_by_an_earlier_one(tmp_path):
    p = spec_file(tmp_path, [rule("go", "true", "accelerate")], hit_policy="FIRST",
                  overrides=[rule("limit", "action == 'accelerate' and ownship.speed_mps >= 30"),
                             rule("hard_limit", "action == 'accelerate' and ownship.speed_mps >= 35",
                                  "decelerate")])
    found, native = findings(p, "override-masked")
    assert [f.message for f in found] == ["override 'hard_limit' never fires: masked by ['limit']"]
    assert native.decide(Observation.model_validate(found[0].witness)).override_id == "limit"


def test_shipped_spec_is_proved_within_the_target(default_spec):
    start = time.monotonic()
    report = check(load_engine(default_spec))
    assert report.findings == [] and report.exit_code == 0
    assert time.monotonic() - start < 5


# -- bounds and exit codes ---------------------------------------------------------------

def test_nonlinear_spec_with_a_tiny_timeout_is_not_proved(tmp_path):
    p = spec_file(tmp_path, [
        rule("a", "ownship.speed_mps * ownship.speed_mps > ownship.desired_speed_mps * intruders[0].speed_mps + 3"),
        rule("b", "not (ownship.speed_mps * ownship.speed_mps > ownship.desired_speed_mps * intruders[0].speed_mps + 3)"),
    ])
    r = runner.invoke(app, ["rules", "check", str(p), "--timeout", "0.001"])
    assert r.exit_code == 3, r.output
    assert "unknown:" in r.output and "not proved" in r.output and "ok" not in r.output


def test_twenty_independent_comparisons_stay_within_the_timeout(tmp_path):
    """Issue 10: about 2^20 cells. `check` needs no cells and answers at once; `table` stops at
    its time-out, says it is not proved (exit 3) and writes nothing."""
    fields = [f"ownship.{f}" for f in ["lat", "lon", "alt_m", "heading_deg", "dist_to_next_wpt_m", "desired_speed_mps",
                                        "sensing_range_m", "accel_mps2", "speed_mps", "min_speed_mps"]]
    # 20 hyperplanes in general position over 10 fields: a million cells
    fields = fields + [f"{a} - {k + 2} * {b}" for k, (a, b) in enumerate(zip(fields, fields[1:] + fields[:1]))]
    params = {f"t{k}": {"value": 1 + k, "unit": "1"} for k in range(20)}
    features = {f"f{k}": f"{f} > t{k}" for k, f in enumerate(fields)}
    rules = [rule(f"r{k}", f"f{k}") for k in range(20)] + [rule("none", " and ".join(f"not f{k}" for k in range(20)))]
    p = spec_file(tmp_path, rules, hit_policy="FIRST", features=features, parameters=params)
    start = time.monotonic()
    r = runner.invoke(app, ["rules", "check", str(p), "--timeout", "10"])
    assert r.exit_code in (0, 1) and time.monotonic() - start < 10, r.output
    out = tmp_path / "t.csv"
    start = time.monotonic()
    r = runner.invoke(app, ["rules", "table", str(p), "--timeout", "3", "-o", str(out)])
    assert r.exit_code == 3 and "not proved" in r.output and not out.exists()
    assert time.monotonic() - start < 6


def test_an_engine_that_disagrees_is_an_internal_error(tmp_path, monkeypatch):
    p = spec_file(tmp_path, [rule("slow", "ownship.speed_mps < 10"), rule("fast", "ownship.speed_mps >= 10")],
                  hit_policy="FIRST", overrides=[rule("never", "ownship.speed_mps < 0")])
    from toolkit.rules.engine import Engine
    monkeypatch.setattr(Engine, "hits", lambda self, obs: ["fast"])
    with pytest.raises(EncodingMismatch, match="rule hits"):
        table(load_engine(p))
    r = runner.invoke(app, ["rules", "table", str(p)])
    assert r.exit_code == 70 and "internal error" in r.output


def test_the_encoding_evaluates_observations_as_the_engine_does(default_spec):
    """The encoding as an evaluator (its entry in the cross-evaluator property test): on random
    observations around the shipped spec's thresholds, a rule's condition is true exactly where
    the engine says it holds."""
    import random

    from toolkit.rules.codegen import coin_value
    from toolkit.rules.smt import truths

    engine = load_engine(default_spec)
    rng = random.Random(1)
    for _ in range(60):
        obs = engine.compiled.examples[rng.randrange(len(engine.compiled.examples))][1].model_dump()
        obs["ownship"]["dist_to_next_wpt_m"] = rng.choice([100.0, 400.0, 401.0, 2000.0])
        obs["ownship"]["speed_mps"] = rng.choice([25.0, 30.0, 42.0])
        obs["intruders"] = obs["intruders"][:rng.randint(0, 2)]
        for k, i in enumerate(obs["intruders"]):
            i["id"], i["speed_mps"] = f"B{k}{rng.randint(0, 9)}", rng.choice([25.0, 30.0])
            i["distance_m"] = 100.0 + 200 * k + rng.choice([0.0, 50.0, 300.0])
            i["ahead"], i["time_to_collision_s"] = rng.random() < 0.5, rng.choice([None, 12.0])
        o = Observation.model_validate(obs)
        values = truths(engine.compiled, o, engine.seed, coin_value)
        assert [rid for rid, v in values.items() if v is True] == engine.hits(o), obs


def test_two_observations_in_one_query(default_spec):
    """Two Domains (prefixed variables, shared string codes) encode two observations at once, as
    a determinability proof needs: here, two that differ only in the ownship's distance to the
    waypoint yet get different actions exist, and none exist when that distance is equal too
    and every other field the rules read is equal."""
    import z3

    from toolkit.rules.smt import Domain, decision

    engine = load_engine(default_spec)
    codes: dict = {}
    coin = z3.Function("coin", z3.IntSort(), z3.IntSort(), z3.BoolSort())
    pairs: set = set()
    one, two = Domain("a.", codes), Domain("b.", codes)
    d1, d2 = decision(engine.compiled, one, coin, pairs), decision(engine.compiled, two, coin, pairs)
    assert set(map(str, one.vars.values())).isdisjoint(map(str, two.vars.values()))
    same = [one.count == two.count] + [one.vars[k] == two.vars[k] for k in one.vars]
    same += [one.nulls[k] == two.nulls[k] for k in one.nulls]
    s = z3.Solver()
    s.add(*one.constraints, *two.constraints, d1.decided, d2.decided, d1.action != d2.action)
    s.push()
    s.add(*[c for (k, c) in zip(one.vars, same[1:]) if k != (None, "dist_to_next_wpt_m")], same[0])
    assert s.check() == z3.sat
    s.pop()
    s.add(*same)
    assert s.check() == z3.unsat
