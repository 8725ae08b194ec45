"""Scenario files: the shipped ones load, overrides reach the right file, bad input names file and field."""

from __future__ import annotations

import shutil

import pytest

from tests.sim.conftest import SCENARIOS, write_scenario
from toolkit.sim import draw_agents, load_scenario
from toolkit.spec.source import SpecError


@pytest.mark.parametrize("name", ["frisco", "A", "B", "C"])
def test_shipped_scenarios_load(name):
    s = load_scenario(SCENARIOS / f"{name}.yaml")
    types = [w.type for w in s.airspace.waypoints.values()]
    assert types.count("Merge") == 2 and types.count("Intersection") == 1   # Section 4
    assert s.configurations["X"].max_speed_mps == 44.88 and s.configurations["Y"].max_speed_mps == 30.12
    assert s.sim.nmac_horizontal_m.source and s.sim.nmac_vertical_m.source
    if name != "frisco":                                                   # Figure 3: 5-6 routes, 5 each
        assert s.traffic.per_route == 5 and 5 <= s.routes.count.min == s.routes.count.max <= 6


def test_overrides_reach_each_file():
    s = load_scenario(SCENARIOS / "A.yaml", {"sim.nmac_horizontal_m": 100, "agents.X.max_speed_mps": 40,
                                             "traffic.per_route": 3})
    assert s.sim.nmac_horizontal_m.value == 100 and s.configurations["X"].max_speed_mps == 40
    assert s.traffic.per_route == 3
    assert s.digest != load_scenario(SCENARIOS / "A.yaml").digest


def _copy_shipped(tmp_path):
    """The scenario, agents, airspace and sim files side by side in tmp_path, for editing."""
    for name in ("frisco_airspace.yaml", "sim.yaml", "A.yaml", "agents.yaml"):
        shutil.copy(SCENARIOS / name, tmp_path / name)
    return tmp_path / "A.yaml"


def _error(scen, overrides=None) -> SpecError:
    with pytest.raises(SpecError) as info:
        load_scenario(scen, overrides)
    return info.value


def test_route_through_undefined_waypoint_names_airspace_file_and_field(tmp_path):
    scen = _copy_shipped(tmp_path)
    airspace = tmp_path / "frisco_airspace.yaml"
    text = airspace.read_text()
    airspace.write_text(text.replace("R2: [WP2, WP4, WP5, WP6]", "R2: [WP2, WP4, WP66, WP6]"))
    err = _error(scen)
    line = next(n for n, t in enumerate(airspace.read_text().splitlines(), 1) if "WP66" in t)
    assert (err.file, err.line, err.field) == (str(airspace), line, "routes.R2[2]")
    assert "undefined waypoint 'WP66'" in str(err) and f"frisco_airspace.yaml:{line}:" in str(err)


def test_config_min_above_max_speed_names_agents_file_and_field(tmp_path):
    scen = _copy_shipped(tmp_path)
    err = _error(scen, {"agents.Y.min_speed_mps": 35})
    assert err.file == str(tmp_path / "agents.yaml") and err.field == "configurations.Y.max_speed_mps"
    assert "below min_speed_mps (35)" in str(err) and "agents.yaml:" in str(err)
    agents = tmp_path / "agents.yaml"
    assert "max_speed_mps: 30.12" in agents.read_text().splitlines()[err.line - 1]


def test_more_agents_than_spawn_slots_names_scenario_file_and_field(tmp_path):
    scen = _copy_shipped(tmp_path)
    err = _error(scen, {"traffic.min_headway_s": 200})     # window 0-600 s: 4 slots per route
    assert err.file == str(scen) and err.field == "traffic.per_route"
    assert "5 agents per route but only 4 spawn slots" in str(err)
    assert "per_route" in scen.read_text().splitlines()[err.line - 1]
    path = write_scenario(tmp_path, "total", pool=("R1", "R2", "R3"), count=2, total=(5, 9), window=(0, 90))
    err = _error(path)
    assert err.file == str(path) and err.field == "traffic.total.max" and "2 routes x 4 spawn slots" in str(err)


@pytest.mark.parametrize("overrides, field", [
    ({"routes.pool": ["R1", "R9"]}, "routes.pool[1]"),
    ({"traffic.config_mix": {"X": 1, "Z": 1}}, "traffic.config_mix.Z"),
    ({"sim.decision_interval_s": 2.5}, "decision_interval_s"),
    ({"agents.X.desired_speed_mps": {"min": 30, "max": 50}}, "configurations.X.desired_speed_mps"),
])
def test_other_bad_values_name_their_field(tmp_path, overrides, field):
    err = _error(_copy_shipped(tmp_path), overrides)
    assert err.field.startswith(field) and err.line


def test_draw_is_a_pure_function_of_scenario_and_seed():
    s = load_scenario(SCENARIOS / "frisco.yaml")
    assert draw_agents(s, 3) == draw_agents(load_scenario(SCENARIOS / "frisco.yaml"), 3)
    draws = [draw_agents(s, seed) for seed in range(30)]
    assert len({tuple(d) for d in draws}) == 30
    for plans in draws:
        routes = {p.route_id for p in plans}
        assert 4 <= len(routes) <= 6 and 20 <= len(plans) <= 30             # Section 4
        assert {p.config for p in plans} <= {"X", "Y"}
        for rid in routes:
            times = sorted(p.spawn_time_s for p in plans if p.route_id == rid)
            assert all(b - a >= s.traffic.min_headway_s for a, b in zip(times, times[1:]))
            assert 0 <= times[0] and times[-1] <= s.traffic.spawn_window_s.max
        for p in plans:
            lo = s.configurations[p.config].desired_speed_mps
            assert lo.min <= p.desired_speed_mps <= lo.max
    a = load_scenario(SCENARIOS / "A.yaml")
    assert all(len([p for p in draw_agents(a, 0) if p.route_id == r]) == 5 for r in a.routes.pool)
