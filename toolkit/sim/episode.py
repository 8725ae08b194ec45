"""One closed-loop episode in BlueSky: spawn, step, observe, decide, apply, log.

At every decision step (every `decision_interval_s`) each active drone is observed and its
policy's action (one of the rule spec's declared actions, toolkit.spec.actions) becomes a
speed target v + (speed_steps * a * T + speed_change_mps), clipped to the configuration's
speed range (an action that changes nothing keeps v as it is), where a is the
configuration's acceleration and T the decision interval; an action with an
`altitude_change_m` also sets an altitude target (BlueSky's ALT: the current altitude plus
the change, not below 0). BlueSky's autopilot flies the target and its
performance model ramps the speed at exactly a (toolkit.sim.perf), so a target is reached
at the next decision. NMACs are checked every step; a drone that passes its last waypoint
is deleted (it leaves the airspace); under `on_nmac: remove` (sim settings) both drones of
an NMAC are deleted too, their flights ended unsuccessfully at the NMAC. Every decision is
logged per agent (action, and the rule and override when the policy reports them), and
every NMAC carries its forensics (toolkit.sim.forensics). The episode ends when every drone
has left, or at the time cap.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Mapping, Optional

import numpy as np

from toolkit.sim import session
from toolkit.sim.commands import spawn_commands
from toolkit.sim.draw import AgentPlan, draw_agents
from toolkit.sim.forensics import Decision, Locator, forensics
from toolkit.sim.nmac import NmacEvent, NmacMonitor
from toolkit.sim.observe import FleetState, ObservationBuilder
from toolkit.sim.policies import policy_for
from toolkit.sim.policy import Policy
from toolkit.spec.actions import ActionSet, check_vocabulary, default_action_set, speed_delta
from toolkit.spec.observation import Observation
from toolkit.spec.scenario import Scenario

Progress = Callable[[float, int, int], None]  # (sim time s, active drones, drones that left)


@dataclass
class AgentOutcome:
    id: str
    route_id: str
    config: str
    policy: str
    spawn_time_s: float
    completed: bool = False          # reached the end of its route before the time cap
    had_nmac: bool = False
    removed: bool = False            # taken out at its NMAC (on_nmac: remove)
    exit_time_s: Optional[float] = None     # left the airspace: route end, or removal at an NMAC
    flight_time_s: Optional[float] = None  # exit - spawn


@dataclass
class EpisodeResult:
    scenario: str
    digest: str
    seed: int
    plans: list[AgentPlan]
    outcomes: dict[str, AgentOutcome]
    nmacs: list[NmacEvent] = field(default_factory=list)
    observations: list[tuple[int, float, str, Observation]] = field(default_factory=list)
    actions: list[str] = field(default_factory=list)          # parallel to observations
    trajectories: dict[str, list[tuple[float, float, float, float, float]]] = field(default_factory=dict)
    speed_commands: list[tuple[float, str, float, float]] = field(default_factory=list)  # t, id, TAS, alt
    altitude_commands: list[tuple[float, str, float]] = field(default_factory=list)      # t, id, target alt (m)
    decisions: dict[str, list[Decision]] = field(default_factory=dict)   # per agent, in time order
    sim_time_s: float = 0.0
    ended_by: str = ""               # "all exited" | "time cap"
    timing: dict[str, float] = field(default_factory=dict)     # wall seconds per phase

    def summary(self) -> dict:
        by_policy: dict[str, list[AgentOutcome]] = {}
        for o in self.outcomes.values():
            by_policy.setdefault(o.policy, []).append(o)
        pairs: dict[str, int] = {}
        for e in self.nmacs:
            key = "-".join(sorted(e.policies))
            pairs[key] = pairs.get(key, 0) + 1
        policies = {}
        for name, outs in sorted(by_policy.items()):
            ok = [o for o in outs if o.completed and not o.had_nmac]
            policies[name] = {
                "agents": len(outs), "completed": sum(o.completed for o in outs),
                "had_nmac": sum(o.had_nmac for o in outs),
                "success_rate": len(ok) / len(outs),
                "mean_flight_time_s": float(np.mean([o.flight_time_s for o in ok])) if ok else None}
        return {"scenario": self.scenario, "seed": self.seed, "agents": len(self.outcomes),
                "completed": sum(o.completed for o in self.outcomes.values()),
                "nmacs": len(self.nmacs), "nmacs_by_policy_pair": pairs, "policies": policies,
                "sim_time_s": self.sim_time_s, "ended_by": self.ended_by}

    def to_dict(self) -> dict:
        return {"summary": self.summary(), "digest": self.digest,
                "agents": [p.to_dict() for p in self.plans],
                "outcomes": [asdict(o) for o in self.outcomes.values()],
                "nmacs": [e.to_dict() for e in self.nmacs],
                "trajectories": {k: [list(s) for s in v] for k, v in self.trajectories.items()},
                "timing": self.timing}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


class _Fleet:
    """Per-agent tables, and which agents fly now, in BlueSky's aircraft order."""

    def __init__(self, plans: list[AgentPlan], scenario: Scenario, builder: ObservationBuilder,
                 actions: ActionSet):
        self.plans, self.actions = plans, actions
        # per action code: its speed steps, fixed speed change and altitude change
        self.steps = np.array([a.speed_steps for a in actions])
        self.speed_change = np.array([a.speed_change_mps for a in actions])
        self.climb = np.array([a.altitude_change_m for a in actions])
        self.index = {p.id: k for k, p in enumerate(plans)}
        self.route = np.array([builder.route_ids.index(p.route_id) for p in plans])
        self.chain = [[builder.wp_ids.index(w) for w in p.waypoints] for p in plans]
        self.desired = np.array([p.desired_speed_mps for p in plans])
        cfg = [scenario.configurations[p.config] for p in plans]
        self.vmin = np.array([c.min_speed_mps for c in cfg])
        self.vmax = np.array([c.max_speed_mps for c in cfg])
        self.accel = np.array([c.accel_mps2 for c in cfg])
        self.last_action = [actions.neutral] * len(plans)  # before the first decision
        self.had_nmac = np.zeros(len(plans), bool)
        self.locator = Locator(scenario.airspace)
        self.active: list[int] = []   # plan indices, BlueSky order

    def ids(self) -> list[str]:
        return [self.plans[k].id for k in self.active]

    def state(self, bs) -> FleetState:
        act = np.array(self.active, dtype=int)
        # BlueSky's route lacks the spawn waypoint, so its active index k is chain[k + 1]
        nxt = np.array([self.chain[k][bs.traf.ap.route[i].iactwp + 1] for i, k in enumerate(self.active)], int)
        t = bs.traf
        return FleetState(ids=self.ids(), route=self.route[act], next_wp=nxt,
                          config=[self.plans[k].config for k in self.active],
                          lat=t.lat.copy(), lon=t.lon.copy(), alt=t.alt.copy(), hdg=t.hdg.copy(),
                          tas=t.tas.copy(), gs_north=t.gsnorth.copy(), gs_east=t.gseast.copy(),
                          desired=self.desired[act], last_action=[self.last_action[k] for k in self.active],
                          had_nmac=self.had_nmac[act])


def run_episode(scenario: Scenario, seed: int,
                policy: Policy | Mapping[str, Policy] | Callable[[str], Policy] | None,
                record_observations: bool = False, progress: Progress | None = None) -> EpisodeResult:
    """Fly one episode of `scenario` drawn by `seed`.

    `policy`: one Policy for every agent, a mapping agent id -> Policy, or a callable
    agent id -> Policy (agent ids come from `draw_agents(scenario, seed)`). None flies
    open loop (no observations, no decisions: drones keep their spawn speed), the
    benchmark's BlueSky-only baseline. The actions mean what the policies' rule spec
    declares (a policy's `actions`; every policy that declares one must declare the same);
    a policy that declares none acts in the documented default vocabulary.
    """
    session.reset(scenario.sim.dt_s)
    import bluesky as bs

    sim = scenario.sim
    plans = draw_agents(scenario, seed)
    policies = {p.id: policy_for(policy, p.id) for p in plans} if policy is not None else {}
    for pol in {id(p): p for p in policies.values()}.values():
        interval = getattr(pol, "decision_interval_s", None)
        if interval is not None and abs(interval - sim.decision_interval_s) > 1e-9:
            raise ValueError(f"policy {pol.name!r} decides every {interval:g} s but the scenario's "
                             f"decision_interval_s is {sim.decision_interval_s:g} s")
    actions = _vocabulary(policies.values())
    policy_name = {p.id: (policies[p.id].name if policies else "open-loop") for p in plans}
    result = EpisodeResult(scenario.name, scenario.digest, seed, plans,
                           {p.id: AgentOutcome(p.id, p.route_id, p.config, policy_name[p.id], p.spawn_time_s)
                            for p in plans})
    builder = ObservationBuilder(scenario)
    monitor = NmacMonitor(sim.nmac_horizontal_m.value, sim.nmac_vertical_m.value)
    fleet = _Fleet(plans, scenario, builder, actions)
    timing = dict.fromkeys(("bluesky_s", "observe_s", "policy_s", "nmac_s"), 0.0)
    wall0 = time.perf_counter()
    next_plan, step, left = 0, 0, 0
    while True:
        now = float(bs.sim.simt)
        while next_plan < len(plans) and plans[next_plan].spawn_time_s <= now + 1e-9:
            _spawn(bs, fleet, next_plan, scenario, result, now)
            next_plan += 1
        if step % sim.decision_steps == 0:
            if policies and fleet.active:
                _decide(bs, fleet, policies, builder, step, now, sim.decision_interval_s,
                        record_observations, result, timing)
            if progress:
                progress(now, len(fleet.active), left)
        t0 = time.perf_counter()
        bs.sim.step()
        timing["bluesky_s"] += time.perf_counter() - t0
        step += 1
        if float(bs.sim.simt) <= now:
            raise RuntimeError(f"BlueSky's clock is stuck at {now} s")
        now = float(bs.sim.simt)
        t0 = time.perf_counter()
        _record(bs, fleet, builder, monitor, policy_name, now, result, sim.on_nmac == "remove")
        left += _exits(bs, fleet, now, result)
        timing["nmac_s"] += time.perf_counter() - t0
        if next_plan == len(plans) and not fleet.active:
            result.ended_by = "all exited"
            break
        if now >= sim.time_cap_s - 1e-9:
            result.ended_by = "time cap"
            break
    result.sim_time_s = now
    timing["wall_s"] = time.perf_counter() - wall0
    result.timing = timing
    return result


def _vocabulary(policies) -> ActionSet:
    declared = [a for a in {id(p): getattr(p, "actions", None) for p in policies}.values() if a is not None]
    for other in declared[1:]:
        check_vocabulary(declared[0], other, "two policies of one episode")
    return declared[0] if declared else default_action_set()


def _spawn(bs, fleet: _Fleet, k: int, scenario: Scenario, result: EpisodeResult, now: float) -> None:
    plan = fleet.plans[k]
    for line in spawn_commands(plan, scenario):
        session.command(line)
    i = bs.traf.ntraf - 1
    route = bs.traf.ap.route[i]
    want = [(round(w.lat, 6), round(w.lon, 6)) for w in map(scenario.airspace.waypoints.get, plan.waypoints[1:])]
    got = [(round(la, 6), round(lo, 6)) for la, lo in zip(route.wplat, route.wplon)]
    if bs.traf.id[i] != plan.id or got != want:
        raise RuntimeError(f"BlueSky did not take {plan.id}'s route {plan.waypoints}: {got}")
    bs.traf.perf.declare(i, fleet.vmin[k], fleet.vmax[k], fleet.accel[k])
    fleet.active.append(k)
    result.trajectories[plan.id] = [(now, float(bs.traf.lat[i]), float(bs.traf.lon[i]),
                                     float(bs.traf.alt[i]), float(bs.traf.tas[i]))]


def _decide(bs, fleet: _Fleet, policies: dict[str, Policy], builder: ObservationBuilder, step: int,
            now: float, interval: float, record: bool, result: EpisodeResult, timing: dict) -> None:
    t0 = time.perf_counter()
    state = fleet.state(bs)
    observations = builder.build(state)
    t1 = time.perf_counter()
    actions: list[str | None] = [None] * len(observations)
    groups: dict[int, list[int]] = {}
    for i, agent in enumerate(state.ids):
        groups.setdefault(id(policies[agent]), []).append(i)
    for rows in groups.values():
        pol = policies[state.ids[rows[0]]]
        got = pol.act([observations[i] for i in rows])
        if len(got) != len(rows):
            raise ValueError(f"policy {pol.name!r} returned {len(got)} actions for {len(rows)} observations")
        for i, a in zip(rows, got):
            if a not in fleet.actions:
                raise ValueError(f"policy {pol.name!r} returned {a!r}, not one of {list(fleet.actions.names)} "
                                 f"({fleet.actions.file})")
            actions[i] = a
    t2 = time.perf_counter()
    act = np.array(fleet.active, dtype=int)
    code = np.array([fleet.actions.index(a) for a in actions], dtype=int)
    delta = speed_delta(fleet.steps[code], fleet.speed_change[code], fleet.accel[act], interval)
    target = np.where(delta == 0, state.tas, np.clip(state.tas + delta, fleet.vmin[act], fleet.vmax[act]))
    from bluesky.tools import aero
    bs.traf.ap.selspdcmd(np.arange(len(act)), aero.vtas2cas(target, state.alt))
    climbing = np.flatnonzero(fleet.climb[code])
    if len(climbing):  # ALT: only these drones leave their route's altitude (it switches VNAV off)
        alt = np.maximum(state.alt[climbing] + fleet.climb[code[climbing]], 0.0)
        bs.traf.ap.selaltcmd(climbing, alt)
        result.altitude_commands.extend((now, state.ids[i], a) for i, a in zip(climbing.tolist(), alt.tolist()))
    for i, k in enumerate(fleet.active):
        fleet.last_action[k] = actions[i]
    reasons: list = [None] * len(observations)
    for rows in groups.values():
        got = getattr(policies[state.ids[rows[0]]], "last_reasons", None)
        if got is not None and len(got) == len(rows):
            for i, r in zip(rows, got):
                reasons[i] = r
    for agent, a, o, r in zip(state.ids, actions, observations, reasons):
        first = o.intruders[0] if o.intruders else None
        result.decisions.setdefault(agent, []).append(Decision(
            now, a, r[0] if r else None, r[1] if r else None, first.id if first else None,
            round(first.distance_m, 1) if first else None))
    result.speed_commands.extend(zip([now] * len(act), state.ids, target.tolist(), state.alt.tolist()))
    if record:
        result.observations.extend((step, now, a, o) for a, o in zip(state.ids, observations))
        result.actions.extend(actions)
    timing["observe_s"] += (t1 - t0) + (time.perf_counter() - t2)
    timing["policy_s"] += t2 - t1


def _record(bs, fleet: _Fleet, builder: ObservationBuilder, monitor: NmacMonitor, policy_name: dict,
            now: float, result: EpisodeResult, remove: bool) -> None:
    t = bs.traf
    ids = fleet.ids()
    for i, agent in enumerate(ids):
        result.trajectories[agent].append((now, float(t.lat[i]), float(t.lon[i]), float(t.alt[i]), float(t.tas[i])))
    if len(ids) < 2:
        return
    hit: set[str] = set()
    for event in monitor.update(now, ids, builder.pair_distances(t.lat, t.lon), t.alt, policy_name):
        routes = tuple(result.outcomes[a].route_id for a in event.agents)
        result.nmacs.append(event.with_forensics(
            forensics(now, event.agents, routes, fleet.locator, result.trajectories, result.decisions)))
        for agent in event.agents:
            result.outcomes[agent].had_nmac = True
            fleet.had_nmac[fleet.index[agent]] = True
        hit.update(event.agents)
    if hit and remove:
        gone = [i for i, agent in enumerate(ids) if agent in hit]
        for i in gone:
            out = result.outcomes[ids[i]]
            out.removed, out.exit_time_s, out.flight_time_s = True, now, now - out.spawn_time_s
        _delete(bs, fleet, gone)


def _exits(bs, fleet: _Fleet, now: float, result: EpisodeResult) -> int:
    """Delete the drones that passed their last waypoint (BlueSky then switches LNAV off)."""
    done = np.flatnonzero(~bs.traf.swlnav[:len(fleet.active)])
    if not len(done):
        return 0
    for i in done.tolist():
        out = result.outcomes[fleet.plans[fleet.active[i]].id]
        out.completed, out.exit_time_s = True, now
        out.flight_time_s = now - out.spawn_time_s
    _delete(bs, fleet, done.tolist())
    return len(done)


def _delete(bs, fleet: _Fleet, rows: list[int]) -> None:
    """Delete BlueSky aircraft `rows` (indices in its order) and drop them from the active fleet."""
    bs.traf.delete(rows)
    gone = set(rows)
    fleet.active = [k for i, k in enumerate(fleet.active) if i not in gone]
    if bs.traf.id != fleet.ids():
        raise RuntimeError("BlueSky's aircraft order diverged from the episode's")
