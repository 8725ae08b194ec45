"""Simulated seconds per wall second of a 30-drone episode, with and without the policy in the loop.

    python benchmarks/simulate.py [--scenario experiments/scenarios/C.yaml] [--seeds 3] [--markdown FILE]

Three loops over the same seeds (scenario C: 6 routes x 5 drones = 30):
* open loop: BlueSky only, no observations or decisions (drones keep their spawn speed);
* constant speed: observations of every drone at every decision step, a policy that holds;
* rules: observations and the shipped rule spec (rulespecs/deconfliction.yaml).
Per loop: the wall time split into BlueSky stepping, observation building (plus applying
the actions), the policy, and the per-step bookkeeping (NMAC check, trajectories, exits).
The target: observation + rule policy under 25% of the loop time, an episode in a few seconds.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PHASES = ("bluesky_s", "observe_s", "policy_s", "nmac_s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default=str(ROOT / "experiments" / "scenarios" / "C.yaml"))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--markdown", default=None, help="also write the table as a BENCHMARKS.md section")
    args = ap.parse_args()

    from toolkit.sim import ConstantSpeedPolicy, load_scenario, rule_policy, run_episode, session

    t0 = time.perf_counter()
    session.start()
    start_s = time.perf_counter() - t0
    scenario = load_scenario(args.scenario)
    rules = rule_policy(ROOT / "rulespecs" / "deconfliction.yaml", scenario.sim.decision_interval_s)
    loops = {"open loop": None, "constant speed": ConstantSpeedPolicy(), "rules": rules}
    run_episode(scenario, 0, rules)  # warm-up: imports, caches
    rows = []
    for name, policy in loops.items():
        total = dict.fromkeys(PHASES + ("wall_s", "sim_s", "reset_s", "nmacs", "drones", "decisions"), 0.0)
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            result = run_episode(scenario, seed, policy)
            total["reset_s"] += time.perf_counter() - t0 - result.timing["wall_s"]
            for k in PHASES + ("wall_s",):
                total[k] += result.timing[k]
            total["sim_s"] += result.sim_time_s
            total["nmacs"] += len(result.nmacs)
            total["drones"] += len(result.outcomes)
            total["decisions"] += len(result.speed_commands)
        rows.append((name, total))

    lines = [f"### Simulation loop (`benchmarks/simulate.py`)", "",
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
             f"{platform.python_version()}; scenario {scenario.name} ({rows[0][1]['drones'] / args.seeds:.0f} drones), "
             f"dt {scenario.sim.dt_s:g} s, decisions every {scenario.sim.decision_interval_s:g} s, "
             f"{args.seeds} seeds per loop. BlueSky start-up in this process: {start_s:.1f} s.", "",
             "| loop | sim s / wall s | wall s / episode | BlueSky step | observe + apply | policy | "
             "NMAC + logging | other (spawns) | obs + policy share | decisions / s | NMACs / episode |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, t in rows:
        wall = t["wall_s"]
        other = wall - sum(t[k] for k in PHASES)
        share = lambda k: f"{100 * t[k] / wall:.0f}%"  # noqa: E731
        lines.append(f"| {name} | {t['sim_s'] / wall:.0f} | {wall / args.seeds:.2f} (+{t['reset_s'] / args.seeds:.2f} "
                     f"reset) | {share('bluesky_s')} | {share('observe_s')} | {share('policy_s')} | "
                     f"{share('nmac_s')} | {100 * other / wall:.0f}% | "
                     f"{100 * (t['observe_s'] + t['policy_s']) / wall:.0f}% | "
                     f"{t['decisions'] / max(t['observe_s'] + t['policy_s'], 1e-9):.0f} | "
                     f"{t['nmacs'] / args.seeds:.1f} |")
    lines += ["", "Shares are of the loop's wall time (BlueSky reset per episode shown apart). "
              "decisions / s: drone decisions per second of observation + policy time."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text)


if __name__ == "__main__":
    main()
