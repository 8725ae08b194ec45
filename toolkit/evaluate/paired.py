"""The paired comparison of a closed-loop A/B: every model against the first, episode by episode.

Every model of a closed-loop run flies the same traffic draws: episode k of every model has the
same seed, hence the same spawns (routes, times, configurations, speeds) and the same seats. So
two models are compared on the per-episode *difference* of a metric, which removes the traffic's
variance from the comparison: for each scenario and each later model B against the reference A
(the first model), the pairs are the episodes k that both flew without failing, with the same
seed, the same traffic fingerprint, the same seat setting (`--llm-agents`) and the same seats,
and where the metric is defined for both (flight time needs a successful agent in each). Models
with different seat settings are never paired (they fly different experiments), nor are
episodes whose traffic differs (that would be a seeding bug, reported as unpaired).

Per metric: the mean of B - A over the pairs and a 95% confidence interval by the paired
bootstrap (percentile interval of the mean of 10,000 resamples of the pairs, drawn by a seeded
generator, so the same run gives the same interval). A model against itself gives identical
episodes, every difference 0 and the interval [0, 0].
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

RESAMPLES = 10_000
CONFIDENCE = 0.95
METHOD = (f"paired bootstrap: percentile {CONFIDENCE:.0%} interval of the mean difference over "
          f"{RESAMPLES:,} resamples of the episode pairs")
# (record key, column title, scale from the record's unit to the table's)
METRICS = (("nmac_all", "Δ All NMACs/ep", 1.0), ("success_rate", "Δ SR", 1.0),
           ("mean_flight_time_s", "Δ Time (min)", 1 / 60))
PAIRING_KEYS = ("seed", "traffic", "llm_setting", "llm_ids")


def bootstrap_ci(diffs: Sequence[float], seed: int) -> tuple[float, float]:
    """The paired bootstrap's percentile interval of the mean of `diffs` (seeded)."""
    d = np.asarray(diffs, dtype=float)
    rng = np.random.default_rng(np.random.SeedSequence([seed, len(d), 0xB007]))
    means = d[rng.integers(0, len(d), size=(RESAMPLES, len(d)))].mean(axis=1)
    alpha = (1 - CONFIDENCE) / 2
    lo, hi = np.quantile(means, [alpha, 1 - alpha])
    return float(lo), float(hi)


def episode_pairs(reference: list[dict], other: list[dict]) -> tuple[list[tuple[dict, dict]], int]:
    """Episodes of two models that may be compared: (pairs by episode, episodes left unpaired)."""
    ref = {r["episode"]: r for r in reference if not r.get("error")}
    pairs, unpaired = [], 0
    for r in other:
        a = ref.get(r["episode"])
        if r.get("error") or a is None:
            continue
        if all(a.get(k) == r.get(k) for k in PAIRING_KEYS):
            pairs.append((a, r))
        else:
            unpaired += 1
    return sorted(pairs, key=lambda p: p[0]["episode"]), unpaired


def compare(reference: list[dict], other: list[dict], seed: int) -> dict[str, Any]:
    """B - A per metric over the paired episodes: mean, 95% CI, number of pairs."""
    pairs, unpaired = episode_pairs(reference, other)
    out: dict[str, Any] = {"episodes_paired": len(pairs), "episodes_unpaired": unpaired}
    for key, _, scale in METRICS:
        diffs = [scale * (b[key] - a[key]) for a, b in pairs if a.get(key) is not None and b.get(key) is not None]
        if diffs:
            lo, hi = bootstrap_ci(diffs, seed)
            out[key] = {"mean": float(np.mean(diffs)), "ci": [lo, hi], "pairs": len(diffs)}
        else:
            out[key] = {"mean": None, "ci": None, "pairs": 0}
    return out


def paired_comparison(records: list[dict], labels: list[str], settings: dict[str, Any], seed: int
                      ) -> dict[str, dict[str, dict]]:
    """{scenario: {model: comparison with `against`}} for every model after the first of its seat
    setting (`settings`: label -> --llm-agents), against that first model."""
    out: dict[str, dict[str, dict]] = {}
    for scen in dict.fromkeys(r["scenario"] for r in records):
        mine = {m: [r for r in records if r["scenario"] == scen and r["model"] == m] for m in labels}
        first: dict[Any, str] = {}
        out[scen] = {}
        for m in labels:
            ref = first.setdefault(settings[m], m)
            if ref != m:
                out[scen][m] = {"against": ref, **compare(mine[ref], mine[m], seed)}
    return out


def _cell(stat: dict, digits: int) -> str:
    if stat["mean"] is None:
        return "–"
    lo, hi = stat["ci"]
    return f"{_signed(stat['mean'], digits)} [{_signed(lo, digits)}, {_signed(hi, digits)}]"


def _signed(x: float, digits: int) -> str:
    text = f"{x:+.{digits}f}"
    return f"{0:+.{digits}f}" if float(text) == 0 else text   # never "-0.00"


def markdown(comparison: dict[str, dict[str, dict]]) -> str:
    """The paired table under Table 3 (empty when no model has a reference)."""
    rows = [(scen, m, c) for scen, by in comparison.items() for m, c in by.items()]
    if not rows:
        return ""
    head = "| Scen. | Model | vs | Pairs | " + " | ".join(t for _, t, _ in METRICS) + " |"
    lines = ["", f"Paired comparison (model - vs, on the same traffic draws, episode by episode; mean [95% CI], {METHOD}):",
             "", head, "|" + "---|" * (4 + len(METRICS))]
    for scen, m, c in rows:
        cells = [_cell(c[key], 2) for key, _, _ in METRICS]
        pairs = f"{c['episodes_paired']}" + (f" ({c['episodes_unpaired']} unpaired)" if c["episodes_unpaired"] else "")
        lines.append(f"| {scen} | {m} | {c['against']} | {pairs} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


__all__ = ["METHOD", "METRICS", "bootstrap_ci", "compare", "episode_pairs", "markdown",
           "paired_comparison"]
