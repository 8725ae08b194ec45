"""Build a dataset spec end to end and print the per-stage breakdown and peak memory.

    python benchmarks/build_dataset.py [SPEC] [--workers N]

The baseline is the paper's own rate: over 38K samples in under 10 minutes (~63 samples/s).
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

from toolkit.dataset.build import build

ROOT = Path(__file__).resolve().parents[1]
PAPER_RATE = 38_000 / 600


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("spec", nargs="?", default=str(ROOT / "experiments" / "datasets" / "paper.yaml"))
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-build-"))
    try:
        t0 = time.perf_counter()
        result = build(args.spec, out=out / "ds", workers=args.workers, progress=False)
        wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(out, ignore_errors=True)
    n = sum(result.counts.values())
    rss = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
              resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024
    print(f"spec: {args.spec}")
    print(f"samples: {n}  ({result.counts})  episodes: {result.simulated}")
    print(f"wall: {wall:.1f} s  rate: {n / wall:.0f} samples/s  = {n / wall / PAPER_RATE:.1f}x the paper's "
          f"{PAPER_RATE:.0f} samples/s")
    print("stage breakdown (s):")
    for stage in ("check_s", "simulate_s", "read_s", "label_s", "render_s", "write_s"):
        print(f"  {stage[:-2]:<10} {result.timing.get(stage, 0.0):8.2f}")
    print(f"peak RSS (largest single process): {rss:.0f} MiB")


if __name__ == "__main__":
    main()
