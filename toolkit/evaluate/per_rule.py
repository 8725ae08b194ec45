"""Accuracy per deciding rule and per decision cell (`per_rule.{md,csv}` beside Table 2), and
the seeded stratified sample behind `evaluate offline --limit`.

Headline accuracy hides what a model never learnt: a split that is 80% Hold is answered 80%
right by a constant. Grouping the samples by the rule that labelled them (and by their cell
of `toolkit rules table`) shows which rules a model follows.
"""

from __future__ import annotations

import csv
import io
from collections import defaultdict
from typing import Any, Sequence

import numpy as np

from toolkit.files import write_figure


def stratified_indices(labels: Sequence[str], limit: int, seed: int = 0) -> list[int]:
    """`limit` row indices drawn without replacement, every label present (one row each first,
    the rest in proportion to the label's share, largest remainders first), in row order."""
    groups: dict[str, list[int]] = defaultdict(list)
    for i, y in enumerate(labels):
        groups[y].append(i)
    names = sorted(groups)
    if limit >= len(labels):
        return list(range(len(labels)))
    if limit < len(names):
        raise ValueError(f"--limit {limit} cannot hold one sample of each of the {len(names)} labels")
    sizes = np.array([len(groups[y]) for y in names], dtype=float)
    quota = np.ones(len(names), dtype=int)
    share = sizes / sizes.sum() * (limit - len(names))
    extra = np.minimum(np.floor(share).astype(int), sizes.astype(int) - 1)
    quota += extra
    order = sorted(range(len(names)), key=lambda k: (-(share[k] - np.floor(share[k])), names[k]))
    while quota.sum() < limit:   # largest remainders first, then anyone with rows left
        for k in order + sorted(range(len(names)), key=lambda k: names[k]):
            if quota.sum() < limit and quota[k] < sizes[k]:
                quota[k] += 1
    rng = np.random.default_rng(seed)
    picked = [i for k, y in enumerate(names) for i in rng.choice(groups[y], int(quota[k]), replace=False).tolist()]
    return sorted(picked)


def group_accuracy(keys: Sequence[str], predicted: Sequence[str | None], labels: Sequence[str],
                   weights: Sequence[int] | None = None) -> dict[str, dict]:
    """{group: {samples, correct, accuracy}} over the given group keys; `weights`: the samples
    each row stands for (see metrics.classification)."""
    out: dict[str, dict[str, Any]] = {}
    for k, p, y, w in zip(keys, predicted, labels, weights if weights is not None else [1] * len(labels)):
        g = out.setdefault(k, {"samples": 0, "correct": 0})
        g["samples"] += w
        g["correct"] += w * (p == y)
    for g in out.values():
        g["accuracy"] = g["correct"] / g["samples"]
    return out


def per_rule_tables(rows: list[dict], rules: Sequence[str], cells: Sequence[str] | None, labels: Sequence[str],
                    caption: str, weights: Sequence[int] | None = None) -> dict[str, str]:
    """Markdown and CSV of accuracy per rule (and per cell, with its rule) for every model row
    (each with `label` and `predicted`); `weights` as in group_accuracy."""
    rule_of_cell = dict(zip(cells, rules)) if cells is not None else {}
    by_rule = [group_accuracy(rules, r["predicted"], labels, weights) for r in rows]
    by_cell = [group_accuracy(cells, r["predicted"], labels, weights) for r in rows] if cells is not None else []
    models = [r["label"] for r in rows]
    rule_keys = sorted(by_rule[0], key=lambda k: (-by_rule[0][k]["samples"], k)) if rows else []
    cell_keys = sorted(by_cell[0], key=lambda k: (rule_of_cell[k], -by_cell[0][k]["samples"], k)) if by_cell else []

    def pct(g):
        return f"{100 * g['accuracy']:.1f}"

    md = [caption, "", "Accuracy (%) per deciding rule:", "", "| rule | samples | " + " | ".join(models) + " |",
          "|---|---:|" + "---:|" * len(models)]
    md += [f"| {k} | {by_rule[0][k]['samples']} | " + " | ".join(pct(t[k]) for t in by_rule) + " |" for k in rule_keys]
    if by_cell:
        md += ["", "Accuracy (%) per decision cell (the `cell` column of `toolkit rules table`):", "",
               "| cell | rule | samples | " + " | ".join(models) + " |", "|---|---|---:|" + "---:|" * len(models)]
        md += [f"| {k} | {rule_of_cell[k]} | {by_cell[0][k]['samples']} | " + " | ".join(pct(t[k]) for t in by_cell)
               + " |" for k in cell_keys]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["group", "key", "rule", "samples", *models])
    for k in rule_keys:
        w.writerow(["rule", k, k, by_rule[0][k]["samples"], *[f"{t[k]['accuracy']:.6g}" for t in by_rule]])
    for k in cell_keys:
        w.writerow(["cell", k, rule_of_cell[k], by_cell[0][k]["samples"], *[f"{t[k]['accuracy']:.6g}" for t in by_cell]])
    return {"md": "\n".join(md) + "\n", "csv": buf.getvalue(),
            "by_rule": {m: t for m, t in zip(models, by_rule)}}


def plot_per_rule(by_rule: dict[str, dict[str, dict]], caption: str, path) -> None:
    """Grouped bars: accuracy per deciding rule (most samples first), one bar per model, the
    rule's sample count under its name."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = list(by_rule)
    first = by_rule[models[0]] if models else {}
    rules = sorted(first, key=lambda k: (-first[k]["samples"], k))
    width = 0.8 / max(1, len(models))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.75 * len(rules) + 2), 4.2))
    x = np.arange(len(rules))
    for i, m in enumerate(models):
        ax.bar(x + (i - (len(models) - 1) / 2) * width, [100 * by_rule[m][r]["accuracy"] for r in rules],
               width, label=m)
    ax.set_xticks(x, [f"{r}\n(n={first[r]['samples']})" for r in rules], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 105)
    ax.set_title(caption, fontsize=8, wrap=True)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))   # beside the bars, never on one
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    write_figure(fig, path)


class RuleShadow:
    """Beside an LLM seat, what the rules would have decided on the same observations: per
    deciding rule, the decisions and how many the LLM's action differed from."""

    def __init__(self, engine):
        self.engine = engine
        self.by_rule: dict[str, dict[str, int]] = {}

    def record(self, observations, actions: Sequence[str]) -> None:
        for d, a in zip(self.engine.decide_batch(list(observations)), actions):
            g = self.by_rule.setdefault(d.rule_id, {"decisions": 0, "differed": 0})
            g["decisions"] += 1
            g["differed"] += a != d.action

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {k: dict(self.by_rule[k]) for k in sorted(self.by_rule)}


def merge_disagreements(records: Sequence[dict]) -> dict[str, dict[str, Any]]:
    """Sum of the episodes' `rule_disagreement` counts, with the rate per rule."""
    out: dict[str, dict[str, Any]] = {}
    for rec in records:
        for rule, g in (rec.get("rule_disagreement") or {}).items():
            t = out.setdefault(rule, {"decisions": 0, "differed": 0})
            t["decisions"] += g["decisions"]
            t["differed"] += g["differed"]
    for t in out.values():
        t["rate"] = t["differed"] / t["decisions"] if t["decisions"] else None
    return {k: out[k] for k in sorted(out)}


__all__ = ["RuleShadow", "group_accuracy", "merge_disagreements", "per_rule_tables", "stratified_indices"]
