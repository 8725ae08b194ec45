"""The numbers and tables of Section 6: classification metrics (Table 2) and closed-loop
safety/efficiency over episodes (Table 3), each written as Markdown, CSV and LaTeX.

Table 3's bolding follows the paper's caption: per scenario, the lowest mean NMACs/episode
(All, L-L, L-R), the highest SR, and the lowest Time among the methods whose SR is at least
0.9 x the scenario's best SR. Ties are all bold.
"""

from __future__ import annotations

import csv
import io
import math
from typing import Any, Iterable, Sequence

from toolkit.files import write_figure

INVALID = "invalid"


# -- Table 2 -------------------------------------------------------------------------------
def classification(predicted: Sequence[str | None], labels: Sequence[str], actions: Sequence[str],
                   weights: Sequence[int] | None = None) -> dict[str, Any]:
    """Accuracy, per-class and macro precision/recall/F1, confusion matrix, invalid rate, over
    `actions` (the rule spec's declared actions, in order; the metrics keep them as `actions`).

    An unparseable answer (None) is its own confusion column and never correct (the paper's
    criterion: a response is correct if it contains the target action). `weights`: how many
    samples each row stands for (a deduplicated split's `count`); a deterministic decoder
    answers every copy of a prompt alike, so the weighted metrics are those of the split
    before deduplication."""
    weights = [1] * len(labels) if weights is None else [int(w) for w in weights]
    if len(weights) != len(labels) or any(w < 1 for w in weights):
        raise ValueError("one weight of at least 1 per row is expected")
    n = sum(weights)
    actions = list(actions)
    cols = actions + [INVALID]
    confusion = {y: {c: 0 for c in cols} for y in actions}
    for p, y, w in zip(predicted, labels, weights):
        if y not in confusion or (p is not None and p not in confusion):
            raise ValueError(f"{p if y in confusion else y!r} is not one of the actions {actions}")
        confusion[y][p if p is not None else INVALID] += w
    per_class = {}
    for a in actions:
        tp = confusion[a][a]
        pred = sum(confusion[y][a] for y in confusion)
        true = sum(confusion[a].values())
        p = tp / pred if pred else 0.0
        r = tp / true if true else 0.0
        per_class[a] = {"precision": p, "recall": r, "f1": 2 * p * r / (p + r) if p + r else 0.0,
                        "support": true, "predicted": pred}
    present = [a for a in actions if per_class[a]["support"] or per_class[a]["predicted"]] or actions
    macro = {m: sum(per_class[a][m] for a in present) / len(present) for m in ("precision", "recall", "f1")}
    correct = sum(confusion[a][a] for a in actions)
    invalid = sum(confusion[a][INVALID] for a in actions)
    return {"samples": n, "scored_rows": len(labels), "actions": actions, "accuracy": correct / n if n else 0.0,
            "macro": macro, "macro_over": present, "per_class": per_class, "confusion": confusion,
            "invalid": invalid, "invalid_rate": invalid / n if n else 0.0}


T2_COLUMNS = [("accuracy", "Accuracy", max), ("precision", "Precision", max), ("recall", "Recall", max),
              ("f1", "F1-score", max), ("invalid_rate", "Invalid", min), ("latency_ms", "Latency (ms/sample)", min)]


def _t2_values(row: dict) -> dict[str, float]:
    m = row["metrics"]
    return {"accuracy": 100 * m["accuracy"], "precision": 100 * m["macro"]["precision"],
            "recall": 100 * m["macro"]["recall"], "f1": 100 * m["macro"]["f1"],
            "invalid_rate": 100 * m["invalid_rate"], "latency_ms": 1000 * row["latency_per_sample_s"]}


def _actions(rows: list[dict]) -> list[str]:
    """The actions every row's metrics are over (one table compares models on one vocabulary)."""
    got = {tuple(r["metrics"]["actions"]) for r in rows}
    if len(got) > 1:
        raise ValueError(f"the rows are over different actions: {sorted(got)}")
    return list(got.pop()) if got else []


def _best(values: list[float | None], better) -> set[int]:
    have = [v for v in values if v is not None and not math.isnan(v)]
    if len(have) < 2:
        return set()
    target = better(have)
    return {i for i, v in enumerate(values) if v is not None and abs(v - target) < 1e-9}


def table2(rows: list[dict], caption: str) -> dict[str, str]:
    """rows: {label, decoder, metrics (classification, all over the same actions), latency_per_sample_s}.
    Percentages, macro averages."""
    vals = [_t2_values(r) for r in rows]
    actions = _actions(rows)
    bold = {key: _best([v[key] for v in vals], better) for key, _, better in T2_COLUMNS}

    def cell(i, key, fmt, md=True):
        text = fmt.format(vals[i][key])
        if i in bold[key]:
            return f"**{text}**" if md else f"\\textbf{{{text}}}"
        return text

    fmts = {"latency_ms": "{:.2f}", "invalid_rate": "{:.1f}"}
    head = ["Model", "Decoder"] + [h for _, h, _ in T2_COLUMNS]
    md = [f"{caption}", "", "| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|" * len(T2_COLUMNS)]
    for i, r in enumerate(rows):
        md.append("| " + " | ".join([r["label"], r["decoder"]] + [cell(i, k, fmts.get(k, "{:.0f}"))
                                                                     for k, _, _ in T2_COLUMNS]) + " |")
    md += ["", "Per class (precision / recall / F1, %) and confusion (rows: label, columns: answer):", ""]
    for r in rows:
        m = r["metrics"]
        pcs = ", ".join(f"{a} {100 * c['precision']:.0f}/{100 * c['recall']:.0f}/{100 * c['f1']:.0f} (n={c['support']})"
                        for a, c in m["per_class"].items())
        md.append(f"- **{r['label']}**: {pcs}; invalid {m['invalid']}/{m['samples']}")
        md.append("")
        md.append("  | label \\ answer | " + " | ".join(actions + [INVALID]) + " |")
        md.append("  |---|" + "---:|" * (len(actions) + 1))
        for y, row in m["confusion"].items():
            md.append(f"  | {y} | " + " | ".join(str(row[c]) for c in actions + [INVALID]) + " |")
        md.append("")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["model", "decoder", "samples", "accuracy", "macro_precision", "macro_recall", "macro_f1",
                "invalid_rate", "latency_per_sample_s"]
               + [f"{a}_{m}" for a in actions for m in ("precision", "recall", "f1", "support")]
               + [f"confusion_{y}_{c}" for y in actions for c in actions + [INVALID]])
    for r in rows:
        m = r["metrics"]
        w.writerow([r["label"], r["decoder"], m["samples"], _f(m["accuracy"]), _f(m["macro"]["precision"]),
                    _f(m["macro"]["recall"]), _f(m["macro"]["f1"]), _f(m["invalid_rate"]), _f(r["latency_per_sample_s"])]
                   + [_f(m["per_class"][a][k]) if k != "support" else m["per_class"][a][k]
                      for a in actions for k in ("precision", "recall", "f1", "support")]
                   + [m["confusion"].get(y, {}).get(c, 0) for y in actions for c in actions + [INVALID]])
    tex = ["\\begin{table}[t!]", "\\centering", f"\\caption{{{_tex(caption)}}}", "\\label{tab:evaluation-dataset}",
           "\\begin{tabular}{l" + "c" * len(T2_COLUMNS) + "}", "\\toprule",
           "\\textbf{Model} & " + " & ".join(f"\\textbf{{{_tex(h)}}}" for _, h, _ in T2_COLUMNS) + " \\\\", "\\midrule"]
    for i, r in enumerate(rows):
        tex.append(f"\\textbf{{{_tex(r['label'])}}} & " + " & ".join(cell(i, k, fmts.get(k, "{:.0f}"), md=False)
                                                                     for k, _, _ in T2_COLUMNS) + " \\\\")
    tex += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
    return {"md": "\n".join(md) + "\n", "csv": buf.getvalue(), "tex": "\n".join(tex) + "\n"}


def plot_confusions(rows: list[dict], path) -> None:
    """One confusion-matrix panel per model (rows: label, columns: answer incl. invalid)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    actions = _actions(rows)
    cols = actions + [INVALID]
    fig, axes = plt.subplots(1, len(rows), figsize=(4.2 * len(rows), 3.8), squeeze=False)
    for ax, r in zip(axes[0], rows):
        m = r["metrics"]["confusion"]
        mat = np.array([[m[y][c] for c in cols] for y in actions], dtype=float)
        norm = mat / np.maximum(mat.sum(axis=1, keepdims=True), 1)
        ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
        for i in range(len(actions)):
            for j in range(len(cols)):
                ax.text(j, i, f"{int(mat[i, j])}", ha="center", va="center",
                        color="white" if norm[i, j] > 0.6 else "black", fontsize=9)
        ax.set_xticks(range(len(cols)), cols, rotation=30, fontsize=8)
        ax.set_yticks(range(len(actions)), actions, fontsize=8)
        ax.set_xlabel("answer")
        ax.set_ylabel("label")
        ax.set_title(f"{r['label']} ({r['decoder']}): acc {100 * r['metrics']['accuracy']:.0f}%", fontsize=9)
    fig.tight_layout()
    write_figure(fig, path)


# -- Table 3 -------------------------------------------------------------------------------
T3_KEYS = [("all", "All"), ("ll", "L--L"), ("lr", "L--R"), ("sr", "SR"), ("time", "Time")]


def mean_std(values: Iterable[float | None]) -> tuple[float | None, float | None, int]:
    """Mean and population std (ddof 0) of the non-missing values, and their count."""
    v = [float(x) for x in values if x is not None]
    if not v:
        return None, None, 0
    m = sum(v) / len(v)
    return m, math.sqrt(sum((x - m) ** 2 for x in v) / len(v)), len(v)


def aggregate(episodes: list[dict]) -> dict[str, Any]:
    """Per-episode records of one (scenario, model) -> mean/std of Table 3's five quantities.

    Failed episodes (error set) are excluded from the means and counted in `failed`."""
    ok = [e for e in episodes if not e.get("error")]
    out: dict[str, Any] = {"episodes": len(episodes), "completed_episodes": len(ok),
                           "failed": len(episodes) - len(ok)}
    for key, values in (("all", [e["nmac_all"] for e in ok]), ("ll", [e["nmac_ll"] for e in ok]),
                        ("lr", [e["nmac_lr"] for e in ok]), ("rr", [e["nmac_rr"] for e in ok]),
                        ("sr", [e["success_rate"] for e in ok]),
                        ("time", [None if e["mean_flight_time_s"] is None else e["mean_flight_time_s"] / 60
                                  for e in ok])):
        m, s, n = mean_std(values)
        out[key] = {"mean": m, "std": s, "n": n}
    dec = sum(e.get("decisions", 0) for e in ok)
    out["decisions"] = dec
    out["invalid"] = sum(e.get("invalid", 0) for e in ok)
    out["invalid_rate"] = out["invalid"] / dec if dec else None
    secs = sum(e.get("policy_seconds", 0.0) for e in ok)
    out["latency_per_decision_s"] = secs / dec if dec else None
    return out


def bold_table3(stats: dict[str, dict[str, dict]]) -> dict[str, dict[str, set[str]]]:
    """stats[scenario][model] = aggregate(...) -> bold[scenario][model] = set of keys to bold."""
    bold: dict[str, dict[str, set[str]]] = {}
    for scen, by_model in stats.items():
        bold[scen] = {m: set() for m in by_model}
        if len(by_model) < 2:
            continue
        mean = {m: {k: by_model[m][k]["mean"] for k, _ in T3_KEYS} for m in by_model}
        for key, better in (("all", min), ("ll", min), ("lr", min), ("sr", max)):
            for i in _best([mean[m][key] for m in by_model], better):
                bold[scen][list(by_model)[i]].add(key)
        srs = [mean[m]["sr"] for m in by_model if mean[m]["sr"] is not None]
        if srs:
            best_sr = max(srs)
            eligible = [m for m in by_model if mean[m]["sr"] is not None and mean[m]["sr"] >= 0.9 * best_sr
                        and mean[m]["time"] is not None]
            if eligible:
                t = min(mean[m]["time"] for m in eligible)
                for m in eligible:
                    if abs(mean[m]["time"] - t) < 1e-9:
                        bold[scen][m].add("time")
    return bold


def _pm(stat: dict, digits: int) -> str:
    if stat["mean"] is None:
        return "-"
    return f"{stat['mean']:.{digits}f}±{stat['std']:.{digits}f}"


DIGITS = {"all": 1, "ll": 1, "lr": 1, "sr": 2, "time": 1}


def table3(stats: dict[str, dict[str, dict]], caption: str) -> dict[str, str]:
    bold = bold_table3(stats)
    models = list(dict.fromkeys(m for by in stats.values() for m in by))
    md = [caption, "", "| Scen. | Model | All | L-L | L-R | SR | Time (min) | R-R | episodes | invalid | s/decision |",
          "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["scenario", "model", "episodes", "failed"]
               + [f"{k}_{s}" for k in ("nmac_all", "nmac_ll", "nmac_lr", "nmac_rr", "sr", "time_min")
                  for s in ("mean", "std")] + ["invalid_rate", "latency_per_decision_s"])
    for scen, by in stats.items():
        for m, st in by.items():
            cells = []
            for k, _ in T3_KEYS:
                text = _pm(st[k], DIGITS[k])
                cells.append(f"**{text}**" if k in bold[scen][m] and text != "-" else text)
            eps = f"{st['completed_episodes']}/{st['episodes']}" + (f" ({st['failed']} failed)" if st["failed"] else "")
            inv = "-" if st["invalid_rate"] is None else f"{100 * st['invalid_rate']:.1f}%"
            lat = "-" if st["latency_per_decision_s"] is None else f"{st['latency_per_decision_s']:.4f}"
            md.append(f"| {scen} | {m} | " + " | ".join(cells) + f" | {_pm(st['rr'], 1)} | {eps} | {inv} | {lat} |")
            w.writerow([scen, m, st["episodes"], st["failed"]]
                       + [_f(st[k][s]) for k in ("all", "ll", "lr", "rr", "sr", "time") for s in ("mean", "std")]
                       + [_f(st["invalid_rate"]), _f(st["latency_per_decision_s"])])
    n = len(models)
    tex = ["\\begin{table*}[t]", "\\centering", f"\\caption{{{_tex(caption)}}}", "\\label{tab:bluesky-eval}",
           "\\scriptsize", "\\setlength{\\tabcolsep}{2.2pt}", "\\renewcommand{\\arraystretch}{1.05}",
           "\\begin{tabular}{l " + " ".join(["ccccc"] * n) + "}", "\\toprule",
           "& " + " & ".join(f"\\multicolumn{{5}}{{c}}{{\\textbf{{{_tex(m)}}}}}" for m in models) + " \\\\",
           "".join(f"\\cmidrule(lr){{{2 + 5 * i}-{6 + 5 * i}}}" for i in range(n)),
           "\\textbf{Scen.}", "& " + " & ".join(["All & L--L & L--R & SR & Time"] * n) + " \\\\", "\\midrule"]
    for scen, by in stats.items():
        parts = []
        for m in models:
            st = by.get(m)
            for k, _ in T3_KEYS:
                if st is None or st[k]["mean"] is None:
                    parts.append("--")
                    continue
                text = f"{st[k]['mean']:.{DIGITS[k]}f}$\\pm${st[k]['std']:.{DIGITS[k]}f}"
                parts.append(f"\\textbf{{{text}}}" if k in bold[scen][m] else text)
        tex.append(f"\\textbf{{{_tex(scen)}}}")
        tex.append("& " + " & ".join(parts) + " \\\\")
    tex += ["\\bottomrule", "\\end{tabular}", "\\end{table*}"]
    return {"md": "\n".join(md) + "\n", "csv": buf.getvalue(), "tex": "\n".join(tex) + "\n"}


def _f(x) -> str:
    return "" if x is None else f"{x:.6g}"


def _tex(text: str) -> str:
    out = str(text)
    for a, b in (("\\", "\\textbackslash{}"), ("&", "\\&"), ("%", "\\%"), ("_", "\\_"), ("#", "\\#"), ("±", "$\\pm$")):
        out = out.replace(a, b)
    return out


__all__ = ["INVALID", "aggregate", "bold_table3", "classification", "mean_std", "plot_confusions", "table2", "table3"]
