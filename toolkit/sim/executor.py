"""One parallel executor for simulated episodes: dataset builds and closed-loop evaluation.

`run_all(tasks, worker, ...)` runs `worker(task)` for every task in this process (workers=1),
in a pool of spawned processes, or on a Ray cluster, and retries each failure `retries`
times. A failure is a worker that raised, a record it returned with an `error`, or a worker
process that died (killed, out of memory): the tasks it had in flight fail, the others go on.
Every task ends as one record, returned in task order: `attempts` says how many runs it took,
`first_error` what went wrong first when a retry was needed, and `error` is set on a task that
failed every attempt (never dropped silently; what that means is the caller's to decide).

Spawned, not forked, processes: BlueSky is a per-process singleton that a fork would share.
`init(*initargs)` runs once in every worker process before its first task (on Ray too).

`episode_seed` is the one mapping from a run's seed and an episode index to the episode's
seed; `stream` keeps the episodes of different uses apart (a dataset's episode 3 and a
closed-loop evaluation's episode 3 of the same seed fly different traffic).
"""

from __future__ import annotations

import os
import traceback
import uuid
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import fields, is_dataclass, replace
from multiprocessing import get_context
from typing import Any, Callable, Sequence

import numpy as np

DATASET_STREAM = 0          # build-dataset's episodes
CLOSED_LOOP_STREAM = 0x5EED  # closed-loop evaluation's episodes
EXECUTORS = ("process", "ray")


def episode_seed(seed: int, episode: int, stream: int = DATASET_STREAM) -> int:
    """Independent, reproducible per-episode seeds from a run's seed (numpy SeedSequence)."""
    return int(np.random.SeedSequence([seed, episode, stream]).generate_state(1)[0])


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def _call(worker: Callable[[Any], dict], task: Any) -> dict:
    """Run one task; an exception becomes an error record (so a pool never loses the task)."""
    try:
        return worker(task)
    except Exception as exc:  # noqa: BLE001 - reported and retried by run_all
        return {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=8)}


def _with_attempt(task: Any, attempt: int) -> Any:
    """A task dataclass with an `attempt` field is told which attempt this is."""
    if is_dataclass(task) and any(f.name == "attempt" for f in fields(task)):
        return replace(task, attempt=attempt)
    return task


def run_all(tasks: Sequence[Any], worker: Callable[[Any], dict], workers: int, retries: int = 1,
            init: Callable | None = None, initargs: tuple = (), progress: Callable[[dict], None] | None = None,
            executor: str = "process", address: str | None = None,
            identity: Callable[[Any], dict] | None = None) -> list[dict]:
    """Every task's final record, in task order (see the module docstring).

    `progress(record)` is called once per task as it settles, in completion order; it may trim
    the record (drop a payload it has stored). `identity(task)` gives fields every record of the
    task starts from (the only ones of a task whose worker died). `executor`: "process" (local, `workers` processes) or
    "ray" (the cluster at `address`, or a local Ray)."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r} ({' | '.join(EXECUTORS)})")
    if retries < 0:
        raise ValueError(f"retries must be >= 0 (got {retries})")
    identity = identity or (lambda task: {})
    final: dict[int, dict] = {}
    first_error: dict[int, str] = {}
    attempts = {i: 1 for i in range(len(tasks))}

    def settle(i: int, record: dict) -> bool:
        """Record task i's outcome; True when it failed and gets another attempt."""
        if record.get("error") and attempts[i] <= retries:
            first_error.setdefault(i, record["error"])
            attempts[i] += 1
            return True
        if i in first_error:
            record = {**record, "first_error": first_error[i]}
        final[i] = {**record, "attempts": attempts[i]}
        if progress:
            progress(final[i])
        return False

    def attempt(i: int) -> Any:
        return _with_attempt(tasks[i], attempts[i])

    if not tasks:
        return []
    if executor == "ray":
        _run_ray(tasks, worker, attempt, settle, identity, init, initargs, address)
    elif workers <= 1:
        if init:
            init(*initargs)
        for i in range(len(tasks)):
            while settle(i, {**identity(tasks[i]), **_call(worker, attempt(i))}):
                pass
    else:
        _run_pool(tasks, worker, attempt, settle, identity, workers, init, initargs)
    return [final[i] for i in range(len(tasks))]


def _run_pool(tasks, worker, attempt, settle, identity, workers, init, initargs) -> None:
    todo = list(range(len(tasks)))     # waiting; at most `workers` in flight, so a dead worker
    while todo:                         # costs only the episodes that were running
        pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=get_context("spawn"),
                                   initializer=init, initargs=initargs)
        running: dict = {}
        try:
            while todo or running:
                while todo and len(running) < workers:
                    i = todo.pop(0)
                    running[pool.submit(_call, worker, attempt(i))] = i
                done, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for f in done:
                    i = running.pop(f)
                    try:
                        record = f.result()
                    except BrokenProcessPool:
                        running[f] = i
                        raise
                    except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                        record = {"error": f"{type(exc).__name__}: {exc}"}
                    if settle(i, {**identity(tasks[i]), **record}):
                        todo.insert(0, i)
        except BrokenProcessPool as exc:   # a worker died: the tasks in flight failed
            for i in list(running.values()):
                if settle(i, {**identity(tasks[i]), "error": f"worker process died ({exc})"}):
                    todo.insert(0, i)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


_INITIALISED: set[str] = set()


def _ray_call(token: str, init, initargs: tuple, worker, task) -> dict:
    """On a Ray worker: the run's `init` once per process, then the task."""
    if init and token not in _INITIALISED:
        init(*initargs)
        _INITIALISED.add(token)
    return _call(worker, task)


def _run_ray(tasks, worker, attempt, settle, identity, init, initargs, address) -> None:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--executor ray needs the ray extra: pip install 'uas-deconfliction-toolkit[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(max_retries=0)(_ray_call)   # retries are counted here, the same as in a pool
    token = uuid.uuid4().hex
    running = {remote.remote(token, init, initargs, worker, attempt(i)): i for i in range(len(tasks))}
    try:
        while running:
            ready, _ = ray.wait(list(running), num_returns=1)
            i = running.pop(ready[0])
            try:
                record = ray.get(ready[0])
            except Exception as exc:  # noqa: BLE001 - a worker that died, a result that did not arrive
                record = {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"}
            if settle(i, {**identity(tasks[i]), **record}):
                running[remote.remote(token, init, initargs, worker, attempt(i))] = i
    except BaseException:
        for ref in running:
            ray.cancel(ref)
        raise


__all__ = ["CLOSED_LOOP_STREAM", "DATASET_STREAM", "EXECUTORS", "default_workers", "episode_seed", "run_all"]
