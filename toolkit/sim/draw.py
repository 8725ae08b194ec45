"""The traffic of one episode, drawn from the scenario: a pure function of (scenario, seed).

Routes, agent count, spawn slots, configurations and desired speeds all come from one
numpy Generator seeded with the seed, in a fixed order, so a seed names an episode on
any machine. Spawn slots are the window start and every `min_headway_s` after it, per
route; agents take distinct slots.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from toolkit.spec.scenario import Scenario


@dataclass(frozen=True)
class AgentPlan:
    id: str
    route_id: str
    waypoints: tuple[str, ...]
    config: str
    spawn_time_s: float
    desired_speed_mps: float

    def to_dict(self) -> dict:
        return asdict(self)


def draw_agents(scenario: Scenario, seed: int) -> list[AgentPlan]:
    """The episode's agents in spawn order (ties by id). Ids are a route letter (A = the
    airspace's first route) and the agent's rank on its route, e.g. 'C02'."""
    rng = np.random.default_rng(seed)
    pool, count, traffic = scenario.routes.pool, scenario.routes.count, scenario.traffic
    k = int(rng.integers(count.min, count.max + 1))
    chosen = sorted(rng.choice(len(pool), size=k, replace=False).tolist())
    routes = [pool[i] for i in chosen]
    times = traffic.slot_times()
    n_slots = len(times)
    if traffic.per_route is not None:
        taken = [(r, s) for r in range(k)
                 for s in sorted(rng.choice(n_slots, size=traffic.per_route, replace=False).tolist())]
    else:
        n = int(rng.integers(traffic.total.min, traffic.total.max + 1))
        flat = sorted(rng.choice(k * n_slots, size=n, replace=False).tolist())
        taken = [divmod(f, n_slots) for f in flat]
    config_ids = list(traffic.config_mix)
    weights = np.array([traffic.config_mix[c] for c in config_ids], dtype=float)
    configs = rng.choice(len(config_ids), size=len(taken), p=weights / weights.sum())
    letters = {rid: chr(ord("A") + i) for i, rid in enumerate(scenario.airspace.routes)}
    plans, rank = [], {}
    for (r, s), c in zip(taken, configs):
        rid, cid = routes[r], config_ids[int(c)]
        rank[rid] = rank.get(rid, 0) + 1
        desired = scenario.configurations[cid].desired_speed_mps
        plans.append(AgentPlan(id=f"{letters[rid]}{rank[rid]:02d}", route_id=rid,
                               waypoints=tuple(scenario.airspace.routes[rid]), config=cid,
                               spawn_time_s=float(times[s]),
                               desired_speed_mps=round(float(rng.uniform(desired.min, desired.max)), 2)))
    return sorted(plans, key=lambda p: (p.spawn_time_s, p.id))
