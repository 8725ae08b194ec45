"""The simulator does what the declared actions say: speed steps, fixed speed changes, altitude."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from tests.actions.conftest import small_scenario
from toolkit.cli import app
from toolkit.spec.rules import load_rulespec

runner = CliRunner()
CAP = {"sim.time_cap_s": 300}


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    from toolkit.sim import load_scenario

    return load_scenario(small_scenario(tmp_path_factory.mktemp("scen")), CAP)


def _targets(result, actions, scenario):
    """(commanded target, what the declared action asks for) per decision."""
    T = scenario.sim.decision_interval_s
    out = []
    for (_, t, agent, obs), action, (t2, agent2, target, _) in zip(result.observations, result.actions,
                                                                     result.speed_commands):
        assert (t, agent) == (t2, agent2)
        o, a = obs.ownship, actions[action]
        want = a.next_speed(o.speed_mps, o.accel_mps2, T)
        want = o.speed_mps if want == o.speed_mps else min(max(want, o.min_speed_mps), o.max_speed_mps)
        out.append((target, want, action, obs))
    return out


class _Cycling:
    """Each drone flies the vocabulary's actions in turn, one per decision."""

    def __init__(self, actions):
        self.actions, self.name, self.count = actions, "cycling", {}

    def act(self, observations):
        out = []
        for o in observations:
            k = self.count.get(o.ownship.id, 0)
            self.count[o.ownship.id] = k + 1
            out.append(self.actions.names[k % len(self.actions)])
        return out


def test_the_target_speed_moves_by_the_declared_steps(specs, scenario):
    from toolkit.sim import rule_policy, run_episode

    actions = load_rulespec(specs["five"]).actions
    T = scenario.sim.decision_interval_s
    for policy in (_Cycling(actions), rule_policy(specs["five"], T)):
        result = run_episode(scenario, 3, policy, record_observations=True)
        rows = _targets(result, actions, scenario)
        assert len(rows) == len(result.speed_commands) > 100
        assert all(target == want for target, want, _, _ in rows)
        # the drone's last_action is the previous declared action; before its first, the idle one
        last: dict[str, str] = {}
        for (_, _, agent, obs), a in zip(result.observations, result.actions):
            assert obs.ownship.last_action == last.get(agent, "hold")
            last[agent] = a
        if isinstance(policy, _Cycling):
            assert {a for _, _, a, _ in rows} == set(actions.names)
            # a strong action that no limit clips moves the target by exactly two steps
            hard = [(t, o, actions[a].speed_steps) for t, _, a, o in rows if a.endswith("_hard")]
            assert any(t == o.ownship.speed_mps + k * o.ownship.accel_mps2 * T for t, o, k in hard)
            # and BlueSky flies it: it ramps at accel, so a one-step target is reached a decision
            # later (two steps take two decisions)
            speeds = {(agent, t): o.ownship.speed_mps for _, t, agent, o in result.observations}
            moved = [(speeds[(agent, t + T)] - o.ownship.speed_mps, target - o.ownship.speed_mps)
                     for (_, t, agent, o), target, a in zip(result.observations, (c[2] for c in result.speed_commands),
                                                            result.actions)
                     if (agent, t + T) in speeds and abs(actions[a].speed_steps) <= 1]
            assert moved and sum(abs(got - want) < 0.2 for got, want in moved) > 0.9 * len(moved)


class _Scripted:
    """Every drone flies `first` at its first decision, then `then`, in a declared vocabulary."""

    def __init__(self, actions, first: str, then: str):
        self.actions, self.first, self.then, self.name, self.seen = actions, first, then, "scripted", set()

    def act(self, observations):
        out = [self.then if o.ownship.id in self.seen else self.first for o in observations]
        self.seen |= {o.ownship.id for o in observations}
        return out


@pytest.fixture(scope="module")
def vertical(tmp_path_factory):
    path = tmp_path_factory.mktemp("vert") / "vertical.yaml"
    path.write_text("""name: vertical
actions:
  keep: {description: keep the current speed and altitude, speed_steps: 0}
  climb: {description: climb 30 m, speed_steps: 0, altitude_change_m: 30}
  brake: {description: slow down by 3 m/s, speed_change_mps: -3}
rules:
  - id: always
    when: "true"
    then: keep
""")
    return load_rulespec(path).actions


def test_an_altitude_action_changes_the_altitude_in_bluesky(vertical, scenario, tmp_path):
    from toolkit.sim import run_episode
    from toolkit.sim.scn import scn_lines

    result = run_episode(scenario, 3, _Scripted(vertical, "climb", "keep"), record_observations=True)
    cruise = scenario.airspace.altitude_m
    assert result.altitude_commands and all(alt == pytest.approx(cruise + 30) for _, _, alt in result.altitude_commands)
    climbed = 0
    for agent, track in result.trajectories.items():
        alts = np.array([s[3] for s in track])
        if track[-1][0] - track[0][0] > 60:          # flew a minute: the climb is done
            assert alts[0] == pytest.approx(cruise, abs=0.5)
            assert alts[-1] == pytest.approx(cruise + 30, abs=0.5)
            climbed += 1
    assert climbed >= 3
    # the observations see it too, and the replay file carries the ALT commands
    assert max(o.ownship.alt_m for _, _, _, o in result.observations) == pytest.approx(cruise + 30, abs=0.5)
    assert any(" ALT " in f" {line.split('>', 1)[1]} " for line in scn_lines(result, scenario) if ">" in line)


def test_a_fixed_speed_change_is_fixed(vertical, scenario):
    from toolkit.sim import run_episode

    result = run_episode(scenario, 3, _Scripted(vertical, "brake", "keep"), record_observations=True)
    rows = _targets(result, vertical, scenario)
    assert all(target == want for target, want, _, _ in rows)
    braked = [(t, o) for t, _, a, o in rows if a == "brake"]
    assert braked and all(t == max(o.ownship.speed_mps - 3, o.ownship.min_speed_mps) for t, o in braked)
    assert not result.altitude_commands


def test_mixed_vocabularies_and_unknown_actions_are_refused(specs, vertical, scenario):
    from toolkit.sim import rule_policy, run_episode

    rules = rule_policy(specs["five"], scenario.sim.decision_interval_s)
    other = _Scripted(vertical, "keep", "keep")
    ids = iter(range(10_000))
    with pytest.raises(ValueError, match="two policies of one episode: the actions of .*vertical.yaml"):
        run_episode(scenario, 3, lambda agent: rules if next(ids) % 2 else other)
    with pytest.raises(ValueError, match=r"returned 'climb', not one of \['accelerate_hard'"):
        run_episode(scenario, 3, _Scripted(rules.actions, "climb", "hold"))


def test_simulate_cli_flies_the_five_action_spec(specs, tmp_path):
    scen = small_scenario(tmp_path, "cli")
    r = runner.invoke(app, ["simulate", str(scen), "--seed", "1", "--policy", str(specs["five"]),
                            "--set", "sim.time_cap_s=200"])
    assert r.exit_code == 0, r.output
