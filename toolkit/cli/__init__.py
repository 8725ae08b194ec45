"""The `toolkit` command line: a thin typer layer over the pipelines."""

from __future__ import annotations

import sys

import click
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


# typer >= 0.2x vendors click (its errors derive from typer.TyperException), earlier typer
# raises click's own: either is a usage error of the command line
USAGE_ERRORS = (click.ClickException, getattr(typer, "TyperException", click.ClickException))


def main() -> None:
    """The `toolkit` command. The command line's own usage errors (an unknown option, a value of
    the wrong type, a missing argument) get the one line every other bad input gets, `error:
    COMMAND: message`, and exit 2, instead of a framed box."""
    try:
        code = app(prog_name="toolkit", standalone_mode=False)
    except typer.Abort:
        print("error: aborted", file=sys.stderr)
        sys.exit(1)
    except USAGE_ERRORS as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":   # `toolkit rules`: the group's help
            exc.show()
            sys.exit(exc.exit_code)
        ctx = getattr(exc, "ctx", None)
        where = ctx.command_path if ctx is not None else "toolkit"
        message = " ".join(exc.format_message().split())
        print(f"error: {where}: {message} (`{where} --help` lists the options)", file=sys.stderr)
        sys.exit(exc.exit_code)
    sys.exit(code if isinstance(code, int) else 0)
