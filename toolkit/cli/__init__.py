"""The `toolkit` command line: a thin typer layer over the pipelines."""

from __future__ import annotations

import typer

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="Declared rule engines, prompts and rewards for LLM drone deconfliction.")

from toolkit.cli import dataset, rules  # noqa: E402,F401  (registers commands)
from toolkit.cli import describe  # noqa: E402,F401
from toolkit.cli import simulate  # noqa: E402,F401
from toolkit.cli import train  # noqa: E402,F401  (train, plot-training, reward)
from toolkit.cli import evaluate  # noqa: E402,F401
from toolkit.cli import schema  # noqa: E402,F401  (JSON Schemas of the declared files)
from toolkit.cli import prompts  # noqa: E402,F401  (prompts check)
