"""Every feasible cell of the shipped spec's predicate space, against an independent reference.

The analysis enumerates the cells with z3 (each a satisfiable assignment of the atomic
predicates, proven to cover the observation domain) and gives a witness observation for each;
here a hand-written Appendix A policy (written from the paper, not from the YAML) must agree
with both engines on every witness, and the committed golden table must not drift.
"""

import csv
import io
from pathlib import Path

import pytest
import yaml

from toolkit.rules import load_engine
from toolkit.rules.analysis import check, table, table_rows
from toolkit.rules.codegen import coin_value
from toolkit.spec.observation import Observation

GOLDEN = Path(__file__).parent / "golden" / "deconfliction_table.csv"
SPEC = Path(__file__).resolve().parents[2] / "rulespecs" / "deconfliction.yaml"
# the thresholds are the spec's values; the logic below is written from Appendix A
PARAMETERS = load_engine(SPEC).parameters
SAFE, COLLISION, DT = (PARAMETERS[k] for k in ("safe_distance_m", "collision_distance_m", "decision_interval_s"))


def reference(obs: Observation, seed: int = 0) -> tuple[str, str]:
    """Appendix A as the shipped spec states it: (action before override, rule id).

    Far from the waypoint (d_wp > d_safe): no intruder within d_safe, accelerate below the
    desired speed, else hold; an intruder within d_safe ahead, decelerate; only behind,
    accelerate. Near it, in the appendix's order: an intruder ahead within d_safe on the same
    route, decelerate; one on another route, decelerate, except the tie-break's partner inside
    the collision distance; the tie-break pair (the closest intruder, on another route, within
    the collision distance): the faster accelerates, the slower decelerates, equal speeds
    draw the pair's coin; no intruder ahead within d_safe, accelerate."""
    o, intr = obs.ownship, obs.intruders
    threats = [i for i in intr if i.distance_m <= SAFE]
    ahead = [i for i in threats if i.ahead]
    if o.dist_to_next_wpt_m > SAFE:
        if not threats:
            return ("accelerate", "far_clear_slow") if o.speed_mps < o.desired_speed_mps else ("hold", "far_clear_cruise")
        if ahead:
            return "decelerate", "far_threat_ahead"
        return "accelerate", "far_threat_behind"
    pair = intr[0] if intr and intr[0].distance_m <= COLLISION and not intr[0].same_route else None
    if any(i.same_route for i in ahead):
        return "decelerate", "near_threat_ahead_same_route"
    if any(not (pair is not None and i.distance_m <= COLLISION) for i in ahead):  # all on other routes here
        return "decelerate", "near_threat_ahead_other_route"
    if pair is not None:
        if o.speed_mps > pair.speed_mps:
            return "accelerate", "near_collision_faster"
        if o.speed_mps < pair.speed_mps:
            return "decelerate", "near_collision_slower"
        if coin_value(seed, o.id, pair.id):
            return "accelerate", "near_collision_tie_go"
        return "decelerate", "near_collision_tie_yield"
    assert not ahead  # every intruder ahead within d_safe was taken above
    return "accelerate", "near_clear"


def with_limit(obs: Observation, action: str) -> str:
    """Appendix A's speed constraint: an action that would leave [v_min, v_max] within one
    decision interval becomes hold."""
    o = obs.ownship
    if action == "accelerate" and o.speed_mps + o.accel_mps2 * DT > o.max_speed_mps:
        return "hold"
    if action == "decelerate" and o.speed_mps - o.accel_mps2 * DT < o.min_speed_mps:
        return "hold"
    return action


@pytest.fixture(scope="module")
def shipped():
    engine = load_engine(SPEC)
    return engine, table(engine), SPEC


def test_spec_is_complete_and_every_rule_reachable(shipped):
    engine, result, _ = shipped
    assert check(engine).findings == []
    assert {c.rule_id for c in result.cells} == set(engine.rule_ids)
    assert {c.override_id for c in result.cells} == {None, "speed_limit"}
    assert len({c.truth for c in result.cells}) == len(result.cells) == 1744   # Appendix A order with the joint tie-break (issue 14)


def test_every_cell_fires_the_expected_rule_in_both_engines(shipped):
    engine, result, path = shipped
    durable = load_engine(path, engine="durable")
    witnesses = [Observation.model_validate(c.witness) for c in result.cells]
    batch = engine.decide_batch(witnesses)
    for cell, obs, b in zip(result.cells, witnesses, batch):
        selected, rule = reference(obs)
        d = engine.decide(obs)
        assert (d.selected, d.rule_id) == (selected, rule) == (cell.selected, cell.rule_id), cell.witness
        assert d.action == with_limit(obs, selected) == cell.action
        assert b == d
        assert durable.decide(obs) == d, cell.witness
    assert durable.decide_batch(witnesses) == batch


def test_override_holds_at_the_speed_limits(shipped):
    engine, result, _ = shipped
    limited = [c for c in result.cells if c.override_id == "speed_limit"]
    assert {c.selected for c in limited} == {"accelerate", "decelerate"}
    for c in limited:
        o = c.witness["ownship"]
        step = o["accel_mps2"] * DT
        assert c.action == "hold"
        assert (o["speed_mps"] + step > o["max_speed_mps"]) if c.selected == "accelerate" else \
            (o["speed_mps"] - step < o["min_speed_mps"])


def test_cells_with_an_absent_intruder_leave_its_predicates_missing(shipped):
    """No intruder: `intruders[0].distance_m <= ...` and the coin are missing (neither true nor
    false), so no cell splits on them (the sampling closure had 16 such cells, 896 in all)."""
    engine, result, _ = shipped
    k = [a.text for a in result.atoms].index("coin(ownship.id, intruders[0].id)")
    alone = [c for c in result.cells if not c.witness["intruders"]]
    assert alone and all(c.truth[k] is None for c in alone)
    assert all(c.truth[k] is not None for c in result.cells if c.witness["intruders"])


def test_golden_decision_table(shipped):
    engine, result, _ = shipped
    header, rows = table_rows(result)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    assert GOLDEN.read_text() == buf.getvalue(), "regenerate with: toolkit rules table rulespecs/deconfliction.yaml " \
        "--format csv -o tests/rules/golden/deconfliction_table.csv (and review the diff)"


SECOND = """
name: ttc_unique
description: a UNIQUE table with a time-to-collision feature, written by the tests
hit_policy: UNIQUE
parameters:
  ttc_short_s: {value: 20, unit: s}
  margin_mps: {value: 2, unit: m/s}
features:
  closing_soon: any(known(i.time_to_collision_s) and i.time_to_collision_s < ttc_short_s for i in intruders)
  slow: ownship.speed_mps + margin_mps < ownship.desired_speed_mps
rules:
  - {id: brake, when: closing_soon, then: decelerate}
  - {id: speed_up, when: not closing_soon and slow, then: accelerate}
  - {id: keep, when: not closing_soon and not slow, then: hold}
"""


def test_second_spec_unique_with_ttc(tmp_path):
    p = tmp_path / "ttc.yaml"
    p.write_text(SECOND)
    native, durable = load_engine(p), load_engine(p, engine="durable")
    result = table(native)
    assert check(native).findings == []
    assert {c.rule_id for c in result.cells} == {"brake", "speed_up", "keep"}
    for cell in result.cells:
        obs = Observation.model_validate(cell.witness)
        ttcs = [i.time_to_collision_s for i in obs.intruders if i.time_to_collision_s is not None]
        expect = "decelerate" if any(t < 20 for t in ttcs) else \
            "accelerate" if obs.ownship.speed_mps + 2 < obs.ownship.desired_speed_mps else "hold"
        assert native.decide(obs).action == expect == durable.decide(obs).action == cell.action
    # a null time to collision (never meet) counts as not closing
    brake = next(c.witness for c in result.cells if c.rule_id == "brake")
    never = Observation.model_validate({**brake, "intruders": [{**i, "time_to_collision_s": None}
                                                                for i in brake["intruders"]]})
    assert native.decide(never).rule_id != "brake" and durable.decide(never) == native.decide(never)


def test_gap_is_reported_with_a_counterexample(tmp_path):
    spec = yaml.safe_load(SECOND)
    spec["rules"] = spec["rules"][:2]
    p = tmp_path / "gap.yaml"
    p.write_text(yaml.safe_dump(spec))
    gaps = [f for f in check(load_engine(p)).findings if f.kind == "gap"]
    assert gaps
    o = Observation.model_validate(gaps[0].witness).ownship
    assert o.speed_mps + 2 >= o.desired_speed_mps


def test_masked_rule_is_reported(tmp_path):
    spec = yaml.safe_load(SECOND)
    spec["hit_policy"] = "FIRST"
    spec["rules"].insert(1, {"id": "never", "when": "closing_soon and ownship.speed_mps >= 0", "then": "hold"})
    p = tmp_path / "masked.yaml"
    p.write_text(yaml.safe_dump(spec))
    masked = [f for f in check(load_engine(p)).findings if f.kind == "masked"]
    assert [f.message for f in masked] == ["rule 'never' never decides: masked by ['brake'] under FIRST"]
