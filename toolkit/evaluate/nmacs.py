"""`toolkit evaluate nmacs`: the NMACs of a closed-loop run or a `simulate` JSON, by place and by rule.

Reads the forensics every NMAC event carries (toolkit.sim.forensics): from a closed-loop
output folder (its episodes.jsonl) or a `toolkit simulate --out` JSON. Prints the NMACs by
location class and nearest waypoint, by the rule that last decided each side (and by the
pair of rules), and a line per NMAC; `plot_encounters` draws each encounter zoomed in: both
tracks over the last 60 s before it, coloured by the action in force.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

from toolkit.evaluate.models import EvaluationError
from toolkit.sim.forensics import DEG_M, last_rule, summarize

PALETTE = ("#1f77b4", "#7f7f7f", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf")
NO_ACTION = "#d62728"   # before a drone's first decision


def action_colours(events: list[dict[str, Any]]) -> dict[str | None, str]:
    """A colour per action the tracks carry, in order of first appearance (the actions are the
    rule spec's, whatever their names)."""
    seen = dict.fromkeys(p[3] for e in events for a in e["agents"] for p in e["tracks"][a] if p[3] is not None)
    return {**{a: PALETTE[k % len(PALETTE)] for k, a in enumerate(seen)}, None: NO_ACTION}


def load_nmacs(path: str | Path) -> list[dict[str, Any]]:
    """NMAC events, each tagged with its source (model, scenario, episode or seed)."""
    path = Path(path)
    if path.is_dir():
        episodes = path / "episodes.jsonl"
        if not episodes.is_file():
            raise EvaluationError(f"{path} is not a closed-loop output folder (no episodes.jsonl)")
        events = []
        for n, line in enumerate(episodes.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise EvaluationError(f"{episodes}:{n}: not JSON: {exc.msg}") from None
            if rec.get("error"):
                continue
            if "nmacs" not in rec:
                raise EvaluationError(f"{episodes}:{n}: nmacs: missing (a run from before NMAC forensics)")
            src = f"{rec.get('model')} {rec.get('scenario')} ep{rec.get('episode')}"
            events += [{**e, "source": src} for e in rec["nmacs"]]
        return events
    if not path.is_file():
        raise EvaluationError(f"{path} does not exist")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise EvaluationError(f"{path}:{exc.lineno}: not JSON: {exc.msg}") from None
    if not isinstance(data, dict) or not isinstance(data.get("nmacs"), list):
        raise EvaluationError(f"{path}: nmacs: missing (expected a `toolkit simulate --out` JSON)")
    summary = data.get("summary", {})
    src = f"{summary.get('scenario')} seed {summary.get('seed')}"
    for k, e in enumerate(data["nmacs"]):
        if "location" not in e:
            raise EvaluationError(f"{path}: nmacs[{k}]: no forensics (a run from before NMAC forensics)")
    return [{**e, "source": src} for e in data["nmacs"]]


def report(events: list[dict[str, Any]]) -> str:
    s = summarize(events)
    lines = [f"{s['nmacs']} NMACs"]
    for title, key in (("by location", "by_location"), ("by location and nearest waypoint", "by_waypoint"),
                       ("by the rule that last decided each side (2 per NMAC)", "by_rule"),
                       ("by the pair of last-deciding rules", "by_rule_pair")):
        lines.append(f"\n{title}:")
        lines += [f"  {n:4d}  {k}" for k, n in s[key].items()]
    lines.append("\nevery NMAC:")
    for e in events:
        a, b = e["agents"]
        lines.append(f"  {e['source']} t={e['time_s']:.0f}s {a}({e['routes'][0]}, {last_rule(e, a)}) - "
                     f"{b}({e['routes'][1]}, {last_rule(e, b)}) {e['location']} {e['nearest_wpt']} "
                     f"({e['nearest_wpt_m']:.0f} m) d={e['distance_m']:.0f} m")
    return "\n".join(lines)


def plot_encounters(events: list[dict[str, Any]], folder: str | Path) -> list[Path]:
    """One PNG per NMAC: both tracks over the last 60 s, km from the NMAC midpoint, coloured
    by action, the last decisions of each side in the legend. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from toolkit.files import write_atomic

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    colours = action_colours(events)
    for k, e in enumerate(events):
        tracks = e["tracks"]
        ends = [tracks[a][-1] for a in e["agents"]]
        lat0, lon0 = (ends[0][1] + ends[1][1]) / 2, (ends[0][2] + ends[1][2]) / 2
        c = math.cos(math.radians(lat0))
        fig, ax = plt.subplots(figsize=(6, 6))
        for a, marker in zip(e["agents"], ("o", "s")):
            pts = tracks[a]
            xy = [((p[2] - lon0) * DEG_M * c / 1000, (p[1] - lat0) * DEG_M / 1000, p[3]) for p in pts]
            for (x0, y0, act), (x1, y1, _) in zip(xy, xy[1:]):
                ax.plot([x0, x1], [y0, y1], color=colours.get(act, NO_ACTION), lw=2.5)
            ax.scatter([xy[0][0]], [xy[0][1]], marker=marker, facecolor="none", edgecolor="k", s=40, zorder=3)
            ax.scatter([xy[-1][0]], [xy[-1][1]], marker=marker, color="k", s=40, zorder=3,
                       label=f"{a} ({e['routes'][e['agents'].index(a)]}): {last_rule(e, a)}")
        for act, col in colours.items():
            if act:
                ax.plot([], [], color=col, lw=2.5, label=act)
        ax.add_patch(plt.Circle((0, 0), 0.075, fill=False, ls="--", color="r"))
        ax.set_aspect("equal")
        ax.set_xlabel("east (km from the NMAC)")
        ax.set_ylabel("north (km from the NMAC)")
        ax.set_title(f"{e['source']}, t = {e['time_s']:.0f} s: {e['location']} {e['nearest_wpt']} "
                     f"({e['nearest_wpt_m']:.0f} m)\nlast 60 s; hollow = start, filled = NMAC", fontsize=9)
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        path = folder / f"nmac_{k:03d}_{'_'.join(e['agents'])}.png"
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        plt.close(fig)
        write_atomic(path, buf.getvalue())
        written.append(path)
    return written
