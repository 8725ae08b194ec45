"""Decisions per second of the rule engines, beside a hand-written if/else of the same policy.

    python benchmarks/rules.py                       # 100,000 random observations, every backend
    python benchmarks/rules.py --durable-soak 1000000  # durable_rules over 1M decisions: rate and RSS
    python benchmarks/rules.py --markdown /tmp/bench_rules.md

Backends, all on the same observations (pydantic Observation objects), in one run:
* handwritten: Appendix A as plain Python if/else on the objects (the baseline, ratio 1.0);
* native scalar: `Engine.decide` per observation;
* native batch: `Engine.decide_batch` (objects -> numpy columns -> decisions);
* native columns: `Engine.decide_columns` on prebuilt columns (what a columnar dataset feeds);
* durable: `DurableEngine.decide` per observation.
Every backend's decisions are checked against the hand-written loop before timing counts.
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from toolkit.rules import load_engine  # noqa: E402
from toolkit.rules.codegen import batch_inputs, coin_value  # noqa: E402
from toolkit.spec.observation import Observation  # noqa: E402

SPEC = ROOT / "rulespecs" / "deconfliction.yaml"


# ---- the policy by hand (Appendix A, the shipped spec's parameters) -------------------------
def handwritten(observations, safe: float, collision: float, dt: float, seed: int = 0) -> list[tuple[str, str]]:
    """(action, rule id) for each observation, written directly from Appendix A."""
    out = []
    append = out.append
    for obs in observations:
        o, intruders = obs.ownship, obs.intruders
        v = o.speed_mps
        near = o.dist_to_next_wpt_m <= safe
        threat = ahead = False
        ahead_same = False
        for i in intruders:
            if i.distance_m <= safe:
                threat = True
                if i.ahead:
                    ahead = True
                    if i.same_route:
                        ahead_same = True
        if near:
            if intruders and intruders[0].distance_m <= collision:
                w = intruders[0].speed_mps
                if v > w:
                    action, rule = "accelerate", "near_collision_faster"
                elif v < w:
                    action, rule = "decelerate", "near_collision_slower"
                elif coin_value(seed, o.id, intruders[0].id):
                    action, rule = "accelerate", "near_collision_tie_go"
                else:
                    action, rule = "decelerate", "near_collision_tie_yield"
            elif ahead_same:
                action, rule = "decelerate", "near_threat_ahead_same_route"
            elif ahead:
                action, rule = "decelerate", "near_threat_ahead_other_route"
            else:
                action, rule = "accelerate", "near_clear"
        elif not threat:
            if v < o.desired_speed_mps:
                action, rule = "accelerate", "far_clear_slow"
            else:
                action, rule = "hold", "far_clear_cruise"
        elif ahead:
            action, rule = "decelerate", "far_threat_ahead"
        else:
            action, rule = "accelerate", "far_threat_behind"
        if action == "accelerate" and v + o.accel_mps2 * dt > o.max_speed_mps:
            action = "hold"
        elif action == "decelerate" and v - o.accel_mps2 * dt < o.min_speed_mps:
            action = "hold"
        append((action, rule))
    return out


# ---- random observations --------------------------------------------------------------------
AIRCRAFT = [("Google Wing Hummingbird", "X", 0.0, 30.12, 1.02, 25.0),
            ("Amazon Prime Air - MK30", "Y", 0.0, 44.88, 1.71, 33.44)]


def random_observations(n: int, seed: int = 0) -> list[Observation]:
    """Observations spread over every rule: distances across the 150/400 m thresholds,
    speeds across the desired speed and the speed limits, ties for the coin."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        typ, cfg, vmin, vmax, acc, desired = AIRCRAFT[rng.integers(2)]
        speed = float(rng.choice([desired, rng.uniform(vmin, vmax)]))
        own = {"id": f"A{k % 500:03d}", "type": typ, "config": cfg, "lat": 33.15, "lon": -96.82, "alt_m": 121.92,
               "heading_deg": float(rng.uniform(0, 360)), "speed_mps": speed, "min_speed_mps": vmin,
               "max_speed_mps": vmax, "accel_mps2": acc, "desired_speed_mps": desired, "route_id": "R1",
               "next_wpt_id": "WP4", "next_wpt_type": "Intersection",
               "dist_to_next_wpt_m": float(rng.uniform(0, 1200)), "sensing_range_m": 1000.0,
               "last_action": "hold", "had_nmac": False}
        intruders = []
        for j in range(int(rng.integers(0, 3))):
            ityp, icfg, _, ivmax, _, _ = AIRCRAFT[rng.integers(2)]
            intruders.append({
                "id": f"B{rng.integers(1000):03d}", "type": ityp, "config": icfg, "lat": 33.151, "lon": -96.82,
                "alt_m": 121.92, "heading_deg": 20.0,
                "speed_mps": speed if rng.random() < 0.2 else float(rng.uniform(0, ivmax)),
                "route_id": "R1" if rng.random() < 0.5 else "R2", "next_wpt_id": "WP4", "next_wpt_type": "Merge",
                "dist_to_next_wpt_m": float(rng.uniform(0, 1200)), "last_action": "hold",
                "distance_m": float(rng.uniform(0, 1000)),
                "time_to_collision_s": None if rng.random() < 0.3 else float(rng.uniform(0, 120)),
                "same_route": bool(rng.random() < 0.5), "ahead": bool(rng.random() < 0.5)})
        intruders.sort(key=lambda i: i["distance_m"])
        out.append(Observation.model_validate({"ownship": own, "intruders": intruders}))
    return out


# ---- measuring ------------------------------------------------------------------------------
def rss_mib() -> float:
    try:
        import psutil
        return psutil.Process().memory_info().rss / 2**20
    except ImportError:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    return float("nan")


def best_of(fn, repeat: int):
    """Fastest of `repeat` runs with the garbage collector off, as timeit does (a collection
    just before a run also hands freed arenas back, and every backend then pays page faults)."""
    best, result = float("inf"), None
    gc.collect()
    gc.disable()
    try:
        for _ in range(repeat):
            t = time.perf_counter()
            result = fn()
            best = min(best, time.perf_counter() - t)
    finally:
        gc.enable()
    return best, result


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        from importlib.metadata import version
        durable = version("durable-rules")
    except Exception:
        durable = "not installed"
    load = "/".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    return (f"{cpu}, {os.cpu_count()} cores visible, {platform.system()} {platform.release()}, load average "
            f"{load} at the end; Python {platform.python_version()}, numpy {np.__version__}, durable-rules {durable}")


def run_backends(n: int, seed: int, repeat: int, with_durable: bool) -> list[tuple[str, float, int]]:
    native = load_engine(SPEC, seed=seed)
    P = native.parameters
    t = time.perf_counter()
    obs = random_observations(n, seed)
    print(f"{n} observations generated in {time.perf_counter() - t:.1f} s", flush=True)
    args = (P["safe_distance_m"], P["collision_distance_m"], P["decision_interval_s"], seed)

    rows = []
    t_hand, expected = best_of(lambda: handwritten(obs, *args), repeat)
    rows.append(("hand-written if/else (baseline)", t_hand, n))

    def check(name, pairs):
        bad = sum(1 for got, want in zip(pairs, expected) if got != want)
        if bad:
            raise SystemExit(f"{name}: {bad} of {n} decisions differ from the hand-written policy")

    t_scalar, ds = best_of(lambda: [native.decide(o) for o in obs], 1)
    check("native scalar", [(d.action, d.rule_id) for d in ds])
    rows.append(("native scalar (`decide` per observation)", t_scalar, n))

    t_batch, ds = best_of(lambda: native.decide_batch(obs), repeat)
    check("native batch", [(d.action, d.rule_id) for d in ds])
    rows.append(("native batch from objects (`decide_batch`)", t_batch, n))

    if hasattr(native, "decide_columns"):
        t_cols, cols = best_of(lambda: batch_inputs(obs, native.fields), 1)
        rows.append(("  of which objects -> the spec's columns (`batch_inputs`)", t_cols, n))
        t_dec, res = best_of(lambda: native.decide_columns(*cols), repeat)
        check("native columns", [(d.action, d.rule_id) for d in native.decode(res)])
        rows.append(("native batch from columns (`decide_columns`)", t_dec, n))

    if with_durable:
        durable = load_engine(SPEC, seed=seed, engine="durable")
        t_dur, ds = best_of(lambda: [durable.decide(o) for o in obs], 1)
        check("durable", [(d.action, d.rule_id) for d in ds])
        rows.append(("durable_rules (`DurableEngine.decide` per observation)", t_dur, n))
        durable.close()
    return rows, t_hand


def table(rows, t_hand) -> str:
    lines = ["| backend | decisions/s | vs hand-written |", "|---|---:|---:|"]
    for name, t, n in rows:
        lines.append(f"| {name} | {n / t:,.0f} | {t_hand / t:.2f}x |")
    return "\n".join(lines)


def soak(total: int, seed: int, every: int) -> str:
    """Durable decisions in one engine, cycling over 10,000 observations, each checked."""
    native = load_engine(SPEC, seed=seed)
    durable = load_engine(SPEC, seed=seed, engine="durable")
    pool = random_observations(10_000, seed + 1)
    expected = native.decide_batch(pool)
    lines = ["| decisions | rate over the interval (decisions/s) | RSS (MiB) |", "|---:|---:|---:|"]
    start_rss = rss_mib()
    lines.append(f"| 0 | | {start_rss:.1f} |")
    print(lines[0] + "\n" + lines[1] + "\n" + lines[2], flush=True)
    done, t0, t = 0, time.perf_counter(), time.perf_counter()
    peak = start_rss
    while done < total:
        chunk = min(every, total - done)
        for k in range(chunk):
            i = (done + k) % len(pool)
            if durable.decide(pool[i]) != expected[i]:
                raise SystemExit(f"durable decision {done + k} differs from native")
        done += chunk
        now = time.perf_counter()
        rss = rss_mib()
        peak = max(peak, rss)
        lines.append(f"| {done:,} | {chunk / (now - t):,.0f} | {rss:.1f} |")
        print(lines[-1], flush=True)
        t = now
    elapsed = time.perf_counter() - t0
    durable.close()
    summary = (f"{total:,} durable decisions in {elapsed:.1f} s ({total / elapsed:,.0f}/s overall), every one equal "
               f"to native; RSS {start_rss:.1f} MiB after warm-up -> {rss:.1f} MiB at the end (peak {peak:.1f} MiB).")
    print(summary)
    return summary + "\n\n" + "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-n", type=int, default=100_000, help="observations (default 100,000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=10, help="best of this many runs for the fast paths")
    ap.add_argument("--no-durable", action="store_true", help="skip the durable_rules backend")
    ap.add_argument("--durable-soak", type=int, metavar="N", help="instead, run N durable decisions "
                    "reporting rate and RSS at intervals")
    ap.add_argument("--every", type=int, default=None, help="soak report interval (default N/10)")
    ap.add_argument("--markdown", type=Path, help="append a Markdown section with the figures to this file")
    a = ap.parse_args(argv)
    command = "python benchmarks/rules.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if a.durable_soak:
        body = soak(a.durable_soak, a.seed, a.every or max(a.durable_soak // 10, 1))
        title = f"durable_rules soak, {a.durable_soak:,} decisions"
    else:
        rows, t_hand = run_backends(a.n, a.seed, a.repeat, not a.no_durable)
        body = table(rows, t_hand)
        print(body)
        title = f"Rule engines, {a.n:,} random observations"
    if a.markdown:
        section = f"### {title}\n\nMachine: {machine()}\n\nCommand: `{command.strip()}`\n\n{body}\n\n"
        with open(a.markdown, "a") as fh:
            fh.write(section)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
