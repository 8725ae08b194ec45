"""`rules check` (the z3 decision procedure) on the shipped spec and a generated 30-rule spec, and
on a generated family of specs with planted defects beside the old sampling closure.

    python benchmarks/analysis.py                 # every section, 5 specs per defect kind
    python benchmarks/analysis.py --per-kind 10 --markdown /tmp/bench_analysis.md

Planted defects (each spec has exactly one; its parameters are seeded draws):
* overlap-mean: UNIQUE, two rules overlap only where the mean of two intruders' speeds passes a
  threshold while each speed stays under another (two fields move together);
* gap-difference: FIRST, a gap exactly where ownship speed minus the intruders' mean speed
  equals a threshold (a thin set of three fields);
* gap-sum: FIRST, a gap in a narrow band of a sum of three distances;
* overlap-string: UNIQUE, an overlap through `ownship.next_wpt_type == 'Merge'` and a route id;
* tie-reachable: UNIQUE, clean; a rule that holds only on two equal speeds. A finding here is
  spurious (the closure's "never holds" for a reachable rule).
A defect counts as found when the analysis reports it (its kind, naming its rules); every other
finding counts as spurious. Targets: the solver 100% found and 0 spurious; `rules check` on the
shipped spec <= 5 s, on the 30-rule spec <= 30 s.
"""

from __future__ import annotations

import argparse
import platform
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import sampling_closure  # noqa: E402  (the old algorithm, the baseline)

from toolkit.rules import load_engine  # noqa: E402
from toolkit.rules.analysis import check, table  # noqa: E402

SPEC = ROOT / "rulespecs" / "deconfliction.yaml"

MEAN = "(intruders[0].speed_mps + intruders[1].speed_mps) / 2"


def rule(id_, when, then="hold"):
    return {"id": id_, "when": when, "then": then}


def overlap_mean(rng):
    m = rng.uniform(15, 25)
    d = rng.uniform(3, 8)
    a, b = m - d, m + d + rng.uniform(0.01, 0.2)  # a thin band: s0 in (2m - b, a)
    fast = f"len(intruders) == 2 and {MEAN} > {m:.3f}"
    slow = f"len(intruders) == 2 and intruders[0].speed_mps < {a:.3f} and intruders[1].speed_mps < {b:.3f}"
    return "UNIQUE", [rule("fast_pair", fast, "decelerate"), rule("slow_lead", slow, "accelerate"),
                      rule("rest", f"not ({fast}) and not ({slow})")], ("overlap", "fast_pair", "slow_lead")


def gap_difference(rng):
    c = rng.randint(16, 64) / 8  # a double: a boundary the engine can hit exactly (README: reals and doubles)
    diff = f"ownship.speed_mps - {MEAN}"
    return "FIRST", [rule("ahead", f"len(intruders) == 2 and {diff} > {c}", "decelerate"),
                     rule("behind", f"len(intruders) == 2 and {diff} < {c}", "accelerate"),
                     rule("fewer", "len(intruders) < 2")], ("gap",)


def gap_sum(rng):
    t, w = rng.randint(4000, 12000) / 8, rng.choice([0.0, 0.5, 2.0])
    total = "ownship.dist_to_next_wpt_m + intruders[0].distance_m + intruders[1].distance_m"
    return "FIRST", [rule("close", f"len(intruders) == 2 and {total} < {t}", "decelerate"),
                     rule("far", f"len(intruders) == 2 and {total} > {t + w}", "accelerate"),
                     rule("fewer", "len(intruders) < 2")], ("gap",)


def overlap_string(rng):
    route = f"R{rng.randint(2, 9)}"
    merge, on_route = "ownship.next_wpt_type == 'Merge'", f"ownship.route_id == '{route}' and ownship.next_wpt_type != 'Route'"
    return "UNIQUE", [rule("merge", merge, "decelerate"), rule("route", on_route, "accelerate"),
                      rule("rest", f"not ({merge}) and not ({on_route})")], ("overlap", "merge", "route")


def tie_reachable(rng):
    k = rng.uniform(0, 3)
    tie = f"len(intruders) > 0 and ownship.speed_mps + {k:.3f} == intruders[0].speed_mps + {k:.3f}"
    return "UNIQUE", [rule("tie", tie, "decelerate"), rule("other", f"not ({tie})")], None


FAMILY = {"overlap-mean": overlap_mean, "gap-difference": gap_difference, "gap-sum": gap_sum,
          "overlap-string": overlap_string, "tie-reachable": tie_reachable}


def thirty_rules() -> dict:
    """A FIRST spec of 30 rules: distance bands to the waypoint, each split by threats and speed."""
    rules = []
    for k in range(29):
        lo, hi = 150 * k, 150 * (k + 1)
        band = f"ownship.dist_to_next_wpt_m >= {lo} and ownship.dist_to_next_wpt_m < {hi}"
        cond = f"{band} and (threat_ahead or ownship.speed_mps < ownship.desired_speed_mps - {k % 5})"
        rules.append(rule(f"band_{k}", cond, ["decelerate", "accelerate", "hold"][k % 3]))
    rules.append(rule("otherwise", "true"))
    return {"name": "thirty", "hit_policy": "FIRST", "actions": ["accelerate", "hold", "decelerate"],
            "parameters": {"safe_distance_m": {"value": 400, "unit": "m"}, "dt": {"value": 5, "unit": "s"}},
            "features": {"threat_ahead": "any(i.distance_m <= safe_distance_m and i.ahead for i in intruders)"},
            "rules": rules,
            "overrides": [rule("speed_limit", "action == 'accelerate' and "
                                              "ownship.speed_mps + ownship.accel_mps2 * dt > ownship.max_speed_mps")]}


def write(folder: Path, name: str, doc: dict) -> Path:
    p = folder / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def found(findings, planted) -> tuple[bool, int]:
    """(the planted defect is reported, how many other findings there are)."""
    hit = [f for f in findings if planted and f.kind == planted[0] and all(f"'{r}'" in f.message for r in planted[1:])]
    return bool(hit), len(findings) - len(hit)


def timed(fn, repeat=1):
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return out, statistics.median(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-kind", type=int, default=5, help="generated specs per defect kind")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples", type=int, default=sampling_closure.SAMPLES, help="the closure's random witnesses")
    ap.add_argument("--markdown", type=Path, help="also write the tables here")
    args = ap.parse_args(argv)
    lines = [f"Python {platform.python_version()}, {platform.machine()}, per-kind {args.per_kind}, seed {args.seed}", ""]

    engine = load_engine(SPEC)
    report, t_shipped = timed(lambda: check(engine), repeat=3)
    assert report.exit_code == 0, report.findings
    _, t_shipped_old = timed(lambda: sampling_closure.analyse(engine, args.samples))
    cpu = time.process_time()
    cells, t_table = timed(lambda: table(engine).cells)
    cpu = time.process_time() - cpu
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        big = load_engine(write(folder, "thirty", thirty_rules()))
        big_report, t_big = timed(lambda: check(big))
        _, t_big_old = timed(lambda: sampling_closure.analyse(big, args.samples))
        lines += ["| spec | rules | solver queries | z3 check (s) | target | sampling closure (s) |",
                  "|---|---|---|---|---|---|",
                  f"| shipped deconfliction.yaml | {len(engine.rule_ids)} | {report.queries} | {t_shipped:.2f} | <= 5 "
                  f"| {t_shipped_old:.2f} |",
                  f"| generated 30-rule | {len(big.rule_ids)} | {big_report.queries} | {t_big:.2f} | <= 30 "
                  f"| {t_big_old:.2f} |", "",
                  f"`rules table` on the shipped spec: {len(cells)} cells, proved, in {t_table:.2f} s "
                  f"({cpu:.2f} s CPU)", ""]

        rng = random.Random(args.seed)
        rows = []
        totals = {"solver": [0, 0, 0, 0.0], "closure": [0, 0, 0, 0.0]}  # found, planted, spurious, seconds
        for kind, make in FAMILY.items():
            per = {"solver": [0, 0, 0, 0.0], "closure": [0, 0, 0, 0.0]}
            for n in range(args.per_kind):
                policy, rules, planted = make(rng)
                used = {r["then"] for r in rules}
                doc = {"name": f"{kind}-{n}", "hit_policy": policy,
                       "actions": [a for a in ("accelerate", "hold", "decelerate") if a in used], "rules": rules}
                eng = load_engine(write(folder, f"{kind}-{n}", doc))
                for who, run in (("solver", lambda: check(eng).findings),
                                 ("closure", lambda: sampling_closure.analyse(eng, args.samples).findings)):
                    fs, seconds = timed(run)
                    ok, spurious = found(fs, planted)
                    for t in (per[who], totals[who]):
                        t[0] += ok
                        t[1] += planted is not None
                        t[2] += spurious
                        t[3] += seconds
            rows.append((kind, per))
        lines += ["| planted defect | specs | solver found | solver spurious | solver s/spec "
                  "| closure found | closure spurious | closure s/spec |", "|---|---|---|---|---|---|---|---|"]

        def cells(t, specs):
            share = f"{t[0]}/{t[1]}" if t[1] else "-"
            return f"{share} | {t[2]} | {t[3] / specs:.2f}"

        for kind, per in rows + [("all", totals)]:
            specs = args.per_kind * (len(FAMILY) if kind == "all" else 1)
            lines.append(f"| {kind} | {specs} | {cells(per['solver'], specs)} | {cells(per['closure'], specs)} |")
        s, c = totals["solver"], totals["closure"]
        lines += ["", f"found: solver {s[0] / s[1]:.0%}, sampling closure {c[0] / c[1]:.0%}; "
                      f"spurious findings: solver {s[2]}, closure {c[2]}"]
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")


if __name__ == "__main__":
    main()
