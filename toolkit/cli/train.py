"""`toolkit train sft|grpo`, `toolkit plot-training` and `toolkit reward`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from toolkit.cli import app
from toolkit.cli.common import Set, friendly
from toolkit.spec.experiment import load_experiment
from toolkit.spec.source import parse_overrides

train_app = typer.Typer(no_args_is_help=True, help="Fine-tune with LoRA from an experiment file (TRL + peft).")
app.add_typer(train_app, name="train")


def _report(metrics: dict) -> None:
    if not metrics:  # not the main process of a multi-process launch
        return
    out = {k: v for k, v in metrics.items() if k not in ("evaluation", "train")}
    typer.echo(json.dumps(out, indent=2, default=str))


@train_app.command()
@friendly
def sft(experiment: Path, set_: Optional[list[str]] = Set):
    """Supervised fine-tuning (TRL SFTTrainer, loss on the completion only), then validation accuracy."""
    overrides = parse_overrides(set_, experiment)
    load_experiment(experiment, overrides, "sft")  # a bad file or --set fails before TRL is imported (~20 s)
    from toolkit.train import train_sft
    _report(train_sft(experiment, overrides))


@train_app.command()
@friendly
def grpo(experiment: Path, set_: Optional[list[str]] = Set):
    """GRPO (TRL GRPOTrainer) with the experiment's reward spec, one reward function per component."""
    overrides = parse_overrides(set_, experiment)
    load_experiment(experiment, overrides, "grpo")  # a bad file or --set fails before TRL is imported (~20 s)
    from toolkit.train import train_grpo
    _report(train_grpo(experiment, overrides))


@app.command("plot-training")
@friendly
def plot_training(runs: list[Path] = typer.Argument(..., help="run folders (output_dir of `toolkit train`)"),
                  out: Optional[Path] = typer.Option(None, "--out", "-o", help="PNG (default RUN/training_curves.png)"),
                  smooth: int = typer.Option(1, min=1, max=100_000, help="moving-average window over logged steps")):
    """SFT loss and GRPO reward curves (with each reward component) from log_history.json."""
    from toolkit.train.plot import plot_training as plot
    typer.echo(str(plot(runs, out, smooth)))


@app.command()
@friendly
def reward(spec: Path, completion: str = typer.Option(..., "--completion", "-c", help="the sampled response"),
           target: str = typer.Option(..., "--target", "-t", help="the ground-truth response"),
           action: Optional[str] = typer.Option(None, help="the label (default: parsed from --target)"),
           observation: Optional[str] = typer.Option(None, help="raw observation JSON, or @FILE (rule_consistency)"),
           set_: Optional[list[str]] = Set, as_json: bool = typer.Option(False, "--json")):
    """Score one completion with every component of a reward spec and print the weighted total."""
    from toolkit.rewards import compile_rewards

    rewards = compile_rewards(spec, parse_overrides(set_, spec))
    if observation and observation.startswith("@"):
        observation = Path(observation[1:]).read_text(encoding="utf-8").strip()
    if action is not None and action.lower() not in rewards.parser.vocabulary:
        raise ValueError(f"--action {action!r} is not one of {rewards.parser.vocabulary}")
    result = rewards.score(completion, target=target, action=action.lower() if action else None,
                           observation=observation)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    width = max(len(n) for n in result["components"])
    for name, c in result["components"].items():
        value = "n/a (column missing)" if c["value"] is None else f"{c['value']:.4f}"
        weighted = "" if c["weighted"] is None else f"  x {c['weight']:g} = {c['weighted']:.4f}"
        typer.echo(f"{name:<{width}}  {c['kind']:<16} {value}{weighted}")
    typer.echo(f"{'total':<{width}}  {'':<16} {result['total']:.4f}")
    typer.echo(f"parsed action: {result['parsed_action'] or 'none (unparseable)'}; "
               f"target action: {rewards.parser(target) if action is None else action.lower()}")
