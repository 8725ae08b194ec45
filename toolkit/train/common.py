"""What SFT and GRPO share: checks before training, the model and LoRA, saving a run.

Everything that can be wrong in an experiment (a trainer key, a LoRA target, a column, a
split, a reward weight) is checked here before any weights load, with the experiment file's
line in the message.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any

import yaml

from toolkit.files import write_atomic, write_json
from toolkit.spec.experiment import LoadedExperiment, check_keys
from toolkit.spec.manifest import INPUTS, MANIFEST, RUN_MANIFEST, LoadedManifest, read_manifest
from toolkit.spec.source import SpecError, read_yaml

RESERVED = {
    "output_dir": "set output_dir at the top level of the experiment, not under trainer",
    "reward_weights": "reward weights live in the reward spec (components[].weight)",
}
LORA_RESERVED = {"base_model_name_or_path": "the base model is model.name (or model.tiny)"}


def build_config(loaded: LoadedExperiment, cls, **extra):
    """The TRL config from `trainer:` (keys checked against `cls`), with output_dir and extras."""
    check_keys(loaded, "trainer", cls, RESERVED)
    kwargs = {"seed": loaded.exp.seed, **loaded.exp.trainer, **extra, "output_dir": str(loaded.output_dir)}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise loaded.error(("trainer",), f"{cls.__name__} rejects these settings: {exc}") from None


def lora_config(loaded: LoadedExperiment):
    from peft import LoraConfig

    check_keys(loaded, "lora", LoraConfig, LORA_RESERVED)
    kwargs = {"task_type": "CAUSAL_LM", **loaded.exp.lora}
    try:
        return LoraConfig(**kwargs)
    except (TypeError, ValueError) as exc:
        raise loaded.error(("lora",), f"LoraConfig rejects these settings: {exc}") from None


# -- dataset ----------------------------------------------------------------------------
def load_data(loaded: LoadedExperiment, roles: dict[str, tuple[str, ...]]):
    """The DatasetDict, checked: splits exist, every role's column exists.

    `roles` maps a role (prompt, completion, target, ...) to the experiment locations that ask
    for it (for the error message). Returns (dataset_dict, {role: column})."""
    import datasets

    path = loaded.dataset_path
    if not (path / "dataset_dict.json").is_file():
        raise loaded.error(("dataset", "path"),
                           f"no saved DatasetDict at {path} (build it with `toolkit build-dataset`)")
    # in memory: TRL's tokenizing `map`s would otherwise write cache files into the dataset folder
    dd = datasets.load_from_disk(str(path), keep_in_memory=True)
    ds = loaded.exp.dataset
    for field, split in (("train_split", ds.train_split), ("eval_split", ds.eval_split),
                         ("split", loaded.exp.evaluation.split)):
        loc = ("evaluation", "split") if field == "split" else ("dataset", field)
        if split is not None and split not in dd:
            raise loaded.error(loc, f"split {split!r} is not in the dataset (has {sorted(dd)})")
    have = dd[ds.train_split].column_names
    for role, column in ds.columns.items():
        if column not in have:
            raise loaded.error(("dataset", "columns", role),
                               f"column {column!r} is not in the dataset {path} (has {', '.join(have)})")
    mapping = {}
    for role, asked_by in roles.items():
        column = loaded.column(role)
        if column not in have:
            raise loaded.error(asked_by, f"needs the dataset column {column!r} ({role}), which {path} lacks "
                                         f"(has {', '.join(have)}); map it under dataset.columns.{role}")
        mapping[role] = column
    return dd, mapping


def select(dataset, mapping: dict[str, str], limit: int | None = None):
    """Only the columns the trainer needs, renamed to their roles (TRL's names)."""
    columns = list(dict.fromkeys(mapping.values()))
    if limit is not None and limit < len(dataset):
        dataset = dataset.select(range(limit))
    dataset = dataset.select_columns(columns)
    if len(columns) == len(mapping):  # one column per role: rename in place
        return dataset.rename_columns({c: r for r, c in mapping.items() if c != r}) \
            if any(c != r for r, c in mapping.items()) else dataset
    return dataset.map(lambda row: {r: row[c] for r, c in mapping.items()}, remove_columns=columns,
                       keep_in_memory=True)


def dataset_manifest(loaded: LoadedExperiment) -> LoadedManifest | None:
    """The dataset's manifest, validated (its input paths inside its folder); None for a saved
    DatasetDict that has none (a dataset not built by the toolkit: no ceiling, no prompt set-up)."""
    path = loaded.dataset_path
    return read_manifest(path) if (path / MANIFEST).is_file() else None


def ceiling(manifest: LoadedManifest | None, split: str) -> float | None:
    """The determinability ceiling of `split` the dataset's manifest records."""
    det = manifest.manifest.determinability.get(split) if manifest else None
    value = det.get("ceiling") if isinstance(det, dict) else None
    return None if value is None else float(value)


# -- model --------------------------------------------------------------------------------
def model_source(loaded: LoadedExperiment, dd) -> str:
    """A hub id / folder, or the tiny model built from the dataset (into output_dir/base_model)."""
    tiny = loaded.exp.model.tiny
    if tiny is None:
        return loaded.model_source()
    from toolkit.train.tiny import build_tiny

    if tiny.tokenizer_split not in dd:
        raise loaded.error(("model", "tiny", "tokenizer_split"),
                           f"split {tiny.tokenizer_split!r} is not in the dataset")
    return str(build_tiny(dd[tiny.tokenizer_split], tiny, loaded.output_dir / "base_model"))


def check_lora_targets(loaded: LoadedExperiment, source: str, lora) -> None:
    """Every LoRA target (and module to save) must name a module of the model; checked on an
    empty (meta-device) copy built from the config, so no weights load for it."""
    import torch
    from transformers import AutoConfig, AutoModelForCausalLM

    try:
        config = AutoConfig.from_pretrained(source, revision=loaded.exp.model.revision)
    except (OSError, ValueError) as exc:
        raise loaded.error(("model",), f"cannot load the model config of {source!r}: {exc}".split("\n")[0]) from None
    with torch.device("meta"):
        skeleton = AutoModelForCausalLM.from_config(config)
    leaves = {name.rsplit(".", 1)[-1] for name, _ in skeleton.named_modules() if name}
    full = {name for name, _ in skeleton.named_modules() if name}
    kinds = sorted({n.rsplit(".", 1)[-1] for n, m in skeleton.named_modules() if isinstance(m, torch.nn.Linear)})
    for field in ("target_modules", "modules_to_save"):
        value = loaded.exp.lora.get(field)
        if value is None or isinstance(value, str):  # a regex or "all-linear": peft checks it
            if isinstance(value, str) and value != "all-linear":
                import re
                if not any(re.fullmatch(value, n) for n in full):
                    raise loaded.error(("lora", field), f"the pattern {value!r} matches no module of "
                                                        f"{type(skeleton).__name__}")
            continue
        for i, name in enumerate(value):
            if name not in leaves and name not in full:
                raise loaded.error(("lora", field, i), f"the model ({type(skeleton).__name__}) has no module "
                                                       f"{name!r}; its linear layers are {', '.join(kinds)}")


def load_model(loaded: LoadedExperiment, source: str):
    """Model and tokenizer, the same way for a hub model and the tiny one."""
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    spec = loaded.exp.model
    dtype = spec.dtype if spec.dtype == "auto" else getattr(torch, spec.dtype)
    kwargs: dict[str, Any] = {"dtype": dtype, "revision": spec.revision}
    if spec.attn_implementation:
        kwargs["attn_implementation"] = spec.attn_implementation
    tokenizer = AutoTokenizer.from_pretrained(source, revision=spec.revision)
    if tokenizer.chat_template is None:
        raise loaded.error(("model",), f"the tokenizer of {source} has no chat template; the prompts are conversations")
    model = AutoModelForCausalLM.from_pretrained(source, **kwargs)
    return model, tokenizer


RUN_FILES = ("experiment.yaml", "run.json")   # what save_inputs writes first: a folder with one is a run
TINY_BUILD = Path("base_model") / "tiny_build.json"


def check_output_dir(loaded: LoadedExperiment) -> None:
    """output_dir is a new folder, an empty one or a run of this experiment (never a folder of
    something else, whose files a run would overwrite); a run resumes only the same experiment:
    refuse checkpoints of another model, adapter or dataset."""
    from transformers.trainer_utils import get_last_checkpoint

    out = loaded.output_dir
    if out.exists() and not out.is_dir():
        raise loaded.error(("output_dir",), f"{out} is a file, not a folder")
    ours = any((out / f).is_file() for f in RUN_FILES) or (out / TINY_BUILD).is_file()
    if out.is_dir() and any(out.iterdir()) and not ours:
        raise loaded.error(("output_dir",), f"{out} exists and is not a toolkit run folder (no "
                                            f"{' or '.join(RUN_FILES)}); choose another output_dir")
    previous = out / "experiment.yaml"
    if not (loaded.exp.resume and out.is_dir() and previous.is_file() and get_last_checkpoint(str(out))):
        return
    old = read_yaml(previous).data or {}   # the run folder may be someone else's: the bounded loader
    new = loaded.resolved()
    for key in ("stage", "model", "lora", "dataset"):
        if old.get(key) != new.get(key):
            raise loaded.error((key,), f"{out} holds checkpoints of a run with another {key} ({old.get(key)!r}); "
                                       "use another output_dir, or --set resume=false to start over")


def last_checkpoint(loaded: LoadedExperiment) -> str | None:
    from transformers.trainer_utils import get_last_checkpoint

    out = loaded.output_dir
    return get_last_checkpoint(str(out)) if loaded.exp.resume and out.is_dir() else None


# -- saving ------------------------------------------------------------------------------
def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0]}
    for pkg in ("torch", "transformers", "trl", "peft", "datasets", "tokenizers", "accelerate"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def save_inputs(loaded: LoadedExperiment, config, source: str, manifest: LoadedManifest | None,
                extra_files: dict[str, Path] | None = None) -> None:
    """Before training: the resolved experiment and TRL config, the dataset manifest with the
    dataset's input copies (`inputs/`, which the manifest names relative to its folder) and card."""
    out = loaded.output_dir
    out.mkdir(parents=True, exist_ok=True)
    resolved = loaded.resolved()
    write_atomic(out / "experiment.yaml",
                 f"# resolved from {loaded.file}\n" + yaml.safe_dump(resolved, sort_keys=False))
    write_json(out / "trainer_config.json", config.to_dict())
    data = loaded.dataset_path
    if manifest is not None:
        shutil.rmtree(out / INPUTS, ignore_errors=True)
        shutil.copytree(manifest.folder / INPUTS, out / INPUTS)
        write_atomic(out / RUN_MANIFEST, manifest.file.read_bytes())
    if (data / "README.md").is_file():
        shutil.copyfile(data / "README.md", out / "dataset_card.md")
    for name, path in (extra_files or {}).items():
        if name == "rewards.yaml":
            copy_rewards(Path(path), out)
        else:
            shutil.copyfile(path, out / name)
    inside = Path(source).resolve().is_relative_to(out.resolve()) if Path(source).is_dir() else False
    tiny = Path(source) / TINY_BUILD.name
    write_json(out / "run.json", {"stage": loaded.exp.stage, "experiment": str(Path(loaded.file).resolve()),
                                  # a base built into the run (the tiny model) is named relative to it,
                                  # with its build key, so the run folder can be moved or copied whole
                                  "base_model": os.path.relpath(source, out) if inside else source,
                                  "base_key": json.loads(tiny.read_text()).get("key") if inside and tiny.is_file()
                                  else None,
                                  "adapter": "adapter", "dataset": str(data),
                                  "versions": versions()})


def copy_rewards(spec: Path, out: Path) -> None:
    """The reward spec and its rule spec, copied so that out/rewards.yaml loads on its own."""
    import re

    from toolkit.rewards.spec import load_rewardspec

    rules = load_rewardspec(spec).rulespec_path
    shutil.copyfile(rules, out / "rulespec.yaml")
    text = re.sub(r"(?m)^rulespec:.*$", f"rulespec: rulespec.yaml   # a copy of {rules}",
                  spec.read_text(encoding="utf-8"), count=1)
    write_atomic(out / "rewards.yaml", text)


def save_outputs(loaded: LoadedExperiment, trainer) -> Path:
    """After training: the adapter (with the tokenizer) and the log history."""
    out = loaded.output_dir
    adapter = out / "adapter"
    trainer.save_model(str(adapter))
    write_json(out / "log_history.json", trainer.state.log_history)
    return adapter


def quiet_env() -> None:
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


__all__ = ["build_config", "ceiling", "check_lora_targets", "dataset_manifest", "last_checkpoint", "load_data", "load_model",
           "lora_config", "model_source", "save_inputs", "save_outputs", "select", "SpecError"]
