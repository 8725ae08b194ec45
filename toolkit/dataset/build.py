"""`toolkit build-dataset`: dataset spec -> simulated, labelled, rendered Hugging Face dataset.

Everything that can fail on bad input (the spec, the scenario, the rule spec and its
static check, the descriptors, the templates, the proof that the prompts determine the labels
(`toolkit prompts check`; `allow_undetermined` turns a failed proof into a warning), an output
folder of another spec) fails before the first episode is simulated. Episodes go to shards/ (resumable), then the rows
are labelled by a fresh rule engine, rendered, split by episode and written with a card
and a manifest of hashes.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit.dataset.assemble import SPLITS, label_and_render, publish, split_of_episodes
from toolkit.dataset.episodes import (EpisodeTask, default_workers, episode_seed, read_shard, run_tasks,
                                      shard_path)
from toolkit.files import sha256_file, write_json
from toolkit.prompts import load_renderer
from toolkit.prompts.check import check as check_prompts
from toolkit.rules import load_engine
from toolkit.rules.analysis import check
from toolkit.spec.dataset import LoadedDatasetSpec, load_dataset_spec
from toolkit.spec.source import SpecError

LOCK = "simulation.lock.json"


@dataclass
class BuildResult:
    out: Path
    counts: dict[str, int]
    simulated: int
    reused: int
    timing: dict[str, float] = field(default_factory=dict)


class Plan:
    """The resolved inputs of a build, loaded and checked before anything runs."""

    def __init__(self, spec_path, overrides: dict[str, Any] | None = None, out: str | Path | None = None,
                 workers: int | None = None):
        from toolkit.sim import load_scenario

        self.loaded: LoadedDatasetSpec = load_dataset_spec(spec_path, overrides)
        s = self.loaded.spec
        self.out = Path(out or s.output.dir)
        self.workers = workers or s.workers or default_workers()
        self.scenario_overrides = {} if s.decision_interval_s is None else \
            {"sim.decision_interval_s": s.decision_interval_s}
        self.scenario = load_scenario(self.loaded.scenario, self.scenario_overrides or None)
        self.rule_parameters = {**s.rule_parameters, "decision_interval_s": self.scenario.sim.decision_interval_s}
        self.engine = load_engine(self.loaded.rules, self.rule_parameters, seed=s.seed)
        findings = check(self.engine).findings  # a question left unknown refuses the build too
        if findings:
            f = findings[0]
            raise SpecError(f"fails `toolkit rules check` ({len(findings)} findings; first: {f.kind}: {f.message})",
                            self.loaded.rules)
        self.renderer = load_renderer(descriptors=self.loaded.descriptors, templates=self.loaded.templates,
                                      parameters=self.engine.parameters, overrides=s.descriptor_overrides or None)
        self.simulation = {  # what the shards depend on; labels and prompts are not part of it
            "scenario_digest": self.scenario.digest, "rules_sha256": sha256_file(self.loaded.rules),
            "rule_parameters": self.rule_parameters, "seed": s.seed}

    def tasks(self, missing: list[int]) -> list[EpisodeTask]:
        s = self.loaded.spec
        return [EpisodeTask(e, episode_seed(s.seed, e), str(self.loaded.scenario),
                            tuple(sorted(self.scenario_overrides.items())), str(self.loaded.rules),
                            tuple(sorted(self.rule_parameters.items())), s.seed, str(shard_path(self.shards, e)))
                for e in missing]

    @property
    def shards(self) -> Path:
        return self.out / "shards"

    def guard(self) -> None:
        """Refuse an output folder that holds another simulation's shards; claim an empty one."""
        lock = self.out / LOCK
        if lock.exists():
            held = json.loads(lock.read_text())
            if held != self.simulation:
                diff = sorted(k for k in set(held) | set(self.simulation) if held.get(k) != self.simulation.get(k))
                raise SpecError(f"output folder {self.out} holds data of a different spec (differs in {diff}); "
                                "choose another --out or delete it", self.loaded.file)
        elif self.out.exists() and any(self.out.iterdir()):
            raise SpecError(f"output folder {self.out} is not empty and holds no toolkit dataset", self.loaded.file)
        self.shards.mkdir(parents=True, exist_ok=True)
        for stale in self.shards.glob(".*.tmp"):  # a temp file of a killed build is never a shard
            stale.unlink()
        write_json(lock, self.simulation)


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
          address: str | None = None, allow_undetermined: bool = False) -> BuildResult:
    t0 = time.perf_counter()
    plan = Plan(spec_path, overrides, out, workers)
    verdict = prompt_verdict(plan, allow_undetermined)
    plan.guard()
    checked = time.perf_counter() - t0
    s = plan.loaded.spec
    episodes = list(range(s.episodes))
    missing = [e for e in episodes if not shard_path(plan.shards, e).exists()]
    timing = {"check_s": checked}
    t1 = time.perf_counter()
    with _progress(progress, len(episodes), len(episodes) - len(missing)) as advance:
        run_tasks(plan.tasks(missing), plan.workers, advance, executor, address)
    timing["simulate_s"] = time.perf_counter() - t1
    counts = assemble(plan, timing, verdict)
    timing["total_s"] = time.perf_counter() - t0
    return BuildResult(plan.out, counts, len(missing), len(episodes) - len(missing), timing)


def assemble(plan: Plan, timing: dict[str, float], prompt_check: dict[str, Any] | None = None) -> dict[str, int]:
    s = plan.loaded.spec
    t = time.perf_counter()
    raw = []
    for e in range(s.episodes):
        doc = read_shard(shard_path(plan.shards, e))
        rows = [r for r in doc["rows"] if r["observation"]["ownship"]["config"] in s.record.configs
                and r["step"] % (plan.scenario.sim.decision_steps * s.record.every) == 0]
        raw += [{"episode": e, **r} for r in rows]
    timing["read_s"] = time.perf_counter() - t
    rows = label_and_render(raw, plan.engine, plan.renderer, timing)
    disagree = sum(r["sim_action"] != row["action"] for r, row in zip(raw, rows))
    if disagree:
        raise RuntimeError(f"{disagree} labels differ from the actions the rule policy flew; "
                           "the engine is not deterministic for this spec")
    split = split_of_episodes(list(range(s.episodes)), s.splits.model_dump(), s.seed)
    by_split = {name: [r for r in rows if split[r["episode"]] == name] for name in SPLITS}
    t = time.perf_counter()
    files = {"dataset_spec": sha256_file(plan.loaded.file), "rules": sha256_file(plan.loaded.rules),
             "scenario_digest": plan.scenario.digest, **plan.renderer.hashes()}
    publish(plan.out, by_split, {
        "name": s.name, "spec": plan.loaded.resolved(), "seed": s.seed, "episodes": s.episodes,
        "episode_splits": {str(e): name for e, name in sorted(split.items())},
        "simulation": plan.simulation, "rule_parameters": plan.engine.parameters,
        "rule_overrides": plan.rule_parameters,
        "descriptor_overrides": s.descriptor_overrides, "files": files,
        **({"prompt_check": prompt_check} if prompt_check is not None else {})},
        s.output.parquet, f"toolkit build-dataset {plan.loaded.file}")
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
