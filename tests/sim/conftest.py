"""Scenario files for the simulation tests, and one shared BlueSky episode of scenario A."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "experiments" / "scenarios"
RULES = ROOT / "rulespecs" / "deconfliction.yaml"


def write_scenario(folder: Path, name: str = "t", *, pool=("R1",), count=None, per_route=None, total=None,
                   mix=None, window=(0, 60), headway=30) -> Path:
    """A scenario over the shipped agents, airspace and sim settings, written to `folder`."""
    traffic = {"config_mix": mix or {"X": 1, "Y": 1}, "spawn_window_s": {"min": window[0], "max": window[1]},
               "min_headway_s": headway}
    if total is not None:
        traffic["total"] = {"min": total[0], "max": total[1]}
    else:
        traffic["per_route"] = per_route or 1
    n = count or len(pool)
    doc = {"name": name, "agents": str(ROOT / "experiments" / "scenarios" / "agents.yaml"),
           "airspace": str(SCENARIOS / "frisco_airspace.yaml"), "sim": str(SCENARIOS / "sim.yaml"),
           "routes": {"pool": list(pool), "count": {"min": n, "max": n}}, "traffic": traffic}
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture(scope="session")
def scenario_a():
    from toolkit.sim import load_scenario

    return load_scenario(SCENARIOS / "A.yaml")


@pytest.fixture(scope="session")
def rules(scenario_a):
    from toolkit.sim import rule_policy

    return rule_policy(RULES, scenario_a.sim.decision_interval_s)


@pytest.fixture(scope="session")
def episode_a(scenario_a, rules):
    """Scenario A, seed 0, every drone on the shipped rule spec, every observation checked."""
    from tests.sim.oracle import ProbePolicy
    from toolkit.sim import run_episode

    probe = ProbePolicy(rules, scenario_a, seed=0)
    return run_episode(scenario_a, 0, probe, record_observations=True), probe
