"""`toolkit prompts check`: prove that a dataset's prompts determine its labels."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from toolkit.cli import app
from toolkit.cli.common import Param, Set, friendly
from toolkit.cli.dataset import _dataset_overrides
from toolkit.prompts.check import TIMEOUT_S
from toolkit.rules.smt import EncodingMismatch

prompts_app = typer.Typer(no_args_is_help=True, help="Static checks of a dataset's prompts.")
app.add_typer(prompts_app, name="prompts")
INTERNAL = 70


@prompts_app.command()
@friendly
def check(spec: Path = typer.Argument(..., help="dataset spec"), set_: Optional[list[str]] = Set,
          param: Optional[list[str]] = Param,
          timeout: float = typer.Option(TIMEOUT_S, "--timeout", min=0.001, max=86_400,
                                        help="seconds for the solver; undecided by then is exit 3")):
    """Prove (z3) that two observations rendering the same user prompt get the same label.
    Exit 0 proven, 1 counterexample pair (with the descriptor edges it lacks), 3 undecided."""
    from toolkit.dataset.build import Plan
    from toolkit.prompts.check import check as check_prompts

    plan = Plan(spec, _dataset_overrides(spec, set_, param))
    try:
        report = check_prompts(plan.engine, plan.renderer, timeout)
    except EncodingMismatch as exc:
        typer.echo(f"internal error: the z3 encoding and the renderer or engine disagree: {exc}", err=True)
        raise typer.Exit(INTERNAL) from None
    typer.echo(f"{spec}: " + report.text())
    if report.exit_code:
        raise typer.Exit(report.exit_code)
