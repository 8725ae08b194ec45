"""What an episode leaves behind: a replayable .scn, a Figure 3-style plot, JSON, and the CLI."""

from __future__ import annotations

import json
import re

from typer.testing import CliRunner

from tests.sim.conftest import SCENARIOS
from toolkit.cli import app
from toolkit.sim import session
from toolkit.sim.plot import plot_episode
from toolkit.sim.scn import scn_lines, write_scn

STAMP = re.compile(r"^(\d\d):(\d\d):(\d\d\.\d\d)>(.+)$")


def test_scn_replays_in_bluesky(episode_a, scenario_a, tmp_path):
    """Run the .scn's commands through BlueSky's stack at their times: all are accepted, every
    drone is created on its route and deleted at its exit."""
    import bluesky as bs

    result, _ = episode_a
    path = tmp_path / "a.scn"
    write_scn(result, scenario_a, path)
    timed = []
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            continue
        h, m, s, cmd = STAMP.match(line).groups()
        timed.append((int(h) * 3600 + int(m) * 60 + float(s), cmd))
    assert [t for t, _ in timed] == sorted(t for t, _ in timed)
    cmds = [c.split()[0] for _, c in timed]
    assert cmds.count("CRE") == len(result.plans) and cmds.count("DEL") == len(result.plans)
    assert cmds.count("DEFWPT") == len(scenario_a.airspace.waypoints) and "SPD" in cmds

    session.reset(scenario_a.sim.dt_s)
    created, alive = set(), 0
    for t, cmd in timed:
        while bs.sim.simt < t - 1e-9:
            bs.sim.step()
        session.command(cmd)
        if cmd.startswith("CRE"):
            created.add(cmd.split()[1])
        alive = max(alive, bs.traf.ntraf)
    assert created == set(result.outcomes) and bs.traf.ntraf == 0 and alive > 5


def test_scn_lines_are_stable(episode_a, scenario_a):
    result, _ = episode_a
    assert scn_lines(result, scenario_a) == scn_lines(result, scenario_a)


def test_plot_and_json(episode_a, scenario_a, tmp_path):
    result, _ = episode_a
    png = tmp_path / "a.png"
    plot_episode(result, scenario_a, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    doc = json.loads(result.to_json())
    assert doc["summary"]["nmacs"] == len(result.nmacs) and len(doc["outcomes"]) == 25
    assert len(doc["trajectories"]) == 25 and doc["digest"] == scenario_a.digest


def test_cli_simulate(tmp_path):
    out = {k: tmp_path / f"r.{k}" for k in ("png", "scn", "json")}
    res = CliRunner().invoke(app, ["simulate", str(SCENARIOS / "A.yaml"), "--seed", "3",
                                   "--set", "traffic.per_route=2", "--plot", str(out["png"]),
                                   "--scn", str(out["scn"]), "--out", str(out["json"])])
    assert res.exit_code == 0, res.output
    run = re.search(r"A seed 3: 10 drones, (\d+) completed, (\d+) NMACs", res.output)
    assert run and int(run[1]) <= 10 - int(run[2])     # each NMAC removes its two drones
    assert "rules: 10 drones" in res.output and "mean flight time" in res.output
    assert all(p.stat().st_size > 0 for p in out.values())
    assert json.loads(out["json"].read_text())["summary"]["agents"] == 10
    base = CliRunner().invoke(app, ["simulate", str(SCENARIOS / "A.yaml"), "--seed", "3", "--constant-speed",
                                    "--set", "traffic.per_route=2"])
    assert base.exit_code == 0 and "constant-speed: 10 drones" in base.output


def test_cli_bad_scenario_is_one_line(tmp_path):
    res = CliRunner().invoke(app, ["simulate", str(SCENARIOS / "A.yaml"), "--set", "traffic.per_route=40"])
    assert res.exit_code == 2
    assert "A.yaml:" in res.output and "traffic.per_route: 40 agents per route" in res.output
