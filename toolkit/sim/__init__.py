"""Declared airspace scenarios flown in BlueSky, closed-loop with any Policy.

`load_scenario` reads a scenario YAML, `draw_agents` is its per-seed traffic, and
`run_episode` flies it: observations of every active drone at each decision step, the
policy's actions applied as speed changes, NMACs, outcomes and trajectories logged.
"""

from toolkit.sim.draw import AgentPlan, draw_agents
from toolkit.sim.episode import AgentOutcome, EpisodeResult, run_episode
from toolkit.sim.nmac import NmacEvent
from toolkit.sim.policies import ConstantSpeedPolicy, RulePolicy, assign_policies, rule_policy
from toolkit.sim.policy import Policy
from toolkit.spec.scenario import Scenario, load_scenario

__all__ = ["AgentOutcome", "AgentPlan", "ConstantSpeedPolicy", "EpisodeResult", "NmacEvent", "Policy",
           "RulePolicy", "Scenario", "assign_policies", "draw_agents", "load_scenario", "rule_policy",
           "run_episode"]
