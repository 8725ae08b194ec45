"""Figure 3-style plot of an episode: routes, waypoints, drone tracks coloured by policy, NMACs."""

from __future__ import annotations

import math

from toolkit.sim.episode import EpisodeResult
from toolkit.spec.scenario import Scenario

# Figure 3 colours rule-based agents green and LLM agents pink; further policies follow tab10.
PALETTE = ["#2ca02c", "#e377c2", "#1f77b4", "#ff7f0e", "#9467bd", "#8c564b"]
MARKERS = {"Route": "o", "Merge": "s", "Intersection": "D"}


def plot_episode(result: EpisodeResult, scenario: Scenario, path, order: list[str] | None = None) -> None:
    """Save the plot to `path`; policies take PALETTE's colours in `order` (default: sorted names)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    airspace = scenario.airspace
    fig, ax = plt.subplots(figsize=(8, 8))
    active_routes = {p.route_id for p in result.plans}
    for rid, chain in airspace.routes.items():
        pts = [airspace.waypoints[w] for w in chain]
        on = rid in active_routes
        ax.plot([p.lon for p in pts], [p.lat for p in pts], color="0.55" if on else "0.85",
                lw=6 if on else 3, alpha=0.5, zorder=1, solid_capstyle="round")
        ax.annotate(rid, (pts[0].lon, pts[0].lat), textcoords="offset points", xytext=(-12, 8),
                    fontsize=8, color="0.3" if on else "0.7")
    for wid, w in airspace.waypoints.items():
        ax.scatter(w.lon, w.lat, marker=MARKERS[w.type], s=50, color="k", zorder=3)
        ax.annotate(wid, (w.lon, w.lat), textcoords="offset points", xytext=(6, -12), fontsize=8)
    present = {o.policy for o in result.outcomes.values()}
    names = [n for n in order or [] if n in present] + sorted(present - set(order or []))
    colour = {n: PALETTE[i % len(PALETTE)] for i, n in enumerate(names)}
    for agent, track in result.trajectories.items():
        pol = result.outcomes[agent].policy
        ax.plot([s[2] for s in track], [s[1] for s in track], color=colour[pol], lw=1.2, alpha=0.8, zorder=2)
    for name in names:
        ax.plot([], [], color=colour[name], label=f"{name} ({sum(o.policy == name for o in result.outcomes.values())})")
    if result.nmacs:
        where = [_position(result, e.agents[0], e.time_s) for e in result.nmacs]
        ax.scatter([p[1] for p in where], [p[0] for p in where], marker="x", color="red", s=40, zorder=4,
                   label=f"NMAC ({len(result.nmacs)})")
    for wtype, marker in MARKERS.items():
        ax.scatter([], [], marker=marker, color="k", label=f"{wtype} waypoint")
    mid_lat = sum(w.lat for w in airspace.waypoints.values()) / len(airspace.waypoints)
    ax.set_aspect(1 / math.cos(math.radians(mid_lat)))
    ax.set_xlabel("longitude (deg)")
    ax.set_ylabel("latitude (deg)")
    ax.set_title(f"{scenario.name}, seed {result.seed}: {len(result.outcomes)} drones, "
                 f"{len(result.nmacs)} NMACs, {result.sim_time_s:.0f} s")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _position(result: EpisodeResult, agent: str, t: float) -> tuple[float, float]:
    sample = min(result.trajectories[agent], key=lambda s: abs(s[0] - t))
    return sample[1], sample[2]
