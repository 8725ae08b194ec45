"""Simulate dataset episodes, one shard file per episode (run by toolkit.sim.executor).

A shard holds the raw observations of one episode (labels and prompts are derived later,
so they can change without re-simulating). It is written atomically, so an interrupted
build loses at most the episodes in flight and a rerun simulates only what is missing.
BlueSky is a per-process singleton: each worker starts it once and resets it per episode.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from toolkit.spec.manifest import RuleSetup


@dataclass(frozen=True)
class EpisodeTask:
    """Everything a worker needs to simulate one episode (picklable, no live objects)."""

    episode: int
    seed: int
    scenario: str
    scenario_overrides: tuple[tuple[str, Any], ...]
    rules: RuleSetup              # its decision_interval_s is the scenario's (the build checks)


def shard_path(folder: Path, episode: int) -> Path:
    return folder / f"episode-{episode:05d}.json"


_CACHE: dict[tuple, Any] = {}


def _loaded(task: EpisodeTask):
    """Scenario and rule policy, loaded once per worker process."""
    from toolkit.rules import load_rules
    from toolkit.sim import RulePolicy, load_scenario

    key = (task.scenario, task.scenario_overrides, task.rules.model_dump_json())
    if key not in _CACHE:
        scenario = load_scenario(task.scenario, dict(task.scenario_overrides) or None)
        policy = RulePolicy(load_rules(task.rules), name="rules")
        _CACHE.clear()
        _CACHE[key] = (scenario, policy)
    return _CACHE[key]


def simulate(task: EpisodeTask) -> dict[str, Any]:
    """Fly one episode with the rule policy; returns {episode, rows, text: the shard}.

    The caller writes the shard, so a worker on another machine (Ray) needs no shared disk."""
    from toolkit.sim import run_episode

    scenario, policy = _loaded(task)
    result = run_episode(scenario, task.seed, policy, record_observations=True)
    rows = [{"step": step, "time_s": round(t, 6), "agent_id": agent, "observation": obs.model_dump(mode="json"),
             "sim_action": action}
            for (step, t, agent, obs), action in zip(result.observations, result.actions)]
    summary = result.summary()
    doc = {"episode": task.episode, "seed": task.seed, "summary": summary, "rows": rows}
    return {"episode": task.episode, "rows": len(rows), "text": json.dumps(doc, sort_keys=True, separators=(",", ":"))}


def read_shard(path: Path) -> dict | None:
    """A shard's document, or None when it is not a complete shard (truncated, damaged): the
    build then simulates that episode again."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    ok = isinstance(doc, dict) and isinstance(doc.get("rows"), list) and all(
        isinstance(r, dict) and {"step", "time_s", "agent_id", "observation", "sim_action"} <= r.keys()
        for r in doc["rows"])
    return doc if ok else None
