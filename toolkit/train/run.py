"""The steps around a trainer: prepare (check everything, load), finish (save), evaluate."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

from toolkit.files import write_json
from toolkit.spec.experiment import LoadedExperiment, load_experiment
from toolkit.spec.manifest import LoadedManifest, RuleSetup, row_weights
from toolkit.train import common

EVAL_ROLES = ("prompt", "action", "target")


@dataclass
class Run:
    loaded: LoadedExperiment
    config: Any
    lora: Any
    data: Any
    mapping: dict[str, str]
    train: Any
    eval: Any
    source: str
    model: Any
    tokenizer: Any
    parser: Any = None
    rewards: Any = None
    manifest: LoadedManifest | None = None
    started: float = field(default_factory=time.time)


def prepare(experiment: str | os.PathLike, overrides: dict[str, Any] | None, stage: str, config_cls,
            roles: dict[str, tuple], rewards: bool = False) -> Run:
    """Every check before any weights load: experiment, trainer and LoRA keys, reward spec,
    splits and columns, LoRA targets; then build/load the model and save the run's inputs."""
    from toolkit.rewards import compile_rewards, load_parser

    common.quiet_env()
    loaded = load_experiment(experiment, overrides, stage)
    common.check_output_dir(loaded)
    exp = loaded.exp
    manifest = common.dataset_manifest(loaded)
    if exp.torch_threads:
        import torch
        torch.set_num_threads(exp.torch_threads)
    reward_set, parser, extra_files, extra = None, None, {}, {}
    if exp.rewards:
        if not loaded.rewards_path.is_file():
            raise loaded.error(("rewards",), f"no reward spec at {loaded.rewards_path}")
        extra_files["rewards.yaml"] = loaded.rewards_path
    if rewards:
        reward_set = compile_rewards(loaded.rewards_path, rules=_dataset_rules(loaded, manifest))
        parser = reward_set.parser
        roles = {**roles, **{col: ("rewards",) for col in reward_set.columns}}
        extra["reward_weights"] = reward_set.weights
    elif exp.rewards:
        parser = load_parser(loaded.rewards_path)
    if exp.evaluation.split is not None and parser is None:
        raise loaded.error(("evaluation", "split"), "the accuracy evaluation needs `rewards:` (a reward spec) for "
                                                    "its action parser; or set evaluation.split: null")
    config = common.build_config(loaded, config_cls, **extra)
    lora = common.lora_config(loaded)
    eval_roles = {r: ("evaluation",) for r in EVAL_ROLES} if exp.evaluation.split is not None else {}
    data, mapping = common.load_data(loaded, {**eval_roles, **roles})
    if parser is not None and "action" in mapping:
        _check_labels(loaded, data, mapping["action"], parser)
    if exp.evaluation.split is not None:   # its weights, checked before any training
        row_weights(data[exp.evaluation.split], exp.evaluation.split, loaded.dataset_path)
    train_map = {r: mapping[r] for r in roles}
    train = common.select(data[exp.dataset.train_split], train_map, exp.dataset.max_train_samples)
    evalset = common.select(data[exp.dataset.eval_split], train_map) if exp.dataset.eval_split else None
    source = common.model_source(loaded, data)
    common.check_lora_targets(loaded, source, lora)
    model, tokenizer = common.load_model(loaded, source)
    common.save_inputs(loaded, config, source, manifest, extra_files)
    return Run(loaded, config, lora, data, mapping, train, evalset, source, model, tokenizer, parser, reward_set,
               manifest)


def _dataset_rules(loaded: LoadedExperiment, manifest: LoadedManifest | None) -> RuleSetup | None:
    """The rules the safety reward judges by: the dataset's (its rule spec copy, parameters and
    seed), which must be the rule spec the reward spec names; None without a manifest."""
    from toolkit.files import sha256_file
    from toolkit.rewards.spec import load_rewardspec

    if manifest is None:
        return None
    named = load_rewardspec(loaded.rewards_path).rulespec_path
    if sha256_file(named) != sha256_file(manifest.rules.path):
        raise loaded.error(("rewards",), f"the reward spec judges by {named}, but the dataset was labelled by other "
                                         f"rules ({manifest.rules.path}); point the reward spec's rulespec at the "
                                         "dataset's rule spec")
    return manifest.rules


def _check_labels(loaded, data, column: str, parser) -> None:
    """Every label of the dataset must be an action the reward spec's parser reads (its rule
    spec declares the dataset's actions); else accuracy and rewards would miss them."""
    labels = sorted({a for split in data.values() for a in split[column]})
    unread = [a for a in labels if a not in parser.vocabulary]
    if unread:
        raise loaded.error(("rewards",), f"the dataset {loaded.dataset_path} has the actions {', '.join(unread)}, "
                                         f"which the parser of {parser.file} does not read "
                                         f"(it reads {', '.join(parser.vocabulary)})")


def finish(run: Run, trainer) -> None:
    common.save_outputs(run.loaded, trainer)


def evaluate_run(run: Run, trainer) -> dict[str, Any]:
    """metrics.json: training summary, the split's action accuracy and the determinability ceiling.

    Under a multi-process launch only the main process evaluates and writes (with DeepSpeed
    ZeRO-3 set evaluation.split: null and evaluate the saved adapter separately)."""
    from toolkit.train.accuracy import action_accuracy

    if not trainer.is_world_process_zero():
        return {}
    model = trainer.model

    exp, loaded = run.loaded.exp, run.loaded
    metrics: dict[str, Any] = {"stage": exp.stage, "experiment": exp.name, "base_model": run.source,
                               "train_samples": len(run.train)}
    log = _read_log(loaded)
    summary = next((h for h in reversed(log) if "train_runtime" in h), None)
    if summary:
        metrics["train"] = summary
    losses = [h["loss"] for h in log if "loss" in h]
    if losses:
        metrics["loss_first"], metrics["loss_last"] = losses[0], losses[-1]
    rewards = [h["reward"] for h in log if "reward" in h]
    if rewards:
        metrics["reward_first"], metrics["reward_last"] = rewards[0], rewards[-1]
    ev = exp.evaluation
    if ev.split is not None:
        roles = {r: run.mapping[r] for r in EVAL_ROLES}
        data = common.select(run.data[ev.split], roles)
        counts = row_weights(run.data[ev.split], ev.split, loaded.dataset_path)
        t0 = time.time()
        acc = action_accuracy(model, run.tokenizer, data, run.parser, ev.method, ev.batch_size,
                              ev.max_new_tokens, ev.max_samples, counts)
        acc["seconds"] = round(time.time() - t0, 2)
        ceiling = common.ceiling(run.manifest, ev.split)
        metrics.update({"split": ev.split, "method": ev.method, "action_accuracy": acc["accuracy"],
                        "ceiling": ceiling,
                        "fraction_of_ceiling": None if not ceiling else acc["accuracy"] / ceiling,
                        "evaluation": acc})
    write_json(loaded.output_dir / "metrics.json", metrics)
    return metrics


def _read_log(loaded: LoadedExperiment) -> list[dict]:
    import json

    f = loaded.output_dir / "log_history.json"
    return json.loads(f.read_text()) if f.is_file() else []
