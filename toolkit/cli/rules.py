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
from toolkit.cli.common import Param, Set, friendly, output, output_path, rule_parameters
from toolkit.rules import EngineError, load_engine
from toolkit.rules.analysis import MAX_CELLS, TABLE_TAIL, TIMEOUT_S, EncodingMismatch, NotProved, table_rows
from toolkit.rules.analysis import check as check_spec, table as decision_table
from toolkit.spec.observation import Observation, json_schema
from toolkit.spec.source import SpecError, parse_overrides

MAX_OBSERVATION_BYTES = 1 << 30  # an observations file, read whole
rules_app = typer.Typer(no_args_is_help=True, help="Validate, analyse, test and run rule specs.")
app.add_typer(rules_app, name="rules")


class EngineName(str, Enum):
    native = "native"
    durable = "durable"


class TableFormat(str, Enum):
    markdown = "markdown"
    csv = "csv"


def _overrides(spec: Path, sets, params) -> dict:
    """`--set` fields of the rule spec (a bare name is a parameter) and `--param` parameters."""
    return {**parse_overrides(sets, spec), **{f"parameters.{k}": v for k, v in rule_parameters(params, spec).items()}}


def _engine(spec: Path, sets, params, seed: int = 0, engine: EngineName = EngineName.native):
    return load_engine(spec, _overrides(spec, sets, params), seed=seed, engine=engine.value)


def read_observations(path: Path, compiled=None) -> list[Observation]:
    """Observations from a JSON Lines file; a bad line names the file and line. With a
    compiled spec, every `last_action` must be one of its actions."""
    if not path.is_file():
        raise SpecError("file not found", path)
    if path.stat().st_size > MAX_OBSERVATION_BYTES:
        raise SpecError(f"larger than {MAX_OBSERVATION_BYTES} bytes", path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(f"not UTF-8 text (byte {exc.start})", path) from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(Observation.model_validate_json(line))
            if compiled is not None:
                compiled.check_observation(out[-1])
        except ValueError as exc:
            err = exc.errors()[0] if hasattr(exc, "errors") else {"loc": (), "msg": str(exc)}
            raise SpecError(err["msg"], path, n, ".".join(str(x) for x in err["loc"])) from None
    return out


Timeout = typer.Option(TIMEOUT_S, "--timeout", min=0.001, max=86_400,
                       help="seconds for the whole analysis; a question the solver cannot settle in its "
                            "share is reported unknown (exit 3)")
Seed = typer.Option(0, min=0, max=2**63 - 1, help="seed of coin()")
NOT_PROVED, INTERNAL = 3, 70


def _internal(exc: EncodingMismatch):
    typer.echo(f"internal error: the z3 encoding and the native engine disagree: {exc}", err=True)
    raise typer.Exit(INTERNAL)


@rules_app.command()
@friendly
def check(spec: Path, set_: Optional[list[str]] = Set, param: Optional[list[str]] = Param, seed: int = Seed,
          timeout: float = Timeout):
    """Prove the spec complete and consistent (z3): gaps, overlaps under UNIQUE, rules that never
    decide, overrides that never fire, unreachable actions. Exit 0 proved, 1 findings, 3 not proved."""
    engine = _engine(spec, set_, param, seed)
    try:
        report = check_spec(engine, timeout)
    except EncodingMismatch as exc:
        _internal(exc)
    typer.echo(f"{spec}: {len(engine.rule_ids)} rules, {len(engine.compiled.overrides)} overrides, "
               f"{len(report.atoms)} atomic predicates, hit policy {engine.spec.hit_policy}; "
               f"{report.queries} solver queries in {report.seconds:.2f} s")
    for f in report.findings:
        typer.echo(f"{f.kind}: {f.message}")
        if f.witness is not None:
            typer.echo(f"  counterexample: {', '.join(f.changes)}")
            typer.echo(f"  holds: {'; '.join(f.predicates) or '(no atomic predicate)'}")
    if report.exit_code == NOT_PROVED:
        typer.echo(f"not proved: {len(report.unknown)} question(s) the solver could not settle in {timeout:g} s")
    elif report.exit_code == 0:
        typer.echo("ok: proved complete, no gaps, no overlaps, every rule, override and action reachable")
    if report.exit_code:
        raise typer.Exit(report.exit_code)


@rules_app.command()
@friendly
def table(spec: Path, set_: Optional[list[str]] = Set, param: Optional[list[str]] = Param,
          format: TableFormat = TableFormat.markdown,
          output_: Optional[str] = typer.Option(None, "--output", "-o"), seed: int = Seed, timeout: float = Timeout,
          max_cells: int = typer.Option(MAX_CELLS, min=1, max=1_000_000, help="refuse bigger tables")):
    """The complete decision table, proven: every satisfiable combination of the atomic predicates
    (true, false or - missing) with the rule, the override and the action. Exit 3 if not proved."""
    output_path(output_)
    engine = _engine(spec, set_, param, seed)
    try:
        result = decision_table(engine, timeout, max_cells)
    except EncodingMismatch as exc:
        _internal(exc)
    except NotProved as exc:
        typer.echo(f"not proved: the table is incomplete ({exc}); nothing written", err=True)
        raise typer.Exit(NOT_PROVED) from None
    header, rows = table_rows(result)
    if format is TableFormat.csv:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
        text = buf.getvalue()
    else:
        atoms = len(header) - len(TABLE_TAIL)
        names = [f"P{k + 1}" for k in range(atoms)] + header[atoms:]
        legend = "".join(f"- P{k + 1}: `{h}`\n" for k, h in enumerate(header[:atoms]))
        text = legend + "\n| " + " | ".join(names) + " |\n|" + "---|" * len(names) + "\n" + \
            "".join("| " + " | ".join(r) + " |\n" for r in rows)
    output(text, output_)


class DiffFormat(str, Enum):
    md = "md"
    csv = "csv"
    json = "json"


@rules_app.command("diff")
@friendly
def diff_command(old: Path, new: Path, format: DiffFormat = DiffFormat.md,
                 set_: Optional[list[str]] = typer.Option(None, "--set", help="override a field of NEW only: "
                                                          "key=value (diff a spec against itself with a new value)"),
                 param: Optional[list[str]] = typer.Option(None, "--param", help="override a rule parameter of "
                                                           "NEW only: NAME=VALUE"),
                 output_: Optional[str] = typer.Option(None, "--output", "-o"), seed: int = Seed,
                 timeout: float = Timeout):
    """Which observations OLD and NEW decide differently (z3, each with a witness), and the
    declared changes by name. Exit 0 same, 1 different, 2 error, 3 not proved."""
    from toolkit.rules.diff import diff, render

    output_path(output_)
    engines = _engine(old, None, None, seed), _engine(new, set_, param, seed)
    try:
        report = diff(*engines, timeout)
    except EncodingMismatch as exc:
        _internal(exc)
    output(render(report, format.value, str(old), str(new)), output_)
    if report.exit_code:
        raise typer.Exit(report.exit_code)


class ImpactFormat(str, Enum):
    md = "md"
    json = "json"


@rules_app.command("impact")
@friendly
def impact_command(old: Path, new: Path, dataset: Path = typer.Option(..., "--dataset", help="a built dataset folder"),
                   format: ImpactFormat = ImpactFormat.md,
                   set_: Optional[list[str]] = typer.Option(None, "--set", help="override a field of NEW only"),
                   param: Optional[list[str]] = typer.Option(None, "--param", help="override a rule parameter of "
                                                             "NEW only: NAME=VALUE"),
                   output_: Optional[str] = typer.Option(None, "--output", "-o")):
    """How the dataset's stored labels move from OLD to NEW (no simulation): the confusion matrix,
    the rules involved, example rows, and NEW's determinability ceiling."""
    from toolkit.dataset.impact import impact, render

    output_path(output_)
    output(render(impact(old, new, dataset, _overrides(new, set_, param)), format.value), output_)


@rules_app.command()
@friendly
def decide(spec: Path, input: Path = typer.Option(..., "--input", "-i", help="observations, JSON Lines"),
           output_: Optional[str] = typer.Option(None, "--output", "-o", help="decisions, JSON Lines"),
           engine: EngineName = EngineName.native, set_: Optional[list[str]] = Set,
           param: Optional[list[str]] = Param, seed: int = Seed):
    """One decision per observation, in input order: action, rule_id, selected, override_id."""
    output_path(output_)
    eng = _engine(spec, set_, param, seed, engine)
    decisions = eng.decide_batch(read_observations(input, eng.compiled))
    output("".join(json.dumps(d.to_dict()) + "\n" for d in decisions), output_)


@rules_app.command()
@friendly
def test(spec: Path, set_: Optional[list[str]] = Set, param: Optional[list[str]] = Param,
         engine: EngineName = EngineName.native, seed: int = Seed):
    """Run the spec's examples: each given observation must get the expected action (and rule)."""
    eng = _engine(spec, set_, param, seed, engine)
    failed = 0
    for ex, obs in eng.compiled.examples:
        expected = f"expected {ex.expect}{' by ' + ex.rule if ex.rule else ''}"
        try:
            d = eng.decide(obs)
        except EngineError as exc:  # a gap or a UNIQUE overlap: this example fails, the rest still run
            failed += 1
            typer.echo(f"FAIL  {ex.name}: {expected}, got no decision: {exc}")
            continue
        ok = d.action == ex.expect and (ex.rule is None or ex.rule in (d.rule_id, d.override_id))
        failed += not ok
        typer.echo(f"{'PASS' if ok else 'FAIL'}  {ex.name}: {expected}, got {d.action} by {d.rule_id}"
                   f"{' overridden by ' + d.override_id if d.override_id else ''}")
    total = len(eng.compiled.examples)
    typer.echo(f"{total - failed} passed, {failed} failed")
    if failed:
        raise typer.Exit(1)


@rules_app.command()
@friendly
def explain(spec: Path, input: Path = typer.Option(..., "--input", "-i"), index: Optional[int] = None,
            set_: Optional[list[str]] = Set, param: Optional[list[str]] = Param, seed: int = Seed):
    """Which features and rule conditions held for each observation, and why that rule fired."""
    eng = _engine(spec, set_, param, seed)
    observations = read_observations(input, eng.compiled)
    if index is not None and not 0 <= index < len(observations):
        raise SpecError(f"--index {index} is out of range: the file has {len(observations)} observations", input)
    chosen = range(len(observations)) if index is None else [index]
    for k in chosen:
        info = eng.explain(observations[k])
        d = info["decision"]
        typer.echo(f"# observation {k} (ownship {observations[k].ownship.id})")
        for name, value in info["features"].items():
            typer.echo(f"  feature {name} = {_shown(value)}")
        for r in info["rules"]:  # [x] true, [ ] false, [?] missing
            mark = "->" if r["id"] == d["rule_id"] else ("  " if not r["holds"] else " +")
            box = {True: "x", False: " ", None: "?"}[r["value"]]
            typer.echo(f"  {mark} [{box}] {r['id']}: {r['when']}  => {r['then']}")
        over = f", overridden by {d['override_id']} to {d['action']}" if d["override_id"] else ""
        hit = "first hit" if eng.spec.hit_policy == "FIRST" else "the only hit"
        typer.echo(f"  decision: {d['selected']} by {d['rule_id']} ({hit}){over}")


def _shown(value) -> str:
    """A feature's value as `explain` prints it: a missing one (None, NaN) says so."""
    return "missing" if value is None or value != value else str(value)


@rules_app.command()
@friendly
def schema(spec: Optional[Path] = typer.Argument(None, help="a rule spec: `last_action` is one of its actions")):
    """The observation JSON Schema (the engine's input)."""
    from toolkit.spec.rules import load_rulespec
    typer.echo(json_schema(load_rulespec(spec).actions.names if spec else None))
