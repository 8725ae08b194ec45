"""Simulate dataset episodes, one shard file per episode, in a pool of processes.

A shard holds the raw observations of one episode (labels and prompts are derived later,
so they can change without re-simulating). It is written atomically, so an interrupted
build loses at most the episodes in flight and a rerun simulates only what is missing.
BlueSky is a per-process singleton: each worker starts it once and resets it per episode.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from toolkit.files import write_atomic


@dataclass(frozen=True)
class EpisodeTask:
    """Everything a worker needs to simulate one episode (picklable, no live objects)."""

    episode: int
    seed: int
    scenario: str
    scenario_overrides: tuple[tuple[str, Any], ...]
    rules: str
    rule_parameters: tuple[tuple[str, float], ...]
    engine_seed: int
    shard: str


def episode_seed(seed: int, episode: int) -> int:
    """Independent, reproducible per-episode seeds from the dataset seed."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def shard_path(folder: Path, episode: int) -> Path:
    return folder / f"episode-{episode:05d}.json"


_CACHE: dict[tuple, Any] = {}


def _loaded(task: EpisodeTask):
    """Scenario and rule policy, loaded once per worker process."""
    from toolkit.sim import load_scenario, rule_policy

    key = (task.scenario, task.scenario_overrides, task.rules, task.rule_parameters, task.engine_seed)
    if key not in _CACHE:
        scenario = load_scenario(task.scenario, dict(task.scenario_overrides) or None)
        policy = rule_policy(task.rules, scenario.sim.decision_interval_s, dict(task.rule_parameters),
                             seed=task.engine_seed)
        _CACHE.clear()
        _CACHE[key] = (scenario, policy)
    return _CACHE[key]


def simulate(task: EpisodeTask) -> tuple[int, int, str]:
    """Fly one episode with the rule policy; returns (episode, rows, shard text).

    The caller writes the shard, so a worker on another machine (Ray) needs no shared disk."""
    from toolkit.sim import run_episode

    scenario, policy = _loaded(task)
    result = run_episode(scenario, task.seed, policy, record_observations=True)
    rows = [{"step": step, "time_s": round(t, 6), "agent_id": agent, "observation": obs.model_dump(mode="json"),
             "sim_action": action}
            for (step, t, agent, obs), action in zip(result.observations, result.actions)]
    summary = result.summary()
    doc = {"episode": task.episode, "seed": task.seed, "summary": summary, "rows": rows}
    return task.episode, len(rows), json.dumps(doc, sort_keys=True, separators=(",", ":"))


def run_tasks(tasks: Iterable[EpisodeTask], workers: int, done: Callable[[int, int], None],
              executor: str = "process", address: str | None = None) -> None:
    """Simulate tasks and write each shard as it arrives, calling done(episode, rows).

    executor: "process" (a local pool of `workers` processes, in-process for 1) or "ray"
    (the same tasks on a Ray cluster at `address`, or a local Ray when none is given)."""
    tasks = list(tasks)
    by_episode = {t.episode: t for t in tasks}

    def finish(episode: int, rows: int, text: str) -> None:
        write_atomic(by_episode[episode].shard, text)
        done(episode, rows)

    if not tasks:
        return
    if executor == "ray":
        return _run_ray(tasks, finish, address)
    if executor != "process":
        raise ValueError(f"unknown executor {executor!r} (process | ray)")
    if workers <= 1:
        for t in tasks:
            finish(*simulate(t))
        return
    # spawn, not fork: a forked BlueSky singleton would share its state with the parent
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=get_context("spawn")) as pool:
        pending = {pool.submit(simulate, t) for t in tasks}
        try:
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    finish(*f.result())
        except BaseException:
            for f in pending:
                f.cancel()
            raise


def _run_ray(tasks: list[EpisodeTask], finish: Callable, address: str | None) -> None:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--executor ray needs the ray extra: pip install -e '.[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(simulate)
    pending = [remote.remote(t) for t in tasks]
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            finish(*ray.get(ready[0]))
    except BaseException:
        for ref in pending:
            ray.cancel(ref)
        raise


def read_shard(path: Path) -> dict:
    return json.loads(Path(path).read_text(encoding="utf-8"))


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
