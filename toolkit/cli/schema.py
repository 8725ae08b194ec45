"""`toolkit schema KIND`: the JSON Schema of a declared file, for editors (and schemas/)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from toolkit.cli import app
from toolkit.cli.common import friendly
from toolkit.files import write_atomic
from toolkit.spec.schemas import KINDS, schema_text


@app.command("schema")
@friendly
def schema(kind: Optional[str] = typer.Argument(None, help=f"one of: {', '.join(KINDS)}"),
           write: Optional[Path] = typer.Option(None, help="write every kind's schema as DIR/KIND.json "
                                                           "(regenerates schemas/ after a model changes)")):
    """Print the JSON Schema (draft 2020-12, unknown keys rejected) of one kind of declared file,
    generated from its pydantic model. Point an editor at it with a first line
    `# yaml-language-server: $schema=../schemas/KIND.json`."""
    if write is not None:
        if kind is not None:
            raise ValueError("give a KIND to print or --write DIR, not both")
        write.mkdir(parents=True, exist_ok=True)
        for k in KINDS:
            write_atomic(write / f"{k}.json", schema_text(k))
            typer.echo(f"wrote {write / f'{k}.json'}")
        return
    if kind is None:
        raise ValueError(f"name a kind: {', '.join(KINDS)}")
    typer.echo(schema_text(kind), nl=False)
