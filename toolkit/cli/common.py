"""Shared CLI plumbing: one-line errors instead of tracebacks, output to a file or stdout, and the
two override options every command spells alike.

`--set KEY=VALUE` overrides a field of the file the command reads (toolkit.spec.source's one
grammar); `--param NAME=VALUE` overrides a rule parameter, on every command that loads a rule
spec. Every error a user can cause, a bad file, a bad override, an output path that is a
directory, read-only or on a full disk, ends as one line `error: FILE[:LINE]: field: message`
on stderr and exit status 2 (TOOLKIT_DEBUG=1 shows the traceback instead).
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import Any, Callable, Optional

import typer
from pydantic import ValidationError

from toolkit.files import write_atomic
from toolkit.spec.source import SpecError, dotted, parse_overrides

Set = typer.Option(None, "--set", help="override a field of the command's file: KEY=VALUE, KEY like a.b[1].c, "
                                       "VALUE a YAML scalar or [list] (repeatable)")
Param = typer.Option(None, "--param", help="override a rule parameter: NAME=VALUE (repeatable)")


def one_line(exc: BaseException) -> str:
    """The message of a user-facing error on one line, naming the file where there is one."""
    if isinstance(exc, SpecError):
        text = str(exc)
    elif isinstance(exc, ValidationError):
        err = exc.errors()[0]
        text = f"{exc.title}: {dotted(tuple(err['loc']))}: {err['msg']}"
    elif isinstance(exc, OSError) and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}" if exc.filename else exc.strerror
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def friendly(fn: Callable) -> Callable:
    """Turn known user-facing errors into `error: ...` on stderr and exit status 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except (SpecError, OSError, ValueError, RuntimeError, RecursionError) as exc:
            if os.environ.get("TOOLKIT_DEBUG"):
                raise
            typer.echo(f"error: {one_line(exc)}", err=True)
            raise typer.Exit(2) from None
    return wrapper


def rule_parameters(items: Optional[list[str]], rules: Any) -> dict[str, Any]:
    """`--param NAME=VALUE` items: a plain name each; the rule spec `rules` checks that it declares it."""
    params = parse_overrides(items, rules)
    for key in params:
        if not key.isidentifier():
            raise SpecError(f"--param {key}: a rule parameter is a plain NAME (e.g. safe_distance_m)", rules, None, key)
    return params


def output_path(path: Optional[str | Path]) -> Optional[Path]:
    """Refuse an output file that is a folder, or lies under a file, before any work is done."""
    if path is None:
        return None
    path = Path(path)
    if path.is_dir():
        raise SpecError("is a folder; give a file path", path)
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise SpecError(f"{parent} is a file, not a folder", path)
    return path


def output(text: str, path: Optional[str | Path]) -> None:
    if path:
        write_atomic(output_path(path), text)
    else:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
