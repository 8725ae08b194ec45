"""`toolkit rules ...`: check, table, decide, test, explain and schema for rule specs."""

from __future__ import annotations

import csv
import io
import json
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from toolkit.cli import app
from toolkit.cli.common import Set, friendly, output
from toolkit.rules import load_engine
from toolkit.rules.analysis import SAMPLES, analyse, table_rows
from toolkit.spec.observation import Observation, json_schema
from toolkit.spec.source import SpecError, parse_overrides

SHOW = 3  # counterexamples printed per kind of finding
rules_app = typer.Typer(no_args_is_help=True, help="Validate, analyse, test and run rule specs.")
app.add_typer(rules_app, name="rules")


class EngineName(str, Enum):
    native = "native"
    durable = "durable"


class TableFormat(str, Enum):
    markdown = "markdown"
    csv = "csv"


def _engine(spec: Path, sets, seed: int = 0, engine: EngineName = EngineName.native):
    return load_engine(spec, parse_overrides(sets), seed=seed, engine=engine.value)


def read_observations(path: Path) -> list[Observation]:
    """Observations from a JSON Lines file; a bad line names the file and line."""
    if not path.is_file():
        raise SpecError("file not found", path)
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(Observation.model_validate_json(line))
        except ValueError as exc:
            err = exc.errors()[0] if hasattr(exc, "errors") else {"loc": (), "msg": str(exc)}
            raise SpecError(err["msg"], path, n, ".".join(str(x) for x in err["loc"])) from None
    return out


Moves = typer.Option(1, min=1, max=2, help="single-field changes the cell closure tries from each cell's "
                     "witness: 1 (seconds) or 2 (a deeper check: ~1 minute for the shipped spec)")


@rules_app.command()
@friendly
def check(spec: Path, set_: Optional[list[str]] = Set, samples: int = typer.Option(SAMPLES, help="random witnesses"),
          seed: int = 0, moves: int = Moves):
    """Schema and static analysis: gaps, overlaps under UNIQUE, rules masked under FIRST."""
    engine = _engine(spec, set_, seed)
    result = analyse(engine, samples, moves=moves)
    typer.echo(f"{spec}: {len(engine.rule_ids)} rules, {len(engine.compiled.overrides)} overrides, "
               f"{len(result.atoms)} atomic predicates, {len(result.cells)} feasible cells "
               f"({result.witnesses_tried} witnesses), hit policy {engine.spec.hit_policy}")
    shown: dict[str, int] = {}
    for f in result.findings:
        shown[f.kind] = shown.get(f.kind, 0) + 1
        if shown[f.kind] <= SHOW:
            typer.echo(f"{f.kind}: {f.message}")
            if f.witness is not None:
                typer.echo(f"  counterexample: {json.dumps(f.witness)}")
    for kind, n in shown.items():
        if n > SHOW:
            typer.echo(f"... {n - SHOW} more {kind} findings (cells) not shown; `toolkit rules table` lists them all")
    if result.findings:
        raise typer.Exit(1)
    typer.echo("ok: complete, no gaps, no overlaps, every rule and override reachable")


@rules_app.command()
@friendly
def table(spec: Path, set_: Optional[list[str]] = Set, format: TableFormat = TableFormat.markdown,
          output_: Optional[str] = typer.Option(None, "--output", "-o"), samples: int = SAMPLES, seed: int = 0,
          moves: int = Moves):
    """The complete decision table over every feasible combination of atomic predicates."""
    engine = _engine(spec, set_, seed)
    header, rows = table_rows(engine, analyse(engine, samples, moves=moves))
    if format is TableFormat.csv:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
        text = buf.getvalue()
    else:
        names = [f"P{k + 1}" for k in range(len(header) - 4)] + header[-4:]
        legend = "".join(f"- P{k + 1}: `{h}`\n" for k, h in enumerate(header[:-4]))
        text = legend + "\n| " + " | ".join(names) + " |\n|" + "---|" * len(names) + "\n" + \
            "".join("| " + " | ".join(r) + " |\n" for r in rows)
    output(text, output_)


@rules_app.command()
@friendly
def decide(spec: Path, input: Path = typer.Option(..., "--input", "-i", help="observations, JSON Lines"),
           output_: Optional[str] = typer.Option(None, "--output", "-o", help="decisions, JSON Lines"),
           engine: EngineName = EngineName.native, set_: Optional[list[str]] = Set, seed: int = 0):
    """One decision per observation, in input order: action, rule_id, selected, override_id."""
    decisions = _engine(spec, set_, seed, engine).decide_batch(read_observations(input))
    output("".join(json.dumps(d.to_dict()) + "\n" for d in decisions), output_)


@rules_app.command()
@friendly
def test(spec: Path, set_: Optional[list[str]] = Set, engine: EngineName = EngineName.native, seed: int = 0):
    """Run the spec's examples: each given observation must get the expected action (and rule)."""
    eng = _engine(spec, set_, seed, engine)
    failed = 0
    for ex, obs in eng.compiled.examples:
        d = eng.decide(obs)
        ok = d.action == ex.expect and (ex.rule is None or ex.rule in (d.rule_id, d.override_id))
        failed += not ok
        typer.echo(f"{'PASS' if ok else 'FAIL'}  {ex.name}: expected {ex.expect}"
                   f"{' by ' + ex.rule if ex.rule else ''}, got {d.action} by {d.rule_id}"
                   f"{' overridden by ' + d.override_id if d.override_id else ''}")
    total = len(eng.compiled.examples)
    typer.echo(f"{total - failed} passed, {failed} failed")
    if failed:
        raise typer.Exit(1)


@rules_app.command()
@friendly
def explain(spec: Path, input: Path = typer.Option(..., "--input", "-i"), index: Optional[int] = None,
            set_: Optional[list[str]] = Set, seed: int = 0):
    """Which features and rule conditions held for each observation, and why that rule fired."""
    eng = _engine(spec, set_, seed)
    observations = read_observations(input)
    chosen = range(len(observations)) if index is None else [index]
    for k in chosen:
        info = eng.explain(observations[k])
        d = info["decision"]
        typer.echo(f"# observation {k} (ownship {observations[k].ownship.id})")
        for name, value in info["features"].items():
            typer.echo(f"  feature {name} = {value}")
        for r in info["rules"]:
            mark = "->" if r["id"] == d["rule_id"] else ("  " if not r["holds"] else " +")
            typer.echo(f"  {mark} [{'x' if r['holds'] else ' '}] {r['id']}: {r['when']}  => {r['then']}")
        over = f", overridden by {d['override_id']} to {d['action']}" if d["override_id"] else ""
        typer.echo(f"  decision: {d['selected']} by {d['rule_id']} (first hit){over}")


@rules_app.command()
def schema():
    """The observation JSON Schema (the engine's input)."""
    typer.echo(json_schema())
