"""`toolkit evaluate offline`: Table 2 (accuracy, precision, recall, F1) on a dataset split.

Every model answers the split's stored prompts (the exact conversations the dataset holds,
rendered when it was built); the rule engine answers the stored observations (a sanity row:
the labels are its own decisions, so it must score 100%). An LLM's answer is read with the
reward spec's parser (generate) or is the most likely of the responses of the dataset rule
spec's declared actions (score); an unparseable answer is its own confusion column and never
correct. Every model must act in the dataset's vocabulary; the metrics are per declared action.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from toolkit.evaluate.models import ModelError, ModelRef, prompt_setup
from toolkit.evaluate.metrics import classification, plot_confusions, table2
from toolkit.evaluate.per_rule import per_rule_tables, plot_per_rule, stratified_indices
from toolkit.files import write_atomic, write_json
from toolkit.spec.manifest import read_manifest, row_weights

CAPTION = ("Performance comparison on the evaluation dataset ({split} split, {n} samples{distinct}, {decoder} decoder). "
           "Accuracy, macro precision, recall and F1-score, invalid answers, all in percent (%); latency per sample.")


PER_RULE_CAPTION = "Accuracy by the rule that labelled each sample ({split} split, {n} samples{distinct}, {decoder} decoder)."
DISTINCT = " in {rows} deduplicated rows, each weighted by its count"   # a deduplicated split (`dedup: prompt`)


@dataclass
class OfflineResult:
    rows: list[dict[str, Any]]
    files: dict[str, Path]
    tables: dict[str, str]


def load_split(dataset: Path, split: str, limit: int | None, seed: int = 0):
    """The split, or a seeded stratified sample of `limit` rows of it (every label present), and
    the samples each row stands for (its checked `count`; None when the split has no counts)."""
    import datasets

    dataset = Path(dataset)
    if not (dataset / "dataset_dict.json").is_file():
        raise ModelError(f"no saved DatasetDict at {dataset} (build it with `toolkit build-dataset`)")
    try:
        dd = datasets.load_from_disk(str(dataset))
    except (IndexError, KeyError, ValueError, OSError, TypeError) as exc:   # a damaged or hand-made folder
        raise ModelError(f"{dataset}: not a loadable dataset ({type(exc).__name__}: {' '.join(str(exc).split())})") \
            from None
    if split not in dd:
        raise ModelError(f"split {split!r} is not in the dataset {dataset} (has {', '.join(sorted(dd))})")
    ds = dd[split]
    need = {"prompt", "action", "observation"} - set(ds.column_names)
    if need:
        raise ModelError(f"the dataset {dataset} lacks the column(s) {', '.join(sorted(need))}")
    if limit is not None and limit < 1:
        raise ModelError(f"--limit must be at least 1 (got {limit})")
    weights = row_weights(ds, split, dataset)   # the whole split's, checked before a sample is drawn
    if limit is not None and limit < len(ds):
        try:
            picked = stratified_indices(ds["action"], limit, seed)
        except ValueError as exc:
            raise ModelError(str(exc)) from None
        ds = ds.select(picked)
        weights = None if weights is None else [weights[i] for i in picked]
    if len(ds) == 0:
        raise ModelError(f"the {split} split of {dataset} is empty")
    return ds, weights


def evaluate_offline(models: list[ModelRef], dataset: Path, split: str = "test", decoder: str = "score",
                     limit: int | None = None, out: Path | None = None, batch_size: int = 32,
                     dtype: str = "auto", warn=None, seed: int = 0) -> OfflineResult:
    from toolkit.evaluate.policy import DECODERS

    warn = warn or (lambda msg: print(f"warning: {msg}", file=sys.stderr))
    if decoder not in DECODERS:
        raise ModelError(f"unknown decoder {decoder!r}; expected one of {', '.join(DECODERS)}")
    ds, weights = load_split(dataset, split, limit, seed)  # every check before any model loads
    manifest = read_manifest(dataset)
    data_setup = prompt_setup(manifest)
    data_hashes = manifest.manifest.hashes.files
    for ref in models:
        theirs = ref.manifest.manifest.hashes.files if ref.manifest else {}
        diff = sorted(k for k in theirs if (k.startswith("templates/") or k == "descriptors")
                      and k in data_hashes and theirs[k] != data_hashes[k])
        if diff:
            warn(f"{ref.label} was trained on other prompt files than {dataset} was rendered with "
                 f"({', '.join(diff)} differ): its answers are to prompts it never saw the like of")
    labels = list(ds["action"])
    samples = sum(weights) if weights is not None else len(labels)
    distinct = DISTINCT.format(rows=len(labels)) if samples != len(labels) else ""
    actions = _vocabulary(models, data_setup)
    rows = []
    for ref in models:
        t0 = time.perf_counter()
        if ref.kind == "rules":
            predicted, seconds = _rules(ref, ds, data_setup)
            row_decoder = "rules"
        else:
            predicted, seconds = _llm(ref, ds, data_setup, decoder, batch_size, dtype)
            row_decoder = decoder
        metrics = classification(predicted, labels, actions.names, weights)
        rows.append({"label": ref.label, "model": ref.describe(), "decoder": row_decoder, "metrics": metrics,
                     "latency_per_sample_s": seconds / len(labels), "seconds": seconds,
                     "wall_s": time.perf_counter() - t0, "predicted": predicted})
    caption = CAPTION.format(split=split, n=samples, distinct=distinct, decoder=decoder)
    tables = table2(rows, caption)
    if "rule_id" in ds.column_names:
        per_rule = per_rule_tables(rows, ds["rule_id"], ds["cell"] if "cell" in ds.column_names else None, labels,
                                   PER_RULE_CAPTION.format(split=split, n=samples, distinct=distinct, decoder=decoder),
                                   weights)
        tables["per_rule.md"], tables["per_rule.csv"] = per_rule["md"], per_rule["csv"]
        for r in rows:
            r["accuracy_by_rule"] = {k: g["accuracy"] for k, g in per_rule["by_rule"][r["label"]].items()}
    for r in rows:
        del r["predicted"]
    files: dict[str, Path] = {}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        for ext in ("md", "csv", "tex"):
            files[ext] = out / f"table2.{ext}"
            write_atomic(files[ext], tables[ext])
        for name in ("per_rule.md", "per_rule.csv"):
            if name in tables:
                files[name] = out / name
                write_atomic(files[name], tables[name])
        if "per_rule.md" in tables:
            files["per_rule.png"] = out / "per_rule.png"
            plot_per_rule(per_rule["by_rule"], tables["per_rule.md"].splitlines()[0], files["per_rule.png"])
        files["png"] = out / "confusion.png"
        plot_confusions(rows, files["png"])
        files["json"] = out / "offline.json"
        write_json(files["json"], {"dataset": str(dataset), "split": split, "samples": samples, "scored_rows": len(labels),
                                   "decoder": decoder, "rows": rows})
    return OfflineResult(rows, files, tables)


def _vocabulary(models: list[ModelRef], data_setup):
    """The dataset rule spec's actions; a model trained or declared on other actions is refused."""
    from toolkit.spec.actions import check_vocabulary
    from toolkit.spec.rules import load_rulespec

    actions = load_rulespec(data_setup.rules.path).actions
    for ref in models:
        rules = ref.rules if ref.kind == "rules" else prompt_setup(ref.manifest).rules.path if ref.manifest else None
        if rules is not None:
            check_vocabulary(actions, load_rulespec(rules).actions, f"{ref.label} against the dataset")
    return actions


def _rules(ref: ModelRef, ds, data_setup) -> tuple[list[str], float]:
    """The rule engine with the dataset's own rule set-up (its rules, or the model item's rule
    spec with the dataset's parameters and seed), on the stored observations."""
    from toolkit.rules import load_rules
    from toolkit.spec.observation import Observation

    setup = data_setup.rules if ref.rules is None else data_setup.rules.model_copy(update={"path": ref.rules})
    engine = load_rules(setup)
    obs = [Observation.model_validate_json(o) for o in ds["observation"]]
    t0 = time.perf_counter()
    actions = [d.action for d in engine.decide_batch(obs)]
    return actions, time.perf_counter() - t0


def _llm(ref: ModelRef, ds, data_setup, decoder: str, batch_size: int, dtype: str):
    from toolkit.evaluate.policy import LLMPolicy
    from toolkit.rewards import load_parser

    setup = prompt_setup(ref.manifest) if ref.manifest else data_setup
    policy = LLMPolicy.load(ref.base, ref.adapter, renderer=setup.renderer(), parser=load_parser(ref.rewards),
                            decoder=decoder, name=ref.label, batch_size=batch_size, dtype=dtype)
    prompts = list(ds["prompt"])
    predicted: list[str | None] = []
    for k in range(0, len(prompts), batch_size):
        predicted += policy.predict(prompts[k:k + batch_size])
    return predicted, policy.counters.seconds


def report(result: OfflineResult) -> str:
    lines = [f"{r['label']}: accuracy {100 * r['metrics']['accuracy']:.1f}%, macro F1 "
             f"{100 * r['metrics']['macro']['f1']:.1f}%" for r in result.rows] + [""]
    lines.append(result.tables["md"].split("\n\nPer class")[0])
    if result.files:
        lines.append("")
        lines += [f"wrote {p}" for p in result.files.values()]
    return "\n".join(lines)


__all__ = ["OfflineResult", "evaluate_offline", "load_split", "report"]
