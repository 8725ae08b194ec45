"""Raw observations -> labelled, rendered rows -> a `datasets.DatasetDict` on disk.

Used by both `build-dataset` (rows from fresh shards) and `relabel` (rows from a stored
dataset): labels come from the compiled rule engine and prompts from the renderer, never
from the simulation run, so either can change without re-simulating.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from toolkit.spec.manifest import INPUTS, DatasetManifest, RuleSetup, read_manifest, write_manifest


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
                     timing: dict[str, float] | None = None, cells=None) -> list[dict[str, Any]]:
    """Add action, rule id, override, decision cell and both TRL prompt formats to raw rows
    (episode, step, ...; `count` and `synthetic` carried over when present). `cells`: the
    engine's CellIndex, when the caller has one."""
    from toolkit.rules.cells import CellIndex

    t = time.perf_counter()
    observations = [r["observation"] for r in raw]  # dicts: both the engine and the renderer take them
    decisions = engine.decide_batch(observations)
    cell_ids = (cells or CellIndex(engine)).ids(observations)
    t1 = time.perf_counter()
    out = []
    for r, obs, d, cell in zip(raw, observations, decisions, cell_ids):
        text = renderer.render(obs, d.action)
        prompt = [{"role": "system", "content": text.system}, {"role": "user", "content": text.user}]
        completion = [{"role": "assistant", "content": text.response}]
        out.append({
            "episode": r["episode"], "step": r["step"], "time_s": r["time_s"], "agent_id": r["agent_id"],
            "observation": json.dumps(r["observation"], sort_keys=True, separators=(",", ":")),
            "action": d.action, "rule_id": d.rule_id, "selected_action": d.selected,
            "override_id": d.override_id, "cell": cell, "count": r.get("count", 1),
            "synthetic": r.get("synthetic", False), "prompt": prompt, "completion": completion,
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
        "cell": Value("string"), "count": Value("int32"), "synthetic": Value("bool"),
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


def publish(out: Path, by_split: dict[str, list[dict]], fields: dict[str, Any], inputs: "Inputs",
            parquet: bool, carry: tuple[str, ...] = ()) -> DatasetManifest:
    """Write a complete dataset beside `out` and switch it in with one rename.

    The new folder gets the rows (DatasetDict, Parquet), copies of the input files (`inputs/`),
    the manifest and the card, and the entries `carry` of the old folder (hard links where the
    file system allows, so shards cost nothing); it is loaded back before the switch, so a
    failure at any point leaves the old dataset as it was."""
    from datasets import load_from_disk
    from datasets.utils.logging import disable_progress_bar

    from toolkit.dataset.card import card_text, package_versions
    from toolkit.files import sha256_text, staging_folder, switch_in, write_atomic

    if not any(by_split.values()):
        raise ValueError(f"{out}: no samples to write")
    disable_progress_bar()
    stats = statistics(by_split)
    content = sha256_text(json.dumps(by_split, sort_keys=True))
    fields = dict(fields)
    files = fields.pop("files")
    with staging_folder(out) as tmp:
        dd = to_dataset_dict(by_split, content)
        dd.save_to_disk(str(tmp))
        if parquet:
            (tmp / "parquet").mkdir()
            for split, ds in dd.items():
                ds.to_parquet(str(tmp / "parquet" / f"{split}.parquet"))
        manifest = DatasetManifest(
            **fields, **inputs.copy_into(tmp), counts={k: len(v) for k, v in by_split.items() if v},
            statistics=stats, determinability={k: v["determinability"] for k, v in stats.items()},
            hashes={"content": content, "files": files}, versions=package_versions())
        write_manifest(tmp, manifest)
        write_atomic(tmp / "README.md", card_text(manifest.model_dump(mode="json"), manifest.command))
        for name in carry:
            if (out / name).exists():
                _link_or_copy(out / name, tmp / name)
        read_manifest(tmp)              # the new folder loads, or the old one stays
        load_from_disk(str(tmp))
        switch_in(tmp, out)
    return manifest


class Inputs:
    """The files labels and prompts come from, copied into every dataset (`inputs/`), so that a
    dataset is self-contained and its manifest names only files inside it. The templates are
    the files the renderer's loader may read (and hashes): none that resolves outside the folder."""

    MAX_FILES, MAX_BYTES = 1000, 64 * 2**20

    def __init__(self, rules: RuleSetup, descriptors: Path, renderer):
        self.rules, self.descriptors, self.renderer = rules, Path(descriptors), renderer

    @property
    def templates(self) -> Path:
        return Path(self.renderer.templates)

    def template_files(self) -> list[Path]:
        found = self.renderer.environment.loader.files()
        if len(found) > self.MAX_FILES or sum(p.stat().st_size for p in found) > self.MAX_BYTES:
            raise ValueError(f"{self.templates}: more than {self.MAX_FILES} files or {self.MAX_BYTES // 2**20} MiB: "
                             "not a templates folder")
        return found

    def copy_into(self, folder: Path) -> dict[str, Any]:
        """Copy the inputs under folder/inputs; the manifest fields that name the copies."""
        base = folder / INPUTS
        (base / "templates").mkdir(parents=True)
        shutil.copyfile(self.rules.path, base / "rules.yaml")
        shutil.copyfile(self.descriptors, base / "descriptors.yaml")
        for p in self.template_files():
            target = base / "templates" / p.relative_to(self.templates)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(p, target)
        return {"rules": self.rules.model_copy(update={"path": Path(INPUTS, "rules.yaml")}),
                "descriptors": f"{INPUTS}/descriptors.yaml", "templates": f"{INPUTS}/templates"}


def _link_or_copy(src: Path, dst: Path) -> None:
    def link(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    if src.is_dir():
        shutil.copytree(src, dst, copy_function=link)
    else:
        link(src, dst)
