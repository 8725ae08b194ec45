"""`toolkit evaluate offline|closed-loop`: Table 2 on a dataset split, Table 3 and Figure 3 in BlueSky."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from typer.core import TyperCommand

from toolkit.cli import app
from toolkit.cli.common import Set, friendly

evaluate_app = typer.Typer(no_args_is_help=True, help="Evaluate models offline (Table 2) and in closed loop "
                                                      "(Table 3, Figure 3).")
app.add_typer(evaluate_app, name="evaluate")

MODELS_HELP = ("models, in order: rules | an experiment yaml (its trained run) | a run folder | an adapter folder | "
               "a model folder or hub id | BASE+ADAPTER, each optionally LABEL=...; or one evaluation spec yaml "
               "(experiments/eval_*.yaml)")


class _ManyValues(TyperCommand):
    """Lets `--scenarios A B C` take several values (click options take one each)."""

    many = ("--scenarios",)

    def parse_args(self, ctx, args):
        out, flag = [], None
        for a in args:
            if a in self.many:
                flag = a
                continue
            if flag and not a.startswith("-"):
                out += [flag, a]
                continue
            flag = None
            out.append(a)
        return super().parse_args(ctx, out)


def _setup(items: list[str]):
    """Models from the command line, or from one evaluation spec; returns (spec or None, refs)."""
    from toolkit.evaluate.models import resolve_models
    from toolkit.spec.evaluation import is_evaluation_spec, load_evaluation

    if len(items) == 1 and is_evaluation_spec(items[0]):
        loaded = load_evaluation(items[0])
        return loaded, resolve_models(loaded.model_items(), loaded.base)
    return None, resolve_models(items)


def _threads(n: Optional[int]) -> None:
    if n:
        import torch
        torch.set_num_threads(n)


def _pick(cli, spec_value, default):
    return cli if cli is not None else spec_value if spec_value is not None else default


@evaluate_app.command()
@friendly
def offline(models: list[str] = typer.Argument(..., help=MODELS_HELP),
            dataset: Optional[Path] = typer.Option(None, help="a `toolkit build-dataset` folder"),
            split: Optional[str] = typer.Option(None, help="split to score [default: test]"),
            decoder: Optional[str] = typer.Option(None, help="score (constrained) | generate (greedy, 10 tokens) "
                                                             "[default: score]"),
            limit: Optional[int] = typer.Option(None, min=1, help="a seeded stratified sample of N rows (every "
                                                                   "label present; a deduplicated row weighs its count) "
                                                                   "instead of the whole split"),
            seed: int = typer.Option(0, min=0, max=2**63 - 1, help="draws the --limit sample"),
            batch_size: Optional[int] = typer.Option(None, min=1, max=4096,
                                                     help="prompts per forward pass [default: 32]"),
            threads: Optional[int] = typer.Option(None, min=1, max=1024, help="torch CPU threads"),
            out: Optional[Path] = typer.Option(None, help="output folder [default: the spec's output_dir/offline, "
                                                          "else out/evaluate/offline]")):
    """Table 2: accuracy, per-class and macro precision/recall/F1, confusion matrix, invalid answers and
    latency per sample of every model on a dataset split (Markdown, CSV, LaTeX, PNG)."""
    from toolkit.evaluate.offline import evaluate_offline, report

    spec, refs = _setup(models)
    s = spec.spec if spec else None
    data = dataset or (spec.path(s.dataset) if s else None)
    if data is None:
        raise ValueError("give --dataset DIR (a `toolkit build-dataset` folder)")
    _threads(_pick(threads, s.threads if s else None, None))
    out = out or (spec.path(s.output_dir) / "offline" if s else Path("out/evaluate/offline"))
    result = evaluate_offline(refs, data, split=_pick(split, s.split if s else None, "test"),
                              decoder=_pick(decoder, s.decoder if s else None, "score"),
                              limit=_pick(limit, s.limit if s else None, None),
                              batch_size=_pick(batch_size, s.batch_size if s else None, 32), out=out, seed=seed)
    typer.echo(report(result))


@evaluate_app.command("closed-loop", cls=_ManyValues)
@friendly
def closed_loop(models: list[str] = typer.Argument(..., help=MODELS_HELP),
                scenarios: Optional[list[str]] = typer.Option(None, "--scenarios",
                                                              help="declared names (A B C) or scenario files "
                                                                   "[default: A B C]"),
                episodes: Optional[int] = typer.Option(None, min=1, max=10_000,
                                                       help="episodes per scenario and model [default: 10]"),
                llm_agents: Optional[str] = typer.Option(None, "--llm-agents",
                                                         help="agents per episode flying the model; the rest fly "
                                                              "the rules; `all`: every agent (fleet A/B) "
                                                              "[default: 10]"),
                decoder: Optional[str] = typer.Option(None, help="score | generate [default: score]"),
                workers: Optional[int] = typer.Option(None, min=0, max=1024,
                                                      help="episode processes, an LLM each; 1 = in this "
                                                                 "process; 0 = one per core [default: 0]"),
                seed: Optional[int] = typer.Option(None, min=0, max=2**63 - 1,
                                                   help="draws every episode's traffic and LLM seats"),
                dataset: Optional[Path] = typer.Option(None, help="dataset whose manifest renders the prompts of "
                                                                  "models without a training manifest (bases)"),
                rules: Optional[Path] = typer.Option(None, help="rule spec of the rule-based agents"),
                set_: Optional[list[str]] = Set,
                threads: Optional[int] = typer.Option(None, min=1, max=1024, help="torch CPU threads per process"),
                snapshots: bool = typer.Option(True, help="Figure 3 snapshot per scenario and model"),
                at: Optional[float] = typer.Option(None, "--at", min=0, max=86400,
                                                   help="the snapshot's instant in seconds [default: the one "
                                                        "with the most drones in the air]"),
                executor: str = typer.Option("process", help="where episodes run: process | ray"),
                address: Optional[str] = typer.Option(None, help="Ray cluster address (with --executor ray)"),
                cache: bool = typer.Option(True, help="answer an LLM's repeated prompts from the exact decision "
                                                      "cache (same results, fewer forward passes)"),
                out: Optional[Path] = typer.Option(None, help="output folder [default: the spec's "
                                                              "output_dir/closed_loop, else out/evaluate/closed_loop]")):
    """Table 3: per scenario, episodes with LLM agents among rule-based ones: NMACs/episode (All, L-L, L-R),
    success rate and flight time of the LLM agents, mean ± std, bolded as in the paper; Figure 3 snapshots.
    Every model flies the same traffic draws; with two or more models, a paired comparison against the first
    (A=old.yaml B=new.yaml --llm-agents all: a fleet A/B of two rule specs).
    --set overrides scenario values (traffic.per_route=2)."""
    from toolkit.sim.executor import default_workers
    from toolkit.evaluate.closed_loop import evaluate_closed_loop, print_progress, report, resolve_scenarios
    from toolkit.evaluate.models import DEFAULT_RULES
    from toolkit.spec.manifest import read_manifest
    from toolkit.spec.source import parse_overrides

    spec, refs = _setup(models)
    s = spec.spec if spec else None
    names = scenarios or (s.scenarios if s else ["A", "B", "C"])
    scen = resolve_scenarios(names, base_dir=spec.base if spec else None)
    data = dataset or (spec.path(s.dataset) if s and s.dataset else None)
    fallback = read_manifest(data) if data else None
    overrides = {**(s.scenario_overrides if s else {}), **parse_overrides(set_, "--set (scenario)")}
    n_workers = _pick(workers, s.workers if s else None, 0) or default_workers()
    n_threads = _pick(threads, s.threads if s else None, None)
    _threads(n_threads)
    out = out or (spec.path(s.output_dir) / "closed_loop" if s else Path("out/evaluate/closed_loop"))
    rest = rules or (spec.path(s.rules) if s and s.rules else DEFAULT_RULES)
    result = evaluate_closed_loop(refs, scen, episodes=_pick(episodes, s.episodes if s else None, 10),
                                  llm_agents=_pick(llm_agents, s.llm_agents if s else None, 10),
                                  decoder=_pick(decoder, s.decoder if s else None, "score"), workers=n_workers,
                                  seed=_pick(seed, s.seed if s else None, 0), out=out, overrides=overrides,
                                  rest_rules=rest, fallback_manifest=fallback,
                                  snapshots=snapshots and (s.snapshots if s else True), snapshot_at=at,
                                  threads=n_threads,
                                  progress=print_progress, executor=executor, address=address, cache=cache)
    typer.echo(report(result))


@evaluate_app.command()
@friendly
def nmacs(source: Path = typer.Argument(..., help="a closed-loop output folder or a `toolkit simulate --out` JSON"),
          plot: Optional[Path] = typer.Option(None, help="folder for one PNG per NMAC: both tracks over the last "
                                                         "60 s, coloured by action")):
    """NMAC forensics: NMACs by location class (merge, intersection, route leg, spawn, exit) and nearest
    waypoint, by the rule that last decided each side, and one line per NMAC."""
    from toolkit.evaluate.nmacs import load_nmacs, plot_encounters, report

    events = load_nmacs(source)
    typer.echo(report(events))
    if plot:
        for p in plot_encounters(events, plot):
            typer.echo(f"wrote {p}")
