"""NMAC forensics: where an NMAC happened in the declared airspace, and what each side last decided.

Every NMAC event carries, from the moment the pair entered the NMAC cylinder:
- location: the class of the place, read off the airspace: `merge` or `intersection` when
  the pair's midpoint is within the airspace's `bottleneck_radius_m` of a waypoint of that
  type, `spawn` when it is within that radius of a route's first waypoint (a drone
  spawning onto traffic), `exit` likewise of a last waypoint, else `route leg` (named by the
  leg of the first agent's route it lies on);
- nearest_wpt and its distance;
- both agents' routes and policies;
- each agent's last decisions before it (time, action, rule id, override id, the intruder it
  saw first and the distance to it), at most LAST_DECISIONS;
- both tracks over the last TRACK_S seconds with the action in force at each sample, so an
  encounter can be drawn from the event alone (`toolkit evaluate nmacs --plot`).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Iterable

from toolkit.spec.scenario import Airspace

LAST_DECISIONS = 5      # decisions of each agent kept with an event
TRACK_S = 60.0          # seconds of track kept with an event (the --plot window)
DEG_M = 6371000.0 * math.pi / 180.0


@dataclass(frozen=True)
class Decision:
    """One decision of one agent, as the loop logged it."""

    time_s: float
    action: str
    rule_id: str | None
    override_id: str | None
    intruder: str | None            # the intruder it saw first (intruders[0])
    separation_m: float | None      # its distance to that intruder

    def to_dict(self) -> dict[str, Any]:
        return {"time_s": self.time_s, "action": self.action, "rule_id": self.rule_id,
                "override_id": self.override_id, "intruder": self.intruder, "separation_m": self.separation_m}


class Locator:
    """Location classes of points in one airspace."""

    def __init__(self, airspace: Airspace):
        self.airspace = airspace
        self.radius = airspace.bottleneck_radius_m
        self.first = {c[0] for c in airspace.routes.values()}
        self.last = {c[-1] for c in airspace.routes.values()}
        self.cos = math.cos(math.radians(sum(w.lat for w in airspace.waypoints.values()) / len(airspace.waypoints)))

    def metres(self, lat: float, lon: float, wid: str) -> float:
        w = self.airspace.waypoints[wid]
        return math.hypot((lat - w.lat) * DEG_M, (lon - w.lon) * DEG_M * self.cos)

    def locate(self, lat: float, lon: float, route: str) -> dict[str, Any]:
        """{location, nearest_wpt, nearest_wpt_m, leg} of a point flown on `route`."""
        dist = {wid: self.metres(lat, lon, wid) for wid in self.airspace.waypoints}
        nearest = min(dist, key=dist.get)
        kind = self.airspace.waypoints[nearest].type
        leg = None
        if dist[nearest] <= self.radius and kind in ("Merge", "Intersection"):
            location = kind.lower()
        elif dist[nearest] <= self.radius and nearest in self.first:
            location = "spawn"
        elif dist[nearest] <= self.radius and nearest in self.last:
            location = "exit"
        else:
            location = "route leg"
            chain = self.airspace.routes[route]
            legs = list(zip(chain, chain[1:]))
            a, b = min(legs, key=lambda ab: dist[ab[0]] + dist[ab[1]])
            leg = f"{a}-{b}"
        return {"location": location, "nearest_wpt": nearest, "nearest_wpt_m": round(dist[nearest], 1), "leg": leg}


def action_at(decisions: list[Decision], t: float) -> str | None:
    """The action in force at time t: the last decision at or before t."""
    current = None
    for d in decisions:
        if d.time_s > t + 1e-9:
            break
        current = d.action
    return current


def forensics(time_s: float, agents: tuple[str, str], routes: tuple[str, str], locator: Locator,
              trajectories: dict[str, list], decisions: dict[str, list[Decision]]) -> dict[str, Any]:
    """The forensic fields of an NMAC event (see the module docstring)."""
    a, b = (trajectories[x][-1] for x in agents)
    where = locator.locate((a[1] + b[1]) / 2, (a[2] + b[2]) / 2, routes[0])
    last = {x: [d.to_dict() for d in decisions.get(x, []) if d.time_s <= time_s + 1e-9][-LAST_DECISIONS:]
            for x in agents}
    tracks = {x: [[s[0], s[1], s[2], action_at(decisions.get(x, []), s[0])]
                  for s in trajectories[x] if s[0] >= time_s - TRACK_S - 1e-9] for x in agents}
    return {**where, "routes": list(routes), "decisions": last, "tracks": tracks}


def last_rule(event: dict, agent: str) -> str:
    """The rule (and override) that last decided `agent` before the event; 'none' if it never decided."""
    ds = event.get("decisions", {}).get(agent) or []
    if not ds:
        return "none"
    d = ds[-1]
    rule = d.get("rule_id") or "(no rule: " + str(d.get("action")) + ")"
    return f"{rule}>{d['override_id']}" if d.get("override_id") else rule


def summarize(events: Iterable[dict]) -> dict[str, Any]:
    """Counts of NMACs by location class, nearest waypoint, the last-deciding rule of each side,
    and the pair of rules."""
    events = list(events)
    by_loc = Counter(e.get("location", "?") for e in events)
    by_wpt = Counter(f"{e.get('location', '?')} {e.get('nearest_wpt', '?')}" for e in events)
    by_rule: Counter = Counter()
    by_pair: Counter = Counter()
    for e in events:
        rules = [last_rule(e, x) for x in e["agents"]]
        by_rule.update(rules)
        by_pair[" + ".join(sorted(rules))] += 1
    return {"nmacs": len(events), "by_location": dict(by_loc.most_common()),
            "by_waypoint": dict(by_wpt.most_common()), "by_rule": dict(by_rule.most_common()),
            "by_rule_pair": dict(by_pair.most_common())}
