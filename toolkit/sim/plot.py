"""Figure 3 of the paper: a traffic snapshot at one instant.

Drones flying at the instant are markers with a short trail (their last TRAIL_S seconds),
coloured by group (Figure 3: LLM agents pink, rule-based agents green; other policies follow
tab10), on the airspace's routes and labelled waypoints, in km east/north of the airspace's
centre. NMACs that happened up to the instant are red crosses. The default instant is the
one with the most drones in the air (the first such), so a snapshot shows the traffic.
"""

from __future__ import annotations

import math

from toolkit.files import write_figure
from toolkit.sim.episode import EpisodeResult
from toolkit.spec.scenario import Scenario

PALETTE = ["#2ca02c", "#e377c2", "#1f77b4", "#ff7f0e", "#9467bd", "#8c564b"]
MARKERS = {"Route": "o", "Merge": "s", "Intersection": "D"}
TRAIL_S = 30.0
DEG_M = 6371000.0 * math.pi / 180.0


def busiest_instant(result: EpisodeResult) -> float:
    """The first sample time with the most drones in the air."""
    count: dict[float, int] = {}
    for track in result.trajectories.values():
        for s in track:
            count[s[0]] = count.get(s[0], 0) + 1
    return min(count, key=lambda t: (-count[t], t)) if count else 0.0


def plot_episode(result: EpisodeResult, scenario: Scenario, path, order: list[str] | None = None,
                 at_s: float | None = None, group: dict[str, str] | None = None, title: str | None = None) -> float:
    """Save the snapshot to `path`; returns its instant. `group`: agent -> legend group (default:
    its policy); groups take PALETTE's colours in `order` (then sorted names)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    airspace = scenario.airspace
    lat0 = sum(w.lat for w in airspace.waypoints.values()) / len(airspace.waypoints)
    lon0 = sum(w.lon for w in airspace.waypoints.values()) / len(airspace.waypoints)
    cos0 = math.cos(math.radians(lat0))

    def km(lat, lon):
        return (lon - lon0) * DEG_M * cos0 / 1000, (lat - lat0) * DEG_M / 1000

    at = busiest_instant(result) if at_s is None else float(at_s)
    group = group or {a: o.policy for a, o in result.outcomes.items()}
    fig, ax = plt.subplots(figsize=(8, 8))
    active_routes = {p.route_id for p in result.plans}
    for rid, chain in airspace.routes.items():
        xy = [km(airspace.waypoints[w].lat, airspace.waypoints[w].lon) for w in chain]
        on = rid in active_routes
        # idle routes dashed, so scenarios that differ by their routes (A, B, C) differ at a glance
        ax.plot([p[0] for p in xy], [p[1] for p in xy], color="0.6" if on else "0.7", lw=5 if on else 1.5,
                ls="-" if on else (0, (4, 3)), alpha=0.6 if on else 0.9, zorder=1, solid_capstyle="round")
        ax.annotate(rid if on else f"{rid} (idle)", xy[0], textcoords="offset points", xytext=(-14, 8),
                    fontsize=9, color="0.2" if on else "0.65", weight="bold" if on else "normal")
    for wid, w in airspace.waypoints.items():
        x, y = km(w.lat, w.lon)
        ax.scatter(x, y, marker=MARKERS[w.type], s=45, color="k", zorder=3)
        ax.annotate(wid, (x, y), textcoords="offset points", xytext=(6, -12), fontsize=8)
    names = [n for n in order or [] if n in set(group.values())] + sorted(set(group.values()) - set(order or []))
    colour = {n: PALETTE[i % len(PALETTE)] for i, n in enumerate(names)}
    flying = {n: 0 for n in names}
    for agent, track in sorted(result.trajectories.items(), key=lambda kv: names.index(group[kv[0]])):
        trail = [s for s in track if at - TRAIL_S - 1e-9 <= s[0] <= at + 1e-9]
        if not trail or track[-1][0] < at - 1e-9:
            continue                     # not in the air at the instant
        pts = [km(s[1], s[2]) for s in trail]
        c = colour[group[agent]]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], color=c, lw=1.5, alpha=0.7, zorder=4)
        ax.scatter([pts[-1][0]], [pts[-1][1]], color=c, s=36, edgecolor="k", linewidth=0.5, zorder=5)
        flying[group[agent]] += 1
    for name in names:
        ax.scatter([], [], color=colour[name], edgecolor="k", linewidth=0.5, s=36,
                   label=f"{name}: {flying[name]} flying")
    so_far = [e for e in result.nmacs if e.time_s <= at + 1e-9]
    if so_far:
        where = [km(*_position(result, e.agents[0], e.time_s)) for e in so_far]
        ax.scatter([p[0] for p in where], [p[1] for p in where], marker="x", color="red", s=50, zorder=6,
                   label=f"NMACs so far ({len(so_far)})")
    for wtype, marker in MARKERS.items():
        ax.scatter([], [], marker=marker, color="k", label=f"{wtype} waypoint")
    ax.set_aspect("equal")
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    ax.set_title(title or f"Scenario {scenario.name}, seed {result.seed}: t = {at:.0f} s, "
                          f"{len(result.nmacs)} NMACs in the episode", fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    write_figure(fig, path, dpi=110)   # --plot x.svg: an SVG
    return at


def _position(result: EpisodeResult, agent: str, t: float) -> tuple[float, float]:
    sample = min(result.trajectories[agent], key=lambda s: abs(s[0] - t))
    return sample[1], sample[2]
