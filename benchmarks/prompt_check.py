"""`toolkit prompts check` (issue 16) on the shipped dataset spec, beside `rules check` of the
same rule spec in the same run (the single-observation analysis it extends to pairs).

    python benchmarks/prompt_check.py --repeat 3

Rows: the shipped spec (proven, the coin's share sampled), and the spec with the intruder
distance edge moved off its rule threshold (a counterexample pair, minimised and verified by
rendering and deciding both observations). Loading (the Plan: scenario, rules, descriptors,
templates) is timed apart. Target: the shipped spec within 10 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from toolkit.dataset.build import Plan  # noqa: E402
from toolkit.prompts.check import check, trace  # noqa: E402
from toolkit.rules.analysis import check as rules_check  # noqa: E402

SPEC = ROOT / "experiments" / "datasets" / "default.yaml"
CASES = [("shipped default.yaml", {}),
         ("intruder_distance.edges[1]=300", {"descriptor_overrides.intruder_distance.edges[1]": 300})]


def timed(fn, repeat: int):
    times, result = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return result, min(times), statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}; Python {platform.python_version()}")
    print("\n| spec | load (s) | trace (s) | prompts check min / median (s) | verdict | rules check (s) |")
    print("|---|---:|---:|---:|---|---:|")
    for name, overrides in CASES:
        plan, load_s, _ = timed(lambda: Plan(SPEC, overrides or None), 1)
        _, trace_s, _ = timed(lambda: trace(plan.renderer), args.repeat)
        report, best, median = timed(lambda: check(plan.engine, plan.renderer), args.repeat)
        _, rules_s, _ = timed(lambda: rules_check(plan.engine), args.repeat)
        verdict = report.status
        if report.coin:
            verdict += f", coin {report.coin.coin}/{report.coin.sampled} sampled prompts"
        print(f"| {name} | {load_s:.2f} | {trace_s:.2f} | {best:.2f} / {median:.2f} | {verdict} | {rules_s:.2f} |")


if __name__ == "__main__":
    main()
