"""The durable_rules backend: a real ruleset that fires, and agrees with the native engine.

Random observations concentrate on the spec's thresholds (distances around 150/400 m,
speeds around the desired speed and one action away from the speed limits, equal speeds
for the coin rules, null times to collision), for the shipped spec and for a second,
UNIQUE-policy spec written here that exercises what the shipped one does not (known(),
all(), division/min/abs precomputed in Python, `!=` with missing values, string and
chained comparisons, an override that reads the selected action inside arithmetic).
"""

from __future__ import annotations

import gc
import math
import sys
import textwrap
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("durable", reason="durable-rules builds on Python 3.11-3.12 only")

from toolkit.rules import Engine, EngineError, load_engine  # noqa: E402
from toolkit.rules.durable import DurableEngine, DurableUnavailable  # noqa: E402
from toolkit.spec.observation import Observation  # noqa: E402
from toolkit.spec.rules import load_rulespec  # noqa: E402

DT = 5.0  # decision_interval_s of both specs
SETTINGS = settings(max_examples=400, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ---- observations near the thresholds ------------------------------------------------------
def _around(*centres: float, lo: float = 0.0, hi: float = 2000.0):
    """Exactly at a centre, a hair either side, within a few units, or anywhere in [lo, hi]."""
    c = st.sampled_from(centres)
    return st.one_of(
        c,
        st.builds(lambda x, d: x + d, c, st.sampled_from([-1e-9, 1e-9, -1e-6, 1e-6])),
        st.builds(math.nextafter, c, st.sampled_from([-math.inf, math.inf])),
        st.builds(lambda x, d: x + d, c, st.floats(-5, 5)),
        st.floats(lo, hi),
    ).map(lambda v: max(v, lo))


@st.composite
def observations(draw, max_intruders: int = 2) -> Observation:
    max_speed = draw(st.sampled_from([44.88, 30.12, 25.0]))
    min_speed = draw(st.sampled_from([0.0, 5.0]))
    accel = draw(st.sampled_from([1.71, 1.02, 2.5]))
    desired = draw(st.sampled_from([33.44, 25.0, 20.0]))
    speed = draw(st.one_of(
        _around(max_speed - accel * DT, min_speed + accel * DT, desired, lo=0.0, hi=50.0),
        st.sampled_from([max_speed, min_speed, desired])))
    own = {"id": draw(st.sampled_from(["A01", "A02", "E05"])), "type": "Google Wing Hummingbird",
           "config": draw(st.sampled_from("XY")), "lat": 33.15, "lon": -96.82, "alt_m": 121.92,
           "heading_deg": 20.0, "speed_mps": speed, "min_speed_mps": min_speed, "max_speed_mps": max_speed,
           "accel_mps2": accel, "desired_speed_mps": desired, "route_id": "R1", "next_wpt_id": "WP4",
           "next_wpt_type": "Intersection", "dist_to_next_wpt_m": draw(_around(400.0, 150.0)),
           "sensing_range_m": 1000.0, "last_action": draw(st.sampled_from(["hold", "accelerate"])),
           "had_nmac": draw(st.booleans())}
    intruders = []
    for k in range(draw(st.integers(0, max_intruders))):
        intruders.append({
            "id": draw(st.sampled_from(["B01", "C02", "D03", "A01"])) + str(k), "type": "Amazon Prime Air - MK30",
            "config": draw(st.sampled_from("XY")), "lat": 33.151, "lon": -96.82, "alt_m": 121.92,
            "heading_deg": 20.0,
            "speed_mps": draw(st.one_of(st.just(speed), _around(speed, 25.0, lo=0.0, hi=50.0))),
            "route_id": draw(st.sampled_from(["R1", "R2"])), "next_wpt_id": "WP4", "next_wpt_type": "Merge",
            "dist_to_next_wpt_m": draw(st.floats(0, 3000)), "last_action": "hold",
            "distance_m": draw(_around(150.0, 400.0)),
            "time_to_collision_s": draw(st.one_of(st.none(), _around(20.0, 5.0, hi=300.0))),
            "same_route": draw(st.booleans()), "ahead": draw(st.booleans())})
    intruders.sort(key=lambda i: i["distance_m"])
    return Observation.model_validate({"ownship": own, "intruders": intruders})


def random_observations(n: int, seed: int = 0) -> list[Observation]:
    """The same threshold-heavy distribution without hypothesis, for the bulk tests."""
    import random
    rng = random.Random(seed)

    def around(*centres, lo=0.0, hi=2000.0):
        c = rng.choice(centres)
        v = rng.choice([c, c + rng.choice([-1e-9, 1e-9]), math.nextafter(c, rng.choice([-math.inf, math.inf])),
                        c + rng.uniform(-5, 5), rng.uniform(lo, hi)])
        return max(v, lo)

    out = []
    for _ in range(n):
        max_speed, min_speed = rng.choice([44.88, 30.12, 25.0]), rng.choice([0.0, 5.0])
        accel, desired = rng.choice([1.71, 1.02, 2.5]), rng.choice([33.44, 25.0, 20.0])
        speed = around(max_speed - accel * DT, min_speed + accel * DT, desired, max_speed, hi=50.0)
        own = {"id": rng.choice(["A01", "A02", "E05"]), "type": "t", "config": rng.choice("XY"), "lat": 33.15,
               "lon": -96.82, "alt_m": 121.92, "heading_deg": 20.0, "speed_mps": speed,
               "min_speed_mps": min_speed, "max_speed_mps": max_speed, "accel_mps2": accel,
               "desired_speed_mps": desired, "route_id": "R1", "next_wpt_id": "WP4", "next_wpt_type": "Merge",
               "dist_to_next_wpt_m": around(400.0, 150.0), "sensing_range_m": 1000.0, "last_action": "hold",
               "had_nmac": rng.random() < 0.5}
        intruders = [{"id": rng.choice(["B01", "C02", "A01"]) + str(k), "type": "t", "config": rng.choice("XY"),
                      "lat": 33.151, "lon": -96.82, "alt_m": 121.92, "heading_deg": 20.0,
                      "speed_mps": speed if rng.random() < 0.4 else around(speed, 25.0, hi=50.0),
                      "route_id": rng.choice(["R1", "R2"]), "next_wpt_id": "WP4", "next_wpt_type": "Merge",
                      "dist_to_next_wpt_m": rng.uniform(0, 3000), "last_action": "hold",
                      "distance_m": around(150.0, 400.0),
                      "time_to_collision_s": None if rng.random() < 0.3 else around(20.0, 5.0, hi=300.0),
                      "same_route": rng.random() < 0.5, "ahead": rng.random() < 0.5}
                     for k in range(rng.randint(0, 2))]
        intruders.sort(key=lambda i: i["distance_m"])
        out.append(Observation.model_validate({"ownship": own, "intruders": intruders}))
    return out


# ---- a second spec: UNIQUE, with a time-to-collision feature -------------------------------
TTC_SPEC = textwrap.dedent("""\
    name: ttc unique
    hit_policy: UNIQUE
    parameters:
      ttc_threshold_s: {value: 20, unit: s}
      safe_distance_m: {value: 400, unit: m}
      decision_interval_s: {value: 5, unit: s}
      band_mps: {value: 0.5, unit: m/s}
    features:
      # not (ttc >= threshold) is true for a null ttc: known() keeps those out
      imminent: any(known(i.time_to_collision_s) and not (i.time_to_collision_s >= ttc_threshold_s)
                    for i in intruders)
      closing_fast: any(i.distance_m / max(i.time_to_collision_s, 1) > ownship.speed_mps
                        for i in intruders if known(i.time_to_collision_s))
      all_clear: all(i.distance_m > safe_distance_m or not i.ahead for i in intruders)
      slack: ownship.speed_mps - ownship.desired_speed_mps
      lead_gap: (intruders[0].distance_m - safe_distance_m) if len(intruders) > 0 else 1000
      crawling: ownship.speed_mps < ownship.min_speed_mps + 1
    rules:
      - {id: brake, when: imminent and not crawling and (closing_fast or not all_clear), then: decelerate}
      - {id: brake_soft, when: imminent and not crawling and not closing_fast and all_clear, then: decelerate}
      - {id: hold_slow, when: imminent and crawling, then: hold}
      - {id: cruise, when: not imminent and abs(slack) <= band_mps, then: hold}
      - {id: speed_up, when: not imminent and slack < -band_mps, then: accelerate}
      - {id: slow_down, when: not imminent and not (slack <= band_mps), then: decelerate}
    overrides:
      - id: too_fast
        when: (1 if action == 'accelerate' else -1) * ownship.accel_mps2 * decision_interval_s / 2
              + ownship.speed_mps > ownship.max_speed_mps
        then: hold
      - id: wary
        when: action != 'hold' and ownship.config == 'Y' and 0 < lead_gap < 100
              and (ownship.had_nmac == all_clear)
        then: hold
      - id: odd
        when: action == 'decelerate' and ownship.had_nmac and intruders[1].time_to_collision_s != 20
              and intruders[0].route_id != ownship.route_id
        then: hold
    """)


@pytest.fixture(scope="module")
def shipped(request):
    path = request.config.rootpath / "rulespecs" / "deconfliction.yaml"
    native = load_engine(path)
    durable = load_engine(path, engine="durable")
    yield native, durable
    durable.close()


@pytest.fixture(scope="module")
def ttc(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "ttc.yaml"
    path.write_text(TTC_SPEC)
    native, durable = load_engine(path), load_engine(path, engine="durable")
    yield native, durable
    durable.close()


def _outcome(engine, obs):
    try:
        return engine.decide(obs)
    except EngineError as exc:
        return type(exc)


# ---- agreement ------------------------------------------------------------------------------
def test_shipped_examples_agree(shipped):
    native, durable = shipped
    assert durable.backend == "durable" and durable.rule_ids == native.rule_ids
    assert durable.parameters == native.parameters
    for example, obs in native.compiled.examples:
        n, d = native.decide(obs), durable.decide(obs)
        assert d == n, example.name
        assert d.action == example.expect and example.rule in (d.rule_id, d.override_id)
        assert durable.hits(obs) == native.hits(obs)


@SETTINGS
@given(obs=observations())
def test_shipped_random_agree(shipped, obs):
    native, durable = shipped
    assert durable.decide(obs) == native.decide(obs)
    assert durable.hits(obs) == native.hits(obs)


@SETTINGS
@given(obs=observations())
def test_unique_ttc_spec_agrees(ttc, obs):
    native, durable = ttc
    assert _outcome(durable, obs) == _outcome(native, obs)
    assert durable.hits(obs) == native.hits(obs)


def test_unique_spec_exercises_every_rule_and_override(ttc):
    """The random agreement above means something only if the second spec's rules all fire."""
    native, durable = ttc
    seen = set()
    for obs in random_observations(2000, seed=1):
        d = _outcome(durable, obs)
        assert d == _outcome(native, obs)
        if isinstance(d, type):
            seen.add("error")
        else:
            seen.update({d.rule_id, d.override_id})
    assert set(native.rule_ids) <= seen and {"too_fast", "wary", "odd"} <= seen
    # division, min and abs are computed in Python; comparisons and structure in durable
    assert any("max(" in t for t in durable.precomputed) and any("abs(" in t for t in durable.precomputed)
    assert any("action" in t for t in durable.precomputed)


def test_batch_agrees(shipped):
    native, durable = shipped
    batch = random_observations(300, seed=2)
    assert durable.decide_batch(batch) == native.decide_batch(batch) == [native.decide(o) for o in batch]


def test_seeds_change_the_coin_like_native(request):
    path = request.config.rootpath / "rulespecs" / "deconfliction.yaml"
    compiled = load_rulespec(path)
    obs = Observation.model_validate({
        "ownship": {**compiled.spec.examples.defaults["ownship"], "dist_to_next_wpt_m": 100.0},
        # the tie-break's pair: inside the collision distance, on another route, at equal speeds
        "intruders": [{**compiled.spec.examples.defaults["intruder"], "distance_m": 100.0, "speed_mps": 30.0,
                       "same_route": False, "route_id": "R2"}]})
    got = set()
    for seed in range(8):
        with DurableEngine(compiled, seed) as d:
            assert d.decide(obs) == Engine(compiled, seed).decide(obs)
            got.add(d.decide(obs).rule_id)
    assert got == {"near_collision_tie_go", "near_collision_tie_yield"}


# ---- missing values -------------------------------------------------------------------------
NAN_SPEC = textwrap.dedent("""\
    name: nan semantics
    rules:
      - id: a
        when: not (intruders[0].distance_m < 100) and not (intruders[1].time_to_collision_s >= 5)
        then: hold
      - id: b
        when: intruders[1].distance_m != 7 and not known(intruders[0].time_to_collision_s)
        then: accelerate
      - id: c
        when: intruders[0].distance_m < 100 or intruders[0].distance_m >= 100
        then: decelerate
      - {id: d, when: 'true', then: hold}
    """)


def test_missing_values_follow_three_valued_logic(tmp_path, shipped):
    path = tmp_path / "nan.yaml"
    path.write_text(NAN_SPEC)
    native, durable = load_engine(path), load_engine(path, engine="durable")
    base = shipped[0].compiled.spec.examples.defaults
    own, intr = base["ownship"], base["intruder"]
    cases = [[], [{**intr, "distance_m": 50.0}], [{**intr, "distance_m": 150.0, "time_to_collision_s": None}],
             [{**intr, "distance_m": 150.0}, {**intr, "distance_m": 160.0, "time_to_collision_s": None}],
             [{**intr, "distance_m": 150.0}, {**intr, "distance_m": 160.0, "time_to_collision_s": 5.0}]]
    for intruders in cases:
        obs = Observation.model_validate({"ownship": own, "intruders": intruders})
        assert durable.hits(obs) == native.hits(obs), intruders
        assert durable.decide(obs) == native.decide(obs), intruders
    # no intruders: `not (x < 100)` and `x != 7` with x missing are missing (three-valued logic)
    assert native.hits(Observation.model_validate({"ownship": own})) == ["d"]
    # the Observation schema refuses NaN and inf; the engines must still agree on one built without checks
    with pytest.raises(ValueError, match="finite"):
        Observation.model_validate({"ownship": {**own, "speed_mps": float("nan")}})
    checked = Observation.model_validate({"ownship": own})

    def unchecked(**fields) -> Observation:
        return Observation.model_construct(ownship=checked.ownship.model_copy(update=fields), intruders=[])

    nan_own = unchecked(speed_mps=float("nan"))
    assert _outcome(shipped[1], nan_own) == _outcome(shipped[0], nan_own) == EngineError  # a gap in both
    nan_desired = unchecked(desired_speed_mps=float("nan"), dist_to_next_wpt_m=100.0)
    assert shipped[1].decide(nan_desired) == shipped[0].decide(nan_desired)
    with pytest.raises(ValueError, match="infinite"):
        shipped[1].decide(unchecked(speed_mps=math.inf))
    durable.close()


# ---- durable_rules pitfalls, wrapped -------------------------------------------------------
def test_one_pri_per_rule_and_a_second_stage(shipped):
    _, durable = shipped
    rules = durable.definition
    assert [rules[f"r{k}"]["pri"] for k in range(len(durable.rule_ids))] == list(range(1, 12))
    assert rules["r0"]["all"][0]["m"]["$and"][0] == {"_stage": 1}
    assert rules["o0"]["all"][0]["m"]["$and"][0] == {"_stage": 2} and rules["o_none"]["pri"] == 2
    # the parameters are constants of the durable ruleset, so --set reaches durable itself
    near = durable.rule_ids.index("near_clear")
    assert '{"$lte": {"ownship_dist_to_next_wpt_m": 400.0}}' in _dump(rules[f"r{near}"])
    # durable's JSON has no max/min: the speed limit's comparisons of next_speed(action), one per
    # action and bound, are computed in Python like the coin
    assert durable.precomputed[0] == "coin(ownship.id, intruders[0].id)"
    assert len(durable.precomputed) == 7 and all("max(" in p or "min(" in p for p in durable.precomputed[1:])


def test_parameters_overrides_reach_the_ruleset(request):
    path = request.config.rootpath / "rulespecs" / "deconfliction.yaml"
    with load_engine(path, {"safe_distance_m": 800}, engine="durable") as d:
        near = d.rule_ids.index("near_clear")
        assert '{"$lte": {"ownship_dist_to_next_wpt_m": 800.0}}' in _dump(d.definition[f"r{near}"])
        # an intruder ahead at 300 m; 700 m out, the ownship is near only with the wider safe distance
        obs = next(o for ex, o in load_engine(path).compiled.examples if ex.rule == "far_threat_ahead")
        obs.ownship.dist_to_next_wpt_m = 700.0
        assert d.decide(obs) == load_engine(path, {"safe_distance_m": 800}).decide(obs)


def test_numbers_durable_cannot_parse_are_encoded_exactly(request, shipped):
    """durable's parser rejects `1e-09` and reads `1e+20`-sized digits as int64: tiny and
    huge values (in events and in the ruleset's constants) must still compare exactly."""
    from toolkit.rules.durable import _number
    for v in (1e-9, 5e-324, -2.5e-7, 1e16, 1.2345678901234567e22, 123.456, -0.0):
        assert float(_number(v)) == v and "e" not in _number(v) and "." in _number(v)
    native, durable = shipped
    own, intr = (native.compiled.spec.examples.defaults[k] for k in ("ownship", "intruder"))
    for speed, dist in ((1e-9, 1e-9), (3e-300, 1e17), (30.0, 2.5e-8)):
        obs = Observation.model_validate({"ownship": {**own, "speed_mps": speed, "dist_to_next_wpt_m": dist},
                                          "intruders": [{**intr, "distance_m": dist, "speed_mps": speed}]})
        assert durable.decide(obs) == native.decide(obs) and durable.hits(obs) == native.hits(obs)
    path = request.config.rootpath / "rulespecs" / "deconfliction.yaml"
    sets = {"collision_distance_m": 1e-7, "safe_distance_m": 2.5e-5}
    with load_engine(path, sets, engine="durable") as tiny:
        native = load_engine(path, sets)
        for d in (1e-8, 1e-7, 2e-7, 2.5e-5, 3e-5):
            obs = Observation.model_validate({"ownship": {**own, "dist_to_next_wpt_m": d},
                                              "intruders": [{**intr, "distance_m": d}]})
            assert tiny.decide(obs) == native.decide(obs) and tiny.hits(obs) == native.hits(obs)


def test_many_decisions_one_session(shipped):
    """3000+ decisions (more than durable's 1024 live sessions) without growth or crash."""
    native, durable = shipped
    batch = random_observations(50, seed=3)
    expected = native.decide_batch(batch)
    for _ in range(70):
        assert durable.decide_batch(batch) == expected
    assert durable._host.get_state(durable.ruleset_name, "0") == {"sid": "0", "id": "sid-0", "$s": 1}
    assert durable._host.get_facts(durable.ruleset_name, "0") == []
    assert not durable._selected and not durable._overridden and not durable._hits


def test_two_engines_of_one_spec_in_one_process(request):
    path = request.config.rootpath / "rulespecs" / "deconfliction.yaml"
    compiled = load_rulespec(path)
    native = Engine(compiled)
    a, b = DurableEngine(compiled), DurableEngine(load_rulespec(path))
    assert a.ruleset_name != b.ruleset_name
    for obs in random_observations(100, seed=4):
        assert a.decide(obs) == b.decide(obs) == native.decide(obs)
    a.close()
    with pytest.raises(RuntimeError, match="closed"):
        a.decide(compiled.examples[0][1])
    assert b.decide(compiled.examples[0][1]) == native.decide(compiled.examples[0][1])
    del b
    gc.collect()  # collected engines free their C rulesets
    for _ in range(30):  # and new ones keep coming without name clashes
        with DurableEngine(compiled) as d:
            assert d.decide(compiled.examples[1][1]) == native.decide(compiled.examples[1][1])


def test_actions_left_to_another_dispatcher_or_failing_are_recovered(shipped):
    """durable's `post` returns None when its timer threads took the actions, and stores an
    action's exception in the session state: neither loses or garbles a decision."""
    import durable.engine as de
    native, durable = shipped
    cases = [obs for _, obs in native.compiled.examples]
    run_actions = durable._ruleset.do_actions
    try:
        durable._ruleset.do_actions = lambda state, complete: complete(None, None)
        assert [durable.decide(o) for o in cases] == [native.decide(o) for o in cases]
    finally:
        durable._ruleset.do_actions = run_actions
    first = native.decide(cases[0]).rule_id
    name = f"r{native.rule_ids.index(first)}"
    action = durable._ruleset._actions[name]

    def boom(c):
        raise ValueError("boom")
    try:
        durable._ruleset._actions[name] = de.Promise(boom)
        with pytest.raises(RuntimeError, match="boom"):
            durable.decide(cases[0])
    finally:
        durable._ruleset._actions[name] = action
    assert [durable.decide(o) for o in cases] == [native.decide(o) for o in cases]
    assert "exception" not in durable._host.get_state(durable.ruleset_name, "0")


BIG_SPEC = textwrap.dedent("""\
    name: many alternatives
    parameters: {s: {value: 400, unit: m}}
    features:
      a: any(i.distance_m <= s and i.ahead and i.same_route for i in intruders)
      b: any(i.distance_m <= s + 10 and i.ahead and not i.same_route for i in intruders)
      c: any(i.speed_mps <= 10 and i.ahead and i.same_route for i in intruders)
      d: any(i.dist_to_next_wpt_m <= s and not i.ahead and i.same_route for i in intruders)
    rules:
      - {id: r1, when: not a and not b and not c and not d, then: hold}
      - {id: r2, when: 'true', then: accelerate}
    """)


def test_conditions_with_many_alternatives_stay_fast(tmp_path):
    """`not a and not b and not c and not d` has 65,536 alternatives in DNF, which takes
    durable_rules seconds per event; such sub-conditions are computed natively instead."""
    path = tmp_path / "big.yaml"
    path.write_text(BIG_SPEC)
    native = load_engine(path)
    with load_engine(path, engine="durable") as durable:
        assert len(durable.precomputed) == 3 and all(t.startswith("not any(") for t in durable.precomputed)
        batch = random_observations(300, seed=5)
        t = time.perf_counter()
        assert durable.decide_batch(batch) == native.decide_batch(batch)
        assert time.perf_counter() - t < 10
        assert {d.rule_id for d in native.decide_batch(batch)} == {"r1", "r2"}


def test_a_gap_is_an_engine_error(tmp_path, shipped):
    path = tmp_path / "gap.yaml"
    path.write_text("name: gap\nrules:\n  - {id: only, when: len(intruders) > 0, then: hold}\n")
    obs = Observation.model_validate({"ownship": shipped[0].compiled.spec.examples.defaults["ownship"]})
    with load_engine(path, engine="durable") as d:
        with pytest.raises(EngineError, match="no rule fires"):
            d.decide(obs)
        with pytest.raises(EngineError, match="no rule fires"):
            load_engine(path).decide(obs)


def test_missing_durable_is_a_clear_error(monkeypatch, shipped):
    import toolkit.rules.durable as mod
    monkeypatch.setattr(mod, "_MODULES", {})
    monkeypatch.setitem(sys.modules, "durable", None)
    with pytest.raises(DurableUnavailable, match="Python 3.11-3.12"):
        DurableEngine(shipped[0].compiled)


def _dump(obj) -> str:
    import json
    return json.dumps(obj)
