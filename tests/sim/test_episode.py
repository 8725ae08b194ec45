"""Closed loop in BlueSky with the shipped rule spec: completion, the policy acts, NMACs vs no policy."""

from __future__ import annotations

import pytest

from tests.sim.conftest import RULES, write_scenario
from toolkit.sim import (ConstantSpeedPolicy, assign_policies, draw_agents, load_scenario, rule_policy,
                         run_episode)


def test_rules_fly_scenario_a_to_completion(episode_a, scenario_a):
    result, _ = episode_a
    s = result.summary()
    # on_nmac: remove (sim.yaml): every drone either completes or is removed at its NMAC
    assert s["ended_by"] == "all exited" and s["agents"] == 25
    assert s["nmacs"] == len(result.nmacs) and isinstance(s["nmacs"], int)
    assert s["completed"] == 25 - len({a for e in result.nmacs for a in e.agents})
    assert set(s["policies"]) == {"rules"}
    for o in result.outcomes.values():
        assert o.completed != o.removed and o.flight_time_s > 0 and o.exit_time_s == o.spawn_time_s + o.flight_time_s
        assert o.had_nmac == o.removed == any(o.id in e.agents for e in result.nmacs)
    for e in result.nmacs:
        assert e.policies == ("rules", "rules")
        assert e.distance_m < scenario_a.sim.nmac_horizontal_m.value
    assert {"accelerate", "hold", "decelerate"} == set(result.actions)
    assert len(result.actions) == len(result.observations) > 1000


def test_every_observation_matches_bluesky_state(episode_a):
    result, probe = episode_a
    assert probe.checked == len(result.observations) and probe.intruders > 500
    assert probe.failures == []


def test_observations_carry_the_loop_state(episode_a):
    """last_action is the action applied at the previous decision; had_nmac flips after an NMAC."""
    result, _ = episode_a
    last: dict[str, str] = {}
    for (step, t, agent, obs), action in zip(result.observations, result.actions):
        assert obs.ownship.id == agent and obs.ownship.last_action == last.get(agent, "hold")
        first_nmac = min((e.time_s for e in result.nmacs if agent in e.agents), default=None)
        assert obs.ownship.had_nmac == (first_nmac is not None and first_nmac <= t)
        last[agent] = action


@pytest.fixture(scope="module")
def follower(tmp_path_factory):
    """One route, a slow Y spawned first and a fast X 30 s behind it."""
    path = write_scenario(tmp_path_factory.mktemp("follow"), pool=("R1",), per_route=2, window=(0, 30))
    scen = load_scenario(path, {"agents.X.desired_speed_mps": {"min": 40, "max": 40},
                                "agents.Y.desired_speed_mps": {"min": 20, "max": 20}})
    seed = next(k for k in range(100) if [p.config for p in draw_agents(scen, k)] == ["Y", "X"])
    return scen, seed


def test_a_drone_behind_a_slower_one_on_its_route_decelerates(follower):
    scen, seed = follower
    result = run_episode(scen, seed, rule_policy(RULES, scen.sim.decision_interval_s), record_observations=True)
    leader, chaser = (p.id for p in draw_agents(scen, seed))
    braking = [(t, obs) for (_, t, agent, obs), a in zip(result.observations, result.actions)
               if agent == chaser and a == "decelerate"]
    assert braking, "the fast follower never decelerated"
    t, obs = braking[0]
    (intruder,) = obs.intruders
    assert intruder.id == leader and intruder.same_route and intruder.ahead
    assert intruder.speed_mps < obs.ownship.speed_mps
    speed = {round(s[0]): s[4] for s in result.trajectories[chaser]}
    cfg = scen.configurations["X"]
    assert speed[t + scen.sim.decision_interval_s] == pytest.approx(
        obs.ownship.speed_mps - cfg.accel_mps2 * scen.sim.decision_interval_s, abs=1e-6)
    assert result.nmacs == [] and all(o.completed for o in result.outcomes.values())
    baseline = run_episode(scen, seed, ConstantSpeedPolicy())
    assert len(baseline.nmacs) == 1          # without a policy the X flies through the Y


def test_rules_keep_separation_better_than_constant_speed(scenario_a, rules):
    seeds = range(3)
    with_rules = sum(len(run_episode(scenario_a, k, rules).nmacs) for k in seeds)
    without = sum(len(run_episode(scenario_a, k, ConstantSpeedPolicy()).nmacs) for k in seeds)
    print(f"scenario A seeds 0-2: {with_rules} NMACs with rules, {without} at constant speed")
    assert with_rules < without


class Recording:
    """A policy that holds and remembers which agents it was asked about."""

    def __init__(self, name):
        self.name, self.seen = name, set()

    def act(self, observations):
        self.seen |= {o.ownship.id for o in observations}
        return ["hold"] * len(observations)


def test_a_different_policy_per_agent(tmp_path):
    scen = load_scenario(write_scenario(tmp_path, pool=("R1", "R5"), per_route=2, window=(0, 60)))
    ids = [p.id for p in draw_agents(scen, 0)]
    llm, rest = Recording("llm"), Recording("rules")
    mapping = assign_policies(ids, llm, 2, rest, seed=0)
    assert mapping == assign_policies(ids, llm, 2, rest, seed=0)
    result = run_episode(scen, 0, mapping)
    assert llm.seen == {a for a, p in mapping.items() if p is llm} and len(llm.seen) == 2
    assert rest.seen == set(ids) - llm.seen
    assert result.summary()["policies"]["llm"]["agents"] == 2
    by_callable = run_episode(scen, 0, lambda agent: mapping[agent])
    assert by_callable.trajectories == result.trajectories


def test_a_policy_with_another_decision_interval_is_refused(tmp_path):
    scen = load_scenario(write_scenario(tmp_path))
    with pytest.raises(ValueError, match="decides every 8 s"):
        run_episode(scen, 0, rule_policy(RULES, 8.0))


def test_bad_actions_are_refused(tmp_path):
    scen = load_scenario(write_scenario(tmp_path))

    class Bad:
        name = "bad"

        def act(self, observations):
            return ["climb"] * len(observations)

    with pytest.raises(ValueError, match="'climb'"):
        run_episode(scen, 0, Bad())
