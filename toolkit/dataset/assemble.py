"""Raw observations -> labelled, rendered rows -> a `datasets.DatasetDict` on disk.

Used by both `build-dataset` (rows from fresh shards) and `relabel` (rows from a stored
dataset): labels come from the compiled rule engine and prompts from the renderer, never
from the simulation run, so either can change without re-simulating.
"""

from __future__ import annotations

import json
import shutil
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Iterable

import numpy as np


SPLITS = ("train", "validation", "test")


def split_of_episodes(episodes: list[int], fractions: dict[str, float], seed: int) -> dict[int, str]:
    """Whole episodes to splits: a seeded shuffle cut by the fractions (rounded, train gets the rest)."""
    order = list(np.random.default_rng(seed).permutation(sorted(episodes)))
    n = len(order)
    n_val = int(round(fractions["validation"] * n))
    n_test = int(round(fractions["test"] * n))
    if n >= 3:  # every non-zero split gets at least one episode
        n_val = max(n_val, 1 if fractions["validation"] > 0 else 0)
        n_test = max(n_test, 1 if fractions["test"] > 0 else 0)
    out = {}
    for k, e in enumerate(order):
        out[int(e)] = "validation" if k < n_val else "test" if k < n_val + n_test else "train"
    return out


def label_and_render(raw: list[dict[str, Any]], engine, renderer,
                     timing: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """Add action, rule id, override and both TRL prompt formats to raw rows (episode, step, ...)."""
    t = time.perf_counter()
    observations = [r["observation"] for r in raw]  # dicts: both the engine and the renderer take them
    decisions = engine.decide_batch(observations)
    t1 = time.perf_counter()
    out = []
    for r, obs, d in zip(raw, observations, decisions):
        text = renderer.render(obs, d.action)
        prompt = [{"role": "system", "content": text.system}, {"role": "user", "content": text.user}]
        completion = [{"role": "assistant", "content": text.response}]
        out.append({
            "episode": r["episode"], "step": r["step"], "time_s": r["time_s"], "agent_id": r["agent_id"],
            "observation": json.dumps(r["observation"], sort_keys=True, separators=(",", ":")),
            "action": d.action, "rule_id": d.rule_id, "selected_action": d.selected,
            "override_id": d.override_id, "prompt": prompt, "completion": completion,
            "messages": prompt + completion, "target": text.response,
        })
    if timing is not None:
        timing["label_s"] = t1 - t
        timing["render_s"] = time.perf_counter() - t1
    return out


def features():
    from datasets import Features, Value

    msg = [{"role": Value("string"), "content": Value("string")}]
    return Features({
        "episode": Value("int32"), "step": Value("int32"), "time_s": Value("float64"),
        "agent_id": Value("string"), "observation": Value("string"), "action": Value("string"),
        "rule_id": Value("string"), "selected_action": Value("string"), "override_id": Value("string"),
        "prompt": msg, "completion": msg, "messages": msg, "target": Value("string")})


def to_dataset_dict(rows_by_split: dict[str, list[dict]], fingerprint_seed: str):
    """A DatasetDict with fixed features and fingerprints, so the bytes on disk are reproducible."""
    import pyarrow as pa
    from datasets import Dataset, DatasetDict

    feats = features()
    out = {}
    for split in SPLITS:  # an empty split cannot be loaded back by datasets, so it is left out
        if rows_by_split.get(split):
            table = pa.Table.from_pylist(rows_by_split[split], schema=feats.arrow_schema)
            out[split] = Dataset(table, fingerprint=f"{fingerprint_seed[:16]}-{split}")
    return DatasetDict(out)


def save(dd, folder: Path, parquet: bool) -> None:
    """Save next to the target and swap in, so a crash never leaves a half-written dataset."""
    from datasets.utils.logging import disable_progress_bar

    disable_progress_bar()
    tmp = folder / ".assemble.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    dd.save_to_disk(str(tmp / "hf"))
    if parquet:
        (tmp / "hf" / "parquet").mkdir()
        for split, ds in dd.items():
            ds.to_parquet(str(tmp / "hf" / "parquet" / f"{split}.parquet"))
    for split in set(SPLITS) - set(dd):  # a split of an earlier build that is now empty
        shutil.rmtree(folder / split, ignore_errors=True)
    for entry in sorted((tmp / "hf").iterdir()):
        target = folder / entry.name
        if target.is_dir():
            old = folder / f".old-{entry.name}"
            shutil.rmtree(old, ignore_errors=True)
            target.rename(old)
            entry.rename(target)
            shutil.rmtree(old)
        else:
            entry.replace(target)
    shutil.rmtree(tmp)


def determinability(rows: Iterable[dict]) -> dict[str, Any]:
    """The accuracy ceiling of any model that sees only the prompt.

    Samples are grouped by their rendered prompt text; a group whose samples carry
    different labels can at best be answered with its majority label.
    """
    groups: dict[str, Counter] = defaultdict(Counter)
    for r in rows:
        groups[r["prompt"][0]["content"] + "\x00" + r["prompt"][1]["content"]][r["action"]] += 1
    n = sum(sum(c.values()) for c in groups.values())
    ambiguous = [c for c in groups.values() if len(c) > 1]
    best = sum(max(c.values()) for c in groups.values())
    return {"samples": n, "distinct_prompts": len(groups),
            "ambiguous_prompts": len(ambiguous),
            "samples_with_conflicting_labels": sum(sum(c.values()) for c in ambiguous),
            "ceiling": best / n if n else None}


def statistics(rows_by_split: dict[str, list[dict]]) -> dict[str, Any]:
    stats = {}
    for split, rows in rows_by_split.items():
        if not rows:
            continue
        stats[split] = {
            "samples": len(rows), "episodes": len({r["episode"] for r in rows}),
            "actions": dict(sorted(Counter(r["action"] for r in rows).items())),
            "rules": dict(sorted(Counter(r["rule_id"] for r in rows).items())),
            "overrides": dict(sorted(Counter(r["override_id"] for r in rows if r["override_id"]).items())),
            "determinability": determinability(rows)}
    return stats


def publish(out: Path, by_split: dict[str, list[dict]], manifest: dict[str, Any], parquet: bool,
            command: str) -> dict[str, Any]:
    """Write the dataset, then its manifest (statistics, hashes, versions) and card."""
    from toolkit.dataset.card import card_text, package_versions
    from toolkit.files import sha256_text, write_atomic, write_json

    manifest = dict(manifest)
    files = manifest.pop("files", {})
    stats = statistics(by_split)
    content = sha256_text(json.dumps(by_split, sort_keys=True))
    manifest = {**manifest, "counts": {k: len(v) for k, v in by_split.items()}, "statistics": stats,
                "determinability": {k: v["determinability"] for k, v in stats.items()},
                "hashes": {"content": content, "files": files},
                "versions": package_versions()}
    save(to_dataset_dict(by_split, content), out, parquet)
    write_json(out / "manifest.json", manifest)
    write_atomic(out / "README.md", card_text(manifest, command))
    return manifest
