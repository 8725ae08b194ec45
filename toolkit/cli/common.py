"""Shared CLI plumbing: one-line errors instead of tracebacks, output to a file or stdout."""

from __future__ import annotations

import functools
import os
import sys
from typing import Callable, Optional

import typer

from toolkit.files import write_atomic
from toolkit.spec.source import SpecError

Set = typer.Option(None, "--set", help="override a value: key=value (repeatable)")


def friendly(fn: Callable) -> Callable:
    """Turn known user-facing errors into `error: ...` on stderr and exit status 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except (SpecError, FileNotFoundError, ValueError, RuntimeError) as exc:
            if os.environ.get("TOOLKIT_DEBUG"):
                raise
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
    return wrapper


def output(text: str, path: Optional[str]) -> None:
    if path:
        write_atomic(path, text)
    else:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
