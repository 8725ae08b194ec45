"""The declared world of issue 14: the airspace's shape, NMAC removal, Appendix B's record and
time to collision, the joint tie-break, and NMAC forensics on an episode with a planted NMAC."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import yaml

from tests.sim.conftest import RULES, SCENARIOS, write_scenario
from toolkit.sim import ConstantSpeedPolicy, load_scenario, run_episode
from toolkit.spec.observation import Observation
from toolkit.spec.source import SpecError


def test_airspace_has_two_merges_one_intersection_and_shallow_turns():
    s = load_scenario(SCENARIOS / "C.yaml")
    a = s.airspace
    types = [w.type for w in a.waypoints.values()]
    assert types.count("Merge") == 2 and types.count("Intersection") == 1
    turns = [a.turn_deg(*chain[k - 1:k + 2]) for chain in a.routes.values() for k in range(1, len(chain) - 1)]
    assert max(turns) <= a.max_turn_deg <= 30
    assert any(t > 20 for t in turns)                        # the feeders do turn onto the trunks
    merges = [w for w, p in a.waypoints.items() if p.type == "Merge"]
    for m in merges:                                         # each merge joins three feeders
        assert len({chain[chain.index(m) - 1] for chain in a.routes.values() if m in chain}) == 3


def test_a_sharper_turn_than_declared_is_refused(tmp_path):
    for name in ("frisco_airspace.yaml", "sim.yaml", "A.yaml", "agents.yaml"):
        shutil.copy(SCENARIOS / name, tmp_path / name)
    airspace = tmp_path / "frisco_airspace.yaml"
    airspace.write_text(airspace.read_text().replace("max_turn_deg: 30", "max_turn_deg: 20"))
    with pytest.raises(SpecError) as info:
        load_scenario(tmp_path / "A.yaml")
    line = next(n for n, t in enumerate(airspace.read_text().splitlines(), 1) if t.startswith("  R2:"))
    assert (info.value.file, info.value.line, info.value.field) == (str(airspace), line, "routes.R2[1]")
    assert "turns 25.0 deg at 'WP4'" in str(info.value)


def _crossing(tmp_path, on_nmac: str):
    """R1 and R4 each 8 km from the intersection, one X drone each at 35 m/s, spawned together:
    flown at constant speed they meet at WP5."""
    path = write_scenario(tmp_path, f"cross_{on_nmac}", pool=("R1", "R4"), per_route=1, window=(0, 0),
                          mix={"X": 1})
    return load_scenario(path, {"agents.X.desired_speed_mps": {"min": 35, "max": 35}, "sim.on_nmac": on_nmac})


@pytest.fixture(scope="module")
def crossings(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cross")
    out = {}
    for mode in ("remove", "continue"):
        scen = _crossing(folder, mode)
        out[mode] = (scen, run_episode(scen, 0, ConstantSpeedPolicy(), record_observations=True))
    return out


def test_on_nmac_remove_ends_both_flights_and_sr_follows(crossings):
    scen, result = crossings["remove"]
    assert scen.sim.on_nmac == "remove" and len(result.nmacs) == 1
    t = result.nmacs[0].time_s
    for o in result.outcomes.values():
        assert o.had_nmac and o.removed and not o.completed
        assert o.exit_time_s == t and o.flight_time_s == t - o.spawn_time_s
        assert max(s[0] for s in result.trajectories[o.id]) == t     # no sample after removal
    summary = result.summary()
    assert summary["completed"] == 0 and summary["policies"]["constant-speed"]["success_rate"] == 0.0
    assert summary["policies"]["constant-speed"]["mean_flight_time_s"] is None
    _, flown_on = crossings["continue"]
    assert all(o.completed and o.had_nmac and not o.removed for o in flown_on.outcomes.values())
    assert all(o.flight_time_s > t for o in flown_on.outcomes.values())


def test_a_pair_inside_the_nmac_radius_see_each_other_first(crossings):
    """`intruders: front` lists a drone inside the NMAC radius whichever is ahead, so the joint
    tie-break's pair each hold the other as intruders[0]."""
    _, result = crossings["continue"]
    inside = {}
    for _, t, agent, o in result.observations:
        if o.intruders and o.intruders[0].distance_m < 150:
            inside.setdefault(t, {})[agent] = o.intruders[0].id
    assert inside
    for t, seen in inside.items():
        assert seen == {"A01": "D01", "D01": "A01"}, t


def test_forensics_of_a_planted_nmac(crossings, tmp_path):
    from typer.testing import CliRunner

    from toolkit.cli import app

    scen, result = crossings["remove"]
    e = result.nmacs[0].to_dict()
    assert e["location"] == "intersection" and e["nearest_wpt"] == "WP5" and e["nearest_wpt_m"] < 100
    assert list(e["routes"]) == ["R1", "R4"] and list(e["policies"]) == ["constant-speed", "constant-speed"]
    for agent in e["agents"]:
        last = e["decisions"][agent]
        assert len(last) == 5 and all(d["action"] == "hold" and d["rule_id"] is None for d in last)
        # equidistant from WP5, neither is the other's front intruder until inside the NMAC
        # radius, which the last decision (a step before the NMAC) is not yet
        other = next(a for a in e["agents"] if a != agent)
        assert last[-1]["time_s"] <= e["time_s"] and last[-1]["intruder"] in (None, other)
        assert (last[-1]["separation_m"] is None) == (last[-1]["intruder"] is None)
        track = e["tracks"][agent]
        assert track[-1][0] == e["time_s"] and e["time_s"] - track[0][0] == 60
    path = tmp_path / "episode.json"
    path.write_text(result.to_json())
    run = CliRunner().invoke(app, ["evaluate", "nmacs", str(path), "--plot", str(tmp_path / "plots")])
    assert run.exit_code == 0, run.output
    assert "   1  intersection\n" in run.output and "(no rule: hold)" in run.output
    assert (tmp_path / "plots" / "nmac_000_A01_D01.png").stat().st_size > 10_000
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"nmacs": [{"time_s": 1}]}))
    run = CliRunner().invoke(app, ["evaluate", "nmacs", str(bad)])
    assert run.exit_code == 2 and "no forensics" in run.output


def test_forensics_record_the_deciding_rules():
    """A rule policy's decisions carry their rule and override ids into the episode's log."""
    from toolkit.sim import rule_policy

    scen = load_scenario(SCENARIOS / "A.yaml", {"traffic.per_route": 2})
    result = run_episode(scen, 3, rule_policy(RULES, scen.sim.decision_interval_s))
    rules = {d.rule_id for log in result.decisions.values() for d in log}
    assert "far_clear_slow" in rules and None not in rules
    for e in result.nmacs:
        for agent in e.agents:
            assert e.forensics["decisions"][agent][-1]["rule_id"] in rules


APPENDIX_B = yaml.safe_load(RULES.read_text())["examples"]["cases"][0]


def _record() -> Observation:
    defaults = yaml.safe_load(RULES.read_text())["examples"]["defaults"]
    given = APPENDIX_B["given"]
    return Observation.model_validate({"ownship": {**defaults["ownship"], **given["ownship"]},
                                       "intruders": [{**defaults["intruder"], **i} for i in given["intruders"]]})


def test_appendix_b_record_holds_by_the_papers_rule():
    from toolkit.rules import load_engine

    assert APPENDIX_B["name"] == "Appendix B record"
    d = load_engine(RULES).decide(_record())
    assert (d.action, d.rule_id, d.override_id) == ("hold", "far_clear_cruise", None)


def test_appendix_b_time_to_collision_from_positions_and_speeds():
    """116.05 s = distance / closing speed, from the record's positions, headings and speeds."""
    from toolkit.sim.observe import DEG_M, FleetState, ObservationBuilder

    o = _record()
    ships = [o.ownship, *o.intruders]
    hdg = np.radians([a.heading_deg for a in ships])
    v = np.array([a.speed_mps for a in ships])
    lat, lon = np.array([a.lat for a in ships]), np.array([a.lon for a in ships])
    s = FleetState(ids=[a.id for a in ships], route=np.zeros(3, int), next_wp=np.zeros(3, int), config=["X"] * 3,
                   lat=lat, lon=lon, alt=np.array([a.alt_m for a in ships]), hdg=np.degrees(hdg), tas=v,
                   gs_north=v * np.cos(hdg), gs_east=v * np.sin(hdg), desired=v, last_action=["hold"] * 3,
                   had_nmac=np.zeros(3, bool))
    c = math.cos(math.radians(lat.mean()))
    dist = np.hypot((lat[None] - lat[:, None]) * DEG_M, (lon[None] - lon[:, None]) * DEG_M * c)
    assert dist[0, 1] == pytest.approx(1074.77, abs=1.0) and dist[0, 2] == pytest.approx(501.82, abs=1.0)
    ttc = ObservationBuilder.time_to_close(s, dist)
    assert ttc[0, 1] == pytest.approx(116.05, abs=0.1)
    assert ttc[0, 2] > 10_000 or math.isnan(ttc[0, 2])      # equal speeds: the record's "inf"


@pytest.mark.parametrize("speeds", [(30.0, 25.0), (25.0, 30.0), (28.0, 28.0)])
def test_tie_break_gives_the_pair_opposite_actions(speeds):
    """Two drones on merging routes inside the collision distance, each the other's closest
    intruder, both near the merge: opposite actions whichever is the ownship, coin ties too."""
    from toolkit.rules import load_engine

    engine = load_engine(RULES)
    base = _record().ownship.model_dump()
    common = dict(next_wpt_id="WP4", next_wpt_type="Merge", heading_deg=90.0, alt_m=121.92, last_action="hold")
    a = {**base, **common, "id": "A01", "route_id": "R1", "dist_to_next_wpt_m": 250.0, "speed_mps": speeds[0],
         "max_speed_mps": 44.88, "lat": 33.15, "lon": -96.855}
    b = {**base, **common, "id": "B01", "route_id": "R2", "dist_to_next_wpt_m": 300.0, "speed_mps": speeds[1],
         "max_speed_mps": 44.88, "lat": 33.1505, "lon": -96.856}
    own_fields = ("min_speed_mps", "max_speed_mps", "accel_mps2", "desired_speed_mps", "sensing_range_m", "had_nmac")

    def seen(x, ahead):
        out = {k: v for k, v in x.items() if k not in own_fields}
        return {**out, "distance_m": 120.0, "time_to_collision_s": None, "same_route": False, "ahead": ahead}

    da = engine.decide(Observation.model_validate({"ownship": a, "intruders": [seen(b, False)]}))
    db = engine.decide(Observation.model_validate({"ownship": b, "intruders": [seen(a, True)]}))
    assert {da.action, db.action} == {"accelerate", "decelerate"}
    assert da.rule_id.startswith("near_collision") and db.rule_id.startswith("near_collision")
    if speeds[0] != speeds[1]:
        faster = da if speeds[0] > speeds[1] else db
        assert faster.action == "accelerate"
