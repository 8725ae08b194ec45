"""`toolkit build-dataset`, `toolkit render` and `toolkit relabel`."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from toolkit.cli import app
from toolkit.cli.common import Param, Set, friendly, rule_parameters
from toolkit.shipped import shipped
from toolkit.spec.source import SpecError, parse_overrides


class Executor(str, Enum):
    process = "process"
    ray = "ray"


DEFAULT_SPEC = shipped("experiments", "datasets", "default.yaml")


def _dataset_overrides(spec: Path, sets, params) -> dict:
    """`--set` fields of the dataset spec; `--param NAME=VALUE` is `--set rule_parameters.NAME=VALUE`."""
    return {**parse_overrides(sets, spec),
            **{f"rule_parameters.{k}": v for k, v in rule_parameters(params, spec).items()}}


@app.command("build-dataset")
@friendly
def build_dataset(spec: Optional[Path] = typer.Argument(None, help="dataset spec (default: the shipped default)"),
                  out: Optional[Path] = typer.Option(None, help="output folder (default: the spec's output.dir)"),
                  set_: Optional[list[str]] = Set, param: Optional[list[str]] = Param,
                  workers: Optional[int] = typer.Option(None, min=1, max=1024,
                                                        help="simulation processes (default: all cores)"),
                  executor: Executor = typer.Option(Executor.process, help="where episodes run"),
                  address: Optional[str] = typer.Option(None, help="Ray cluster address (with --executor ray)"),
                  quiet: bool = typer.Option(False, help="no progress bar"),
                  allow_undetermined: bool = typer.Option(
                      False, help="build even when `toolkit prompts check` does not prove that the prompts "
                                  "determine the labels (a warning instead of an error)")):
    """Simulate, label, render and write a Hugging Face dataset from a dataset spec."""
    from toolkit.dataset.build import build

    spec = spec or DEFAULT_SPEC
    if out is not None and out.exists() and not out.is_dir():
        raise SpecError("is a file; --out is a folder", out)
    result = build(spec, _dataset_overrides(spec, set_, param), out, workers, progress=not quiet,
                   executor=executor.value, address=address, allow_undetermined=allow_undetermined)
    counts = ", ".join(f"{k} {v}" for k, v in result.counts.items())
    typer.echo(f"wrote {result.out}: {counts} samples ({result.simulated} episodes simulated, "
               f"{result.reused} reused) in {result.timing['total_s']:.1f} s")


@app.command()
@friendly
def render(spec: Path = typer.Argument(..., help="dataset spec (its output folder must be built)"),
           index: int = typer.Option(0, help="row index within the split"), split: str = "train",
           set_: Optional[list[str]] = Set, param: Optional[list[str]] = Param):
    """Print one rendered sample (system, user, response), rendered afresh from its stored observation."""
    from datasets import load_from_disk

    from toolkit.dataset.build import Plan
    from toolkit.spec.observation import Observation

    plan = Plan(spec, _dataset_overrides(spec, set_, param))
    folder, renderer = plan.out, plan.renderer
    if not (folder / "dataset_dict.json").is_file():
        raise SpecError(f"no built dataset here: run `toolkit build-dataset {spec}` first", folder)
    splits = load_from_disk(str(folder))
    if split not in splits:
        raise SpecError(f"--split {split}: no such split; the dataset has {', '.join(splits)}", folder)
    rows = splits[split]
    if not 0 <= index < len(rows):
        raise SpecError(f"--index {index} is out of range: split {split!r} has {len(rows)} rows", folder)
    row = rows[index]
    text = renderer.render(Observation.model_validate_json(row["observation"]), row["action"])
    typer.echo(f"# {split}[{index}] episode {row['episode']} step {row['step']} agent {row['agent_id']}: "
               f"{row['action']} by {row['rule_id']}\n\n## system\n{text.system}\n\n## user\n{text.user}\n\n"
               f"## response\n{text.response}")


@app.command()
@friendly
def relabel(dataset: Path, rules: Optional[Path] = None, templates: Optional[Path] = None,
            descriptors: Optional[Path] = None, out: Optional[Path] = None, param: Optional[list[str]] = Param,
            set_: Optional[list[str]] = typer.Option(None, "--set", hidden=True)):
    """New labels and prompts from the stored raw observations, without re-simulating."""
    from toolkit.dataset.relabel import relabel as run
    from toolkit.spec.manifest import read_manifest

    if set_:
        raise SpecError("relabel reads no spec file to --set; rule parameters are --param NAME=VALUE", dataset)
    rules_path = rules or read_manifest(dataset).rules.path   # the dataset's own copy unless --rules
    manifest = run(dataset, out, rules, descriptors, templates, rule_parameters=rule_parameters(param, rules_path))
    typer.echo(f"relabelled {out or dataset}: " + json.dumps(manifest.counts))
