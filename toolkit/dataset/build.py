"""`toolkit build-dataset`: dataset spec -> simulated, labelled, rendered Hugging Face dataset.

Everything that can fail on bad input (the spec, the scenario, the rule spec and its
static check, the descriptors, the templates, the proof that the prompts determine the labels
(`toolkit prompts check`; `allow_undetermined` turns a failed proof into a warning), an output
folder that is not this spec's) fails before the first episode is simulated and before anything
is written. The output folder is locked for the build (a second build into it fails at once).
Episodes go to shards/ (resumable; a damaged shard is simulated again), then the rows are
labelled by a fresh rule engine, rendered, split by episode and written whole beside the old
folder with a card, a manifest and copies of the inputs, and switched in with one rename.
"""

from __future__ import annotations

import functools
import json
import re
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from toolkit.dataset.assemble import SPLITS, Inputs, label_and_render, publish, split_of_episodes
from toolkit.dataset.coverage import coverage
from toolkit.dataset.episodes import EpisodeTask, read_shard, shard_path, simulate
from toolkit.dataset.sampling import sample_splits
from toolkit.files import is_inside, output_lock, sha256_file, write_atomic, write_json
from toolkit.prompts import load_renderer
from toolkit.rules import load_rules
from toolkit.prompts.check import check as check_prompts
from toolkit.rules.analysis import NotProved, check, table
from toolkit.rules.cells import CellIndex
from toolkit.sim.executor import default_workers, episode_seed, run_all
from toolkit.spec.dataset import LoadedDatasetSpec, load_dataset_spec
from toolkit.spec.manifest import MANIFEST, RuleSetup
from toolkit.spec.source import SpecError

LOCK = "simulation.lock.json"
INTERVAL = "decision_interval_s"
TABLE_TIMEOUT_S = 900.0  # the solver's wall clock: a loaded machine must not fail a build (~17 s CPU here)


@dataclass
class BuildResult:
    out: Path
    counts: dict[str, int]
    simulated: int
    reused: int
    timing: dict[str, float] = field(default_factory=dict)


def _set_value(value: Any) -> str:
    """An override's value as --set reads it back to the same value: a plain word as it is,
    anything else (numbers, lists, text that YAML would read as another type or cut at `#`) in
    JSON, which is YAML flow syntax."""
    if isinstance(value, str) and re.fullmatch(r"[A-Za-z_][\w./-]*", value) and yaml.safe_load(value) == value:
        return value
    return json.dumps(value)


class Plan:
    """The resolved inputs of a build, loaded and checked before anything runs."""

    def __init__(self, spec_path, overrides: dict[str, Any] | None = None, out: str | Path | None = None,
                 workers: int | None = None):
        from toolkit.sim import load_scenario

        self.loaded: LoadedDatasetSpec = load_dataset_spec(spec_path, overrides)
        self.command = " ".join(["toolkit build-dataset", shlex.quote(json.dumps(str(self.loaded.file))[1:-1]), *(
            f"--set {shlex.quote(f'{k}={_set_value(v)}')}" for k, v in (overrides or {}).items())])
        # what the card says built it, one line, --set included: run again, it builds the same
        s = self.loaded.spec
        self.out = Path(out or s.output.dir)
        self.workers = workers or s.workers or default_workers()
        self.scenario_overrides = {} if s.decision_interval_s is None else \
            {"sim.decision_interval_s": s.decision_interval_s}
        self.scenario = load_scenario(self.loaded.scenario, self.scenario_overrides or None)
        self.rules = RuleSetup(path=self.loaded.rules, parameters=self._rule_parameters(), seed=s.seed)
        self.engine = load_rules(self.rules)
        findings = check(self.engine).findings  # a question left unknown refuses the build too
        if findings:
            f = findings[0]
            raise SpecError(f"fails `toolkit rules check` ({len(findings)} findings; first: {f.kind}: {f.message})",
                            self.loaded.rules)
        self.renderer = load_renderer(descriptors=self.loaded.descriptors, templates=self.loaded.templates,
                                      parameters=self.engine.parameters, overrides=s.descriptor_overrides or None,
                                      actions=self.engine.compiled.actions)
        self.simulation = {  # what the shards depend on; labels and prompts are not part of it
            "scenario_digest": self.scenario.digest, "rules_sha256": sha256_file(self.loaded.rules),
            "rule_parameters": dict(self.rules.parameters), "seed": s.seed}

    def _rule_parameters(self) -> dict[str, float]:
        """The spec's rule parameters with the decision interval the episodes are flown at.

        The interval is the scenario's `sim.decision_interval_s`, or the dataset spec's
        `decision_interval_s` when it sets one; the rule engine's `decision_interval_s` is always
        that value. `rule_parameters.decision_interval_s` may repeat it, never contradict it."""
        s = self.loaded.spec
        interval = self.scenario.sim.decision_interval_s
        given = s.rule_parameters.get(INTERVAL)
        if given is not None and abs(given - interval) > 1e-9 * max(1.0, abs(interval)):
            raise self.loaded.source.error(
                ("rule_parameters", INTERVAL),
                f"{given:g} s contradicts the decision interval the episodes are flown at ({interval:g} s: the "
                "scenario's sim.decision_interval_s, or this spec's decision_interval_s); set decision_interval_s "
                "instead")
        return {**s.rule_parameters, INTERVAL: interval}

    @functools.cached_property
    def decision_table(self):
        """The proven cells of `toolkit rules table` (with witnesses): what coverage counts
        against and augmentation aims at; computed once, when the rows are assembled."""
        try:
            return table(self.engine, timeout=TABLE_TIMEOUT_S)
        except NotProved as exc:
            raise SpecError(f"`toolkit rules table` could not be completed: {exc}", self.loaded.rules) from None

    def tasks(self, missing: list[int]) -> list[EpisodeTask]:
        s = self.loaded.spec
        return [EpisodeTask(e, episode_seed(s.seed, e), str(self.loaded.scenario),
                            tuple(sorted(self.scenario_overrides.items())), self.rules) for e in missing]

    @property
    def shards(self) -> Path:
        return self.out / "shards"

    def check_output(self) -> None:
        """Refuse, without writing anything, an output folder that is a file, lies inside a
        source folder or holds one, holds another simulation's shards, or is someone else's."""
        out, file = self.out, self.loaded.file
        if out.exists() and not out.is_dir():
            raise SpecError(f"output folder {out} is a file", file)
        check_sources(out, {"dataset spec": file, "scenario": self.loaded.scenario, "rule spec": self.loaded.rules,
                            "descriptors": self.loaded.descriptors, "templates": self.loaded.templates},
                      folders={"templates": self.loaded.templates}, where=file)
        lock = out / LOCK
        if lock.exists():
            held = self._held(lock)
            if held != self.simulation:
                diff = sorted(k for k in set(held) | set(self.simulation) if held.get(k) != self.simulation.get(k))
                raise SpecError(f"output folder {out} holds data of a different spec (differs in {diff}); "
                                "choose another --out or delete it", file)
        elif out.exists() and any(out.iterdir()):
            what = "a dataset without simulation shards (a relabel output?)" if (out / MANIFEST).exists() \
                else "no toolkit dataset"
            raise SpecError(f"output folder {out} is not empty and holds {what}; choose another --out", file)

    @staticmethod
    def _held(lock: Path) -> dict:
        try:
            held = json.loads(lock.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            held = exc
        if not isinstance(held, dict):
            raise SpecError(f"damaged ({str(held).splitlines()[0][:120] if held else 'empty'}): it records which "
                            f"simulation the shards belong to; delete {lock.parent} to start over", lock)
        return held

    def claim(self) -> None:
        """Under the output lock: check again, then make the folder this build's."""
        self.check_output()
        self.shards.mkdir(parents=True, exist_ok=True)
        for stale in self.shards.glob(".*.tmp"):  # a temp file of a killed build is never a shard
            stale.unlink()
        write_json(self.out / LOCK, self.simulation)


def check_sources(out: Path, sources: dict[str, Path], folders: dict[str, Path], where: Path) -> None:
    """Refuse an output folder inside a source folder that is hashed file by file (the templates
    folder: the manifest would hash the dataset itself) or one that holds a source (the dataset
    is switched in whole, which would remove it). Beside a spec file is fine: the spec is hashed
    as one file."""
    for what, folder in folders.items():
        if is_inside(out, folder):
            raise SpecError(f"output folder {out} lies inside the {what} folder {folder}: keep outputs out of "
                            "source folders", where)
    for what, src in sources.items():
        if is_inside(src, out):
            raise SpecError(f"output folder {out} holds the {what} {src}: writing the dataset would replace it", where)


def prompt_verdict(plan: Plan, allow_undetermined: bool = False) -> dict[str, Any]:
    """`toolkit prompts check` on the plan: its verdict for the card; a build refuses a spec whose
    prompts are not proven to determine the labels unless `allow_undetermined` (then a warning)."""
    report = check_prompts(plan.engine, plan.renderer)
    verdict = report.verdict()
    if report.status != "proven":
        what = (f"counterexample: {report.counterexample.suggestions[0]}" if report.counterexample
                else f"undecided: {report.reason}")
        message = (f"the prompts are not proven to determine the labels (`toolkit prompts check`: {what})")
        if not allow_undetermined:
            raise SpecError(message + "; --allow-undetermined builds anyway", plan.loaded.file)
        print(f"warning: {plan.loaded.file}: {message}; building anyway (--allow-undetermined)", file=sys.stderr)
    return verdict


def build(spec_path, overrides: dict[str, Any] | None = None, out: str | Path | None = None,
          workers: int | None = None, progress: bool = True, executor: str = "process",
          address: str | None = None, retries: int = 1, allow_undetermined: bool = False) -> BuildResult:
    t0 = time.perf_counter()
    plan = Plan(spec_path, overrides, out, workers)
    verdict = prompt_verdict(plan, allow_undetermined)
    plan.check_output()
    with output_lock(plan.out):
        plan.claim()
        s = plan.loaded.spec
        episodes = list(range(s.episodes))
        todo = [e for e in episodes if not shard_path(plan.shards, e).exists()]
        reused = len(episodes) - len(todo)
        timing = {"check_s": time.perf_counter() - t0, "simulate_s": 0.0}
        with _progress(progress, len(episodes), reused) as advance:
            while True:
                t1 = time.perf_counter()
                _simulate(plan, todo, advance, executor, address, retries)
                timing["simulate_s"] += time.perf_counter() - t1
                t2 = time.perf_counter()
                docs = {e: read_shard(shard_path(plan.shards, e)) for e in episodes}
                timing["read_s"] = time.perf_counter() - t2
                damaged = [e for e, doc in docs.items() if doc is None or doc.get("seed") != episode_seed(s.seed, e)]
                if not damaged:
                    break
                if set(damaged) & set(todo):
                    raise RuntimeError(f"shards {damaged} of {plan.shards} are damaged right after being written")
                reused -= len(damaged)
                for e in damaged:   # truncated or foreign: simulate that episode again
                    shard_path(plan.shards, e).unlink()
                todo = damaged
        counts = assemble(plan, docs, timing, verdict)
    timing["total_s"] = time.perf_counter() - t0
    return BuildResult(plan.out, counts, len(episodes) - reused, reused, timing)


def _simulate(plan: Plan, todo: list[int], advance, executor: str, address: str | None, retries: int) -> None:
    """Simulate the episodes `todo`, each shard written as it arrives; fail if any failed every attempt."""
    def store(record: dict) -> None:
        if not record.get("error"):
            write_atomic(shard_path(plan.shards, record["episode"]), record.pop("text"))
            advance(record["episode"], record["rows"])

    records = run_all(plan.tasks(todo), simulate, plan.workers, retries, progress=store, executor=executor,
                      address=address, identity=lambda t: {"episode": t.episode})
    failed = [r for r in records if r.get("error")]
    if failed:
        raise RuntimeError(f"{plan.out}: {len(failed)} of {len(records)} episodes failed after {retries + 1} attempts "
                           f"(episode {failed[0]['episode']}: {failed[0]['error']}); the finished shards are kept: "
                           "run the build again to resume")


def assemble(plan: Plan, docs: dict[int, dict], timing: dict[str, float],
             prompt_check: dict[str, Any] | None = None) -> dict[str, int]:
    s = plan.loaded.spec
    raw = []
    for e, doc in sorted(docs.items()):
        rows = [r for r in doc["rows"] if r["observation"]["ownship"]["config"] in s.record.configs
                and r["step"] % (plan.scenario.sim.decision_steps * s.record.every) == 0]
        raw += [{"episode": e, **r} for r in rows]
    if not raw:
        raise SpecError(f"the build yields no samples ({s.episodes} episodes, record {s.record.model_dump()}, a "
                        f"decision every {plan.scenario.sim.decision_interval_s:g} s): nothing to write",
                        plan.loaded.file)
    cells = CellIndex(plan.engine)
    rows = label_and_render(raw, plan.engine, plan.renderer, timing, cells=cells)
    disagree = sum(r["sim_action"] != row["action"] for r, row in zip(raw, rows))
    if disagree:
        raise RuntimeError(f"{disagree} labels differ from the actions the rule policy flew; "
                           "the engine is not deterministic for this spec")
    split = split_of_episodes(list(range(s.episodes)), s.splits.model_dump(), s.seed)
    by_split = {name: [r for r in rows if split[r["episode"]] == name] for name in SPLITS}
    t = time.perf_counter()
    by_split = sample_splits(by_split, s, plan.engine, plan.renderer, cells, plan.decision_table.cells,
                             plan.loaded.source.error)
    timing["sample_s"] = time.perf_counter() - t
    t = time.perf_counter()
    files = {"dataset_spec": sha256_file(plan.loaded.file), "rules": sha256_file(plan.loaded.rules),
             "scenario_digest": plan.scenario.digest, **plan.renderer.hashes()}
    publish(plan.out, by_split, {
        "name": s.name, "command": plan.command, "spec": plan.loaded.resolved(),
        "seed": s.seed, "episodes": s.episodes, "episode_splits": {str(e): name for e, name in sorted(split.items())},
        "simulation": plan.simulation, "rule_parameters": plan.engine.parameters,
        "actions": [dict(a) for a in plan.engine.compiled.actions.template_data()],
        "descriptor_overrides": s.descriptor_overrides, "files": files,
        "coverage": coverage(by_split, plan.decision_table.cells, s.coverage.min_rule_samples),
        **({"prompt_check": prompt_check} if prompt_check is not None else {})},
        Inputs(plan.rules, plan.loaded.descriptors, plan.renderer), s.output.parquet, carry=("shards", LOCK))
    timing["write_s"] = time.perf_counter() - t
    return {k: len(v) for k, v in by_split.items()}


class _progress:
    """A rich progress bar over episodes with a samples/s readout (silent when disabled)."""

    def __init__(self, enabled: bool, total: int, done: int):
        self.enabled, self.total, self.done, self.samples = enabled, total, done, 0

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(TextColumn("simulating episodes"), BarColumn(), MofNCompleteColumn(),
                                TextColumn("{task.fields[samples]} samples, {task.fields[rate]:.0f}/s"),
                                TimeElapsedColumn(), transient=False)
            self.bar.start()
            self.task = self.bar.add_task("episodes", total=self.total, completed=self.done, samples=0, rate=0.0)
            self.t0 = time.perf_counter()
        return self.advance

    def advance(self, episode: int, rows: int) -> None:
        self.samples += rows
        if self.enabled:
            rate = self.samples / max(time.perf_counter() - self.t0, 1e-9)
            self.bar.update(self.task, advance=1, samples=self.samples, rate=rate)

    def __exit__(self, *exc):
        if self.enabled:
            self.bar.stop()
