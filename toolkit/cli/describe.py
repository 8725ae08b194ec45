"""`toolkit describe NAME VALUE` / `toolkit describe --list`: how numbers become prompt words."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from toolkit.cli import app
from toolkit.cli.common import Param, Set, friendly, rule_parameters
from toolkit.spec.descriptors import DescriptorSet, compile_descriptors, split_overrides
from toolkit.spec.rules import load_rulespec
from toolkit.spec.source import parse_overrides, read_yaml


def _value(text: str) -> float | None:
    if text.strip().lower() in ("null", "none"):
        return None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"VALUE must be a number, inf or null, got {text!r}") from None


def _table(descriptors: DescriptorSet) -> str:
    rows = [(d.name, d.quantity, d.unit, *b) for d in descriptors for b in d.bins()]
    header = ("descriptor", "quantity", "unit", "bin", "defined as", "label")
    return "".join("| " + " | ".join(r) + " |\n" for r in [header, ("---",) * len(header), *rows])


@app.command(context_settings={"ignore_unknown_options": True})  # VALUE may be negative: -3
@friendly
def describe(name: Optional[str] = typer.Argument(None, help="descriptor, e.g. intruder_distance"),
             value: Optional[str] = typer.Argument(None, help="a number, inf, or null for a missing value"),
             descriptors: Path = typer.Option(Path("rulespecs/descriptors.yaml"), help="descriptor spec"),
             rules: Path = typer.Option(Path("rulespecs/deconfliction.yaml"), help="rule spec (edge parameters)"),
             set_: Optional[list[str]] = Set, param: Optional[list[str]] = Param,
             list_: bool = typer.Option(False, "--list", help="every bin")):
    """The word a value gets in the prompt and the bin it falls in.

    --set intruder_distance.edges[1]=300 changes a descriptor; --param safe_distance_m=250 a rule
    parameter (a --set key that names no descriptor goes to the rule spec too).
    """
    source = read_yaml(descriptors)
    mine, rest = split_overrides(source, parse_overrides(set_, descriptors))
    rest = {**rest, **{f"parameters.{k}": v for k, v in rule_parameters(param, rules).items()}}
    compiled = compile_descriptors(source, load_rulespec(rules, rest).parameters, mine)
    if list_:
        typer.echo(_table(compiled), nl=False)
        return
    if name is None or value is None:
        raise ValueError("give NAME and VALUE, or --list")
    d = compiled[name]
    x = _value(value)
    label, interval, condition = d.where(x)
    typer.echo(f"{label}: {interval}{'' if x is None else ' ' + d.unit} ({condition})")
