"""BlueSky itself: declared limits are flown, runs are deterministic, nothing lands in cwd or the repo."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import pytest

from tests.sim.conftest import ROOT, write_scenario
from toolkit.sim import draw_agents, load_scenario, run_episode
from toolkit.sim.session import workdir


class Accelerate:
    name = "accelerate"

    def act(self, observations):
        return ["accelerate"] * len(observations)


def test_declared_top_speed_and_acceleration_are_flown(tmp_path):
    """X is commanded past 44 m/s (AMZN's stock cap): it flies 44.88, ramping at 1.71 m/s^2; Y at 1.02 to 30.12.

    Both fly R1 accelerating blindly, so the faster may catch the slower: `on_nmac: continue`
    keeps both flying to the route's end (removal would cut the trace at the NMAC)."""
    scen = load_scenario(write_scenario(tmp_path, pool=("R1",), per_route=2, window=(0, 30)),
                         {"sim.on_nmac": "continue",
                          "agents.X.desired_speed_mps": {"min": 30, "max": 30},
                          "agents.Y.desired_speed_mps": {"min": 20, "max": 20}})
    seed = next(k for k in range(100) if {p.config for p in draw_agents(scen, k)} == {"X", "Y"})
    result = run_episode(scen, seed, Accelerate())
    for plan in result.plans:
        cfg = scen.configurations[plan.config]
        speeds = [s[4] for s in result.trajectories[plan.id]]
        ramp = [b - a for a, b in zip(speeds, speeds[1:]) if b > a + 1e-9]
        assert ramp[:5] == pytest.approx([cfg.accel_mps2] * 5, abs=1e-6)
        assert max(speeds) == pytest.approx(cfg.max_speed_mps, abs=1e-6)
        assert sum(abs(v - cfg.max_speed_mps) < 1e-6 for v in speeds) > 100   # held there, not capped lower
    assert scen.configurations["X"].max_speed_mps > 44.0


def _digest(result) -> str:
    blob = json.dumps([[step, t, agent, obs.model_dump(mode="json"), action]
                       for (step, t, agent, obs), action in zip(result.observations, result.actions)])
    return hashlib.sha256(blob.encode()).hexdigest()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return write_scenario(tmp_path_factory.mktemp("small"), pool=("R1", "R2", "R5"), per_route=3,
                          window=(0, 120))


def test_same_seed_same_bytes(small, rules):
    scen = load_scenario(small)
    a, b = (run_episode(scen, 1, rules, record_observations=True) for _ in range(2))
    assert len(a.observations) > 100 and _digest(a) == _digest(b)
    assert a.trajectories == b.trajectories and a.nmacs == b.nmacs
    assert _digest(run_episode(scen, 2, rules, record_observations=True)) != _digest(a)


def test_a_fresh_process_in_another_cwd_gives_the_same_bytes_and_writes_nothing_there(small, rules, tmp_path):
    """The dataset builder runs episodes in worker processes: same seed, same observations, and
    BlueSky's settings and cache go to the user cache, never the cwd or the repo."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    before = set(os.listdir(ROOT))
    code = ("import sys; from tests.sim.test_bluesky import _digest; from tests.sim.conftest import RULES\n"
            "from toolkit.sim import load_scenario, rule_policy, run_episode\n"
            f"s = load_scenario({str(small)!r})\n"
            "r = run_episode(s, 1, rule_policy(RULES, s.sim.decision_interval_s), record_observations=True)\n"
            "print(_digest(r))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                         check=True, timeout=300)
    scen = load_scenario(small)
    assert out.stdout.strip() == _digest(run_episode(scen, 1, rules, record_observations=True))
    assert os.listdir(cwd) == []
    assert set(os.listdir(ROOT)) == before
    assert not (ROOT / "settings.cfg").exists() and not (ROOT / "cache").exists()
    wd = workdir()
    assert (wd / "cache" / "navdata.p").is_file()
    assert ROOT not in wd.parents and cwd not in wd.parents


def test_workdir_follows_toolkit_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("TOOLKIT_CACHE", str(tmp_path))
    assert workdir() == tmp_path.resolve() / "bluesky"
    monkeypatch.delenv("TOOLKIT_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert workdir() == (tmp_path / "xdg").resolve() / "toolkit" / "bluesky"
