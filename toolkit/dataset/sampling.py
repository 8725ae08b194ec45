"""Declared sampling of a dataset's splits: `dedup`, `augment` and `balance` of the dataset spec.

Applied in that order to each split's labelled rows, after the split by episode (no sample
moves between splits):

- `dedup: prompt`: one row per distinct (prompt, label, cell); the first row of each group
  stays, its `count` says how many rows it stands for (counts sum to the rows before). A prompt
  that carries two labels keeps one row per label, so the determinability ceiling stays
  visible; one that stands for observations of two decision cells keeps one row per cell, so
  coverage and per-cell evaluation (weighted by `count`) count exactly what was recorded.
- `augment: {cover: cells, per_cell: N, splits}`: for every feasible cell (of the static
  analysis) that the split's rows never reach, N synthetic rows: recorded observations of that
  split with a seeded random subset of the spec's input fields set to the cell's witness values
  (the share set grows each round, and the last round sets them all, which always lands), kept
  when the engine places them in the target cell; the fewest-changed candidates win. Their
  label is the engine's decision on the perturbed observation; `synthetic` is true.
- `balance: {by, max_share, min_count, splits}`: groups (by action, rule or cell) smaller
  than min_count are oversampled with replacement (seeded), then every group is cut (seeded,
  without replacement) to the largest size c with c <= max_share x the split's new total.

Every random choice comes from a generator seeded by the spec seed, the split and the step,
so the same spec and seed give the same rows in the same order.
"""

from __future__ import annotations

import json
from collections import defaultdict
from typing import Any, Callable, Sequence

import numpy as np

from toolkit.spec.observation import Observation

SPLIT_INDEX = {"train": 0, "validation": 1, "test": 2}
FRACTIONS = (0.1, 0.25, 0.5, 1.0)   # share of the input fields set to the witness's, per round
CANDIDATES = 32                     # candidates per target cell and round


def rng_for(seed: int, split: str, step: str) -> np.random.Generator:
    return np.random.default_rng([seed, SPLIT_INDEX[split], {"augment": 1, "balance": 2}[step]])


def prompt_key(row: dict) -> str:
    return "\x00".join(m["content"] for m in row["prompt"])


def dedup(rows: list[dict]) -> list[dict]:
    """One row per distinct (prompt, action, cell), in first-seen order, `count` summed."""
    kept: dict[tuple[str, str, str], dict] = {}
    for r in rows:
        key = (prompt_key(r), r["action"], r["cell"])
        if key in kept:
            kept[key]["count"] += r["count"]
        else:
            kept[key] = {**r}
    return list(kept.values())


def share_cap(sizes: Sequence[int], max_share: float) -> int:
    """The largest c with c <= max_share * sum(min(n, c)): every group cut to c holds at most
    max_share of the rows. 0 when no positive c exists (fewer than 1 / max_share groups)."""
    lo, hi = 0, max(sizes, default=0)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if mid <= max_share * sum(min(n, mid) for n in sizes) + 1e-9:
            lo = mid
        else:
            hi = mid - 1
    return lo


def balance(rows: list[dict], by: str, max_share: float, min_count: int, rng: np.random.Generator,
            fail: Callable[[str], Exception]) -> list[dict]:
    """Oversample groups below min_count, then cut every group to the share cap; rows keep their
    order, a duplicate sits next to its original."""
    if not rows:
        return rows
    groups: dict[str, list[int]] = defaultdict(list)
    for i, r in enumerate(rows):
        groups[str(r[by])].append(i)
    picked: dict[str, np.ndarray] = {}
    for g in sorted(groups):
        idx = np.asarray(groups[g])
        if len(idx) < min_count:
            idx = np.sort(np.concatenate([idx, rng.choice(idx, min_count - len(idx), replace=True)]))
        picked[g] = idx
    cap = share_cap([len(v) for v in picked.values()], max_share)
    if cap == 0:
        raise fail(f"no group size keeps every {by} group at most {max_share:g} of the rows: "
                   f"there are only {len(picked)} groups")
    for g in sorted(picked):
        if len(picked[g]) > cap:
            picked[g] = np.sort(rng.choice(picked[g], cap, replace=False))
    return [rows[i] for i in np.sort(np.concatenate(list(picked.values()))).tolist()]


def _perturb(source: dict, witness: dict, own_fields, intr_fields, own_mask, count_flag, intr_mask) -> dict:
    """The source observation with the masked input fields (and, if flagged, the intruder count)
    taken from the witness; new intruder slots start as the witness's."""
    own = {**source["ownship"], **{f: witness["ownship"][f] for f, m in zip(own_fields, own_mask) if m}}
    src, wit = source["intruders"], witness["intruders"]
    n = len(wit) if count_flag else len(src)
    intruders = []
    for k in range(n):
        slot = dict(src[k]) if k < len(src) else dict(wit[k])
        if k < len(wit):
            slot.update({f: wit[k][f] for f, m in zip(intr_fields, intr_mask[k]) if m})
        intruders.append(slot)
    return {"ownship": own, "intruders": intruders}


def _valid(obs: dict) -> bool:
    d = [i["distance_m"] for i in obs["intruders"]]
    if d != sorted(d):
        return False
    try:
        Observation.model_validate(obs)
    except ValueError:
        return False
    return True


def augment(rows: list[dict], cells: list, engine, index, per_cell: int, rng: np.random.Generator
            ) -> list[dict[str, Any]]:
    """Raw synthetic rows (episode, step, time_s, agent_id, observation of their source row)
    for the feasible cells `rows` never reach; `cells`: the analysis's cells, with witnesses."""
    from toolkit.rules.cells import cell_id

    reached = {r["cell"] for r in rows}
    sources = [r for r in rows if not r["synthetic"]]
    targets = [(cell_id(c.truth), c.witness) for c in cells if c.rule_id is not None]
    targets = [t for t in targets if t[0] not in reached]
    if not sources or not targets:
        return []
    observations = [json.loads(r["observation"]) for r in sources]
    own_fields, intr_fields = engine.fields
    found: dict[str, dict[str, tuple[int, dict]]] = {cid: {} for cid, _ in targets}
    for fraction in FRACTIONS:
        todo = [(cid, w) for cid, w in targets if len(found[cid]) < per_cell]
        if not todo:
            break
        made, meta = [], []
        for cid, witness in todo:
            picks = rng.integers(len(sources), size=CANDIDATES)
            own_m = rng.random((CANDIDATES, len(own_fields))) < fraction
            count_m = rng.random(CANDIDATES) < fraction
            intr_m = rng.random((CANDIDATES, len(witness["intruders"]) or 1, len(intr_fields))) < fraction
            for j in range(CANDIDATES):
                made.append(_perturb(observations[picks[j]], witness, own_fields, intr_fields, own_m[j], count_m[j],
                                     intr_m[j]))
                meta.append((cid, int(picks[j]), int(own_m[j].sum() + count_m[j] + intr_m[j].sum())))
        # placed first, checked after: a perturbation copies field values that are each valid, so
        # the engine places any of them, and only the few that land pay for the full check
        for obs, got, (cid, pick, changed) in zip(made, index.ids(made), meta):
            if got != cid or len(found[cid]) >= per_cell and changed > max(v[0] for v in found[cid].values()):
                continue
            key = json.dumps(obs, sort_keys=True)
            if key not in found[cid] and _valid(obs):
                found[cid][key] = (changed, pick, obs)
    out = []
    for cid, _ in targets:
        best = sorted(found[cid].items(), key=lambda kv: (kv[1][0], kv[0]))[:per_cell]
        for _, (_, pick, obs) in best:
            src = sources[pick]
            out.append({"episode": src["episode"], "step": src["step"], "time_s": src["time_s"],
                        "agent_id": src["agent_id"], "observation": obs, "synthetic": True})
    return out


def sample_splits(by_split: dict[str, list[dict]], spec, engine, renderer, index, cells: list,
                  fail: Callable[[tuple, str], Exception]) -> dict[str, list[dict]]:
    """The spec's dedup, augment and balance applied to each split (see the module docstring)."""
    from toolkit.dataset.assemble import label_and_render

    out = {}
    for split, rows in by_split.items():
        if spec.dedup == "prompt":
            rows = dedup(rows)
        if spec.augment is not None and split in spec.augment.splits:
            raw = augment(rows, cells, engine, index, spec.augment.per_cell, rng_for(spec.seed, split, "augment"))
            rows = rows + label_and_render(raw, engine, renderer, cells=index)
        b = spec.balance
        if b is not None and split in b.splits:
            rows = balance(rows, b.by, b.max_share, b.min_count, rng_for(spec.seed, split, "balance"),
                           lambda msg: fail(("balance", "max_share"), f"{split} split: {msg}"))
        out[split] = rows
    return out


__all__ = ["augment", "balance", "dedup", "sample_splits", "share_cap"]
