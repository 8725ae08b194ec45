"""Training curves from a run's log_history.json (Figure 2): SFT loss, GRPO reward per component."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

from toolkit.files import write_figure
from toolkit.spec.source import SpecError, read_yaml


def read_history(run: str | os.PathLike) -> tuple[str, list[dict]]:
    """(stage, log history) of a run folder (or of a log_history.json file)."""
    run = Path(run)
    f = run if run.is_file() else run / "log_history.json"
    if not f.is_file():
        raise FileNotFoundError(f"{f}: no log history (is {run} a finished `toolkit train` run?)")
    history = json.loads(f.read_text())
    stage = None
    meta = f.parent / "run.json"
    if meta.is_file():
        stage = json.loads(meta.read_text()).get("stage")
    if stage is None:
        stage = "grpo" if any("reward" in h for h in history) else "sft"
    return stage, history


def _series(history: list[dict], key: str) -> tuple[list[float], list[float]]:
    pts = [(h["step"], h[key]) for h in history if key in h and "step" in h and h[key] is not None]
    return [p[0] for p in pts], [p[1] for p in pts]


def _smooth(y: list[float], k: int) -> list[float]:
    if k <= 1 or len(y) < 3:
        return y
    out, acc = [], 0.0
    for i, v in enumerate(y):
        acc += v
        if i >= k:
            acc -= y[i - k]
        out.append(acc / min(i + 1, k))
    return out


def _weights(run: Path) -> dict[str, float]:
    """Component name -> weight, from the run's copy of its reward spec and TRL config."""
    try:
        names = [c["name"] for c in read_yaml(run / "rewards.yaml").data["components"]]
        weights = json.loads((run / "trainer_config.json").read_text())["reward_weights"]
        return dict(zip(names, weights)) if weights and len(weights) == len(names) else {}
    except (OSError, KeyError, TypeError, ValueError, SpecError):
        return {}


def plot_training(runs: Sequence[str | os.PathLike], out: str | os.PathLike | None = None,
                  smooth: int = 1) -> Path:
    """One panel per run: the training loss (SFT) or the total reward with each component's
    mean (GRPO), against the step. Writes a PNG (default: RUN/training_curves.png)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not runs:
        raise ValueError("give at least one run folder")
    loaded = [(Path(r), *read_history(r)) for r in runs]
    fig, axes = plt.subplots(1, len(loaded), figsize=(5.2 * len(loaded), 3.6), squeeze=False)
    for ax, (run, stage, history) in zip(axes[0], loaded):
        name = run.name if run.is_dir() else run.parent.name
        if stage == "grpo":
            x, y = _series(history, "reward")
            ax.plot(x, _smooth(y, smooth), color="black", lw=2, label="total reward")
            comps = sorted({k[len("rewards/"):-len("/mean")] for h in history for k in h
                            if k.startswith("rewards/") and k.endswith("/mean")})
            weights = _weights(run if run.is_dir() else run.parent)
            for c in comps:
                cx, cy = _series(history, f"rewards/{c}/mean")
                label = f"{c} (weight {weights[c]:g})" if c in weights else c
                ax.plot(cx, _smooth(cy, smooth), lw=1.2, label=label)
            ax.set_ylabel("reward")
            ax.set_title(f"GRPO reward ({name})")
        else:
            x, y = _series(history, "loss")
            ax.plot(x, _smooth(y, smooth), color="tab:blue", lw=2, label="training loss")
            ex, ey = _series(history, "eval_loss")
            if ex:
                ax.plot(ex, ey, "o-", color="tab:orange", label="validation loss")
            ax.set_ylabel("loss")
            ax.set_yscale("log" if y and min(y) > 0 and max(y) / min(y) > 20 else "linear")
            ax.set_title(f"SFT loss ({name})")
        if not x:
            ax.text(0.5, 0.5, "no logged steps", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    first = loaded[0][0]
    out = Path(out) if out else (first if first.is_dir() else first.parent) / "training_curves.png"
    write_figure(fig, out)
    return out


__all__ = ["plot_training", "read_history"]
