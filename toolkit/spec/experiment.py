"""An experiment file (experiments/*.yaml): model, dataset, LoRA, trainer settings, rewards, output.

    stage: sft | grpo
    model: {name: Qwen/Qwen2.5-Math-7B, dtype: bfloat16}   # a hub id or a local folder
       or: {tiny: {hidden_size: 64, num_hidden_layers: 2, ...}}  # built locally from the dataset
    dataset: {path: ..., train_split: train, eval_split: validation, columns: {prompt: prompt, ...}}
    lora: {...}       # peft.LoraConfig arguments
    trainer: {...}    # trl.SFTConfig / trl.GRPOConfig arguments; unset ones keep TRL's defaults
    rewards: ../rulespecs/rewards.yaml   # GRPO: the reward spec; SFT: its action parser
    output_dir: ../runs/...

Paths (dataset, rewards, output_dir, a local model) are relative to the experiment file. `--set
key=value` overrides any field by its dotted path; a key that is not a top-level field goes to
`trainer` (`--set max_steps=5` is `trainer.max_steps=5`), and trainer/lora keys may be new.
`trainer` and `lora` keys are checked against the TRL/peft dataclasses, so a typo is
`experiments/x.yaml:12: trainer.learnig_rate: not a SFTConfig field (did you mean 'learning_rate'?)`.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from toolkit.spec.source import Source, SpecError, read_yaml, validate

STAGES = ("sft", "grpo")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TinySpec(_Strict):
    hidden_size: int = Field(64, gt=0)
    num_hidden_layers: int = Field(2, gt=0)
    num_attention_heads: int = Field(8, gt=0, description="with hidden 64: head dim 8; 8 heads reach 0.99 "
                                                          "validation accuracy in 400 SFT steps where 4 reach 0.77")
    num_key_value_heads: int = Field(4, gt=0)
    intermediate_size: int = Field(256, gt=0)
    vocab_size: int = Field(1024, ge=300, description="BPE vocabulary target (256 bytes + specials + merges)")
    max_position_embeddings: int = 2048
    tie_word_embeddings: bool = True
    initializer_range: float = Field(
        0.1, gt=0, description="std of the random weights. Qwen2's 0.02 leaves a frozen random base with near-"
                               "uniform attention that LoRA barely steers (measured: 0.52 validation accuracy "
                               "after 150 SFT steps); 0.1 reaches 0.97 in 400 steps, 0.2 is worse again")
    embedding_std: float | None = Field(
        0.25, gt=0, description="std of the (tied) token embeddings; None: initializer_range. Logits are "
                                "normed hidden states (length ~sqrt(hidden)) times embeddings, so with 0.02 a "
                                "frozen random base caps the logit range near 64*0.02 = 1.3 and LoRA alone "
                                "can never make a confident prediction")
    seed: int = 0
    tokenizer_split: str = Field("train", description="split whose text trains the tokenizer")
    tokenizer_samples: int | None = Field(None, description="first N rows only (None: all)")

    @model_validator(mode="after")
    def _heads(self):
        if self.hidden_size % self.num_attention_heads:
            raise ValueError("hidden_size must be divisible by num_attention_heads")
        if self.num_attention_heads % self.num_key_value_heads:
            raise ValueError("num_attention_heads must be divisible by num_key_value_heads")
        return self


class ModelSpec(_Strict):
    name: str | None = Field(None, description="hub id, or a folder (relative to the experiment file)")
    tiny: TinySpec | None = None
    dtype: Literal["auto", "bfloat16", "float16", "float32"] = "auto"
    revision: str | None = None
    attn_implementation: str | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.name is None) == (self.tiny is None):
            raise ValueError("give exactly one of model.name (hub id or folder) and model.tiny")
        return self


class DatasetSpec(_Strict):
    path: str = Field(description="a DatasetDict folder written by `toolkit build-dataset` (save_to_disk)")
    train_split: str = "train"
    eval_split: str | None = "validation"
    columns: dict[str, str] = Field(default_factory=dict,
                                    description="role -> dataset column, e.g. {prompt: prompt, target: target}; "
                                                "unnamed roles use the column of the same name")
    max_train_samples: int | None = Field(None, gt=0)


class EvaluationSpec(_Strict):
    split: str | None = Field("validation", description="split for the post-training action accuracy; null: skip")
    method: Literal["generate", "score", "both"] = Field(
        "both", description="generate: greedy decoding parsed by the reward spec's parser (the paper); "
                            "score: the most likely of the three responses")
    max_samples: int | None = Field(None, gt=0)
    batch_size: int = Field(32, gt=0)
    max_new_tokens: int = Field(10, gt=0)


class Experiment(_Strict):
    name: str
    stage: Literal["sft", "grpo"]
    description: str = ""
    model: ModelSpec
    dataset: DatasetSpec
    lora: dict[str, Any] = Field(description="peft.LoraConfig arguments")
    trainer: dict[str, Any] = Field(default_factory=dict, description="trl.SFTConfig / trl.GRPOConfig arguments")
    rewards: str | None = Field(None, description="reward spec path (GRPO rewards; the SFT evaluation's parser)")
    evaluation: EvaluationSpec = Field(default_factory=EvaluationSpec)
    output_dir: str
    resume: bool = Field(True, description="continue from the last checkpoint in output_dir, if any")
    torch_threads: int | None = Field(None, gt=0, description="torch CPU threads (None: torch's default); 1 is "
                                                              "fastest for tiny models on shared cores")
    seed: int = 0


class LoadedExperiment:
    """A validated experiment with its source (for line numbers) and resolved paths."""

    def __init__(self, exp: Experiment, source: Source):
        self.exp, self.source, self.file = exp, source, source.file
        self.base = Path(source.file).parent

    def path(self, p: str | os.PathLike) -> Path:
        p = Path(os.path.expanduser(str(p)))
        return p if p.is_absolute() else (self.base / p).resolve()

    @property
    def output_dir(self) -> Path:
        return self.path(self.exp.output_dir)

    @property
    def dataset_path(self) -> Path:
        return self.path(self.exp.dataset.path)

    @property
    def rewards_path(self) -> Path | None:
        return self.path(self.exp.rewards) if self.exp.rewards else None

    def error(self, loc, message: str) -> SpecError:
        return self.source.error(tuple(loc), message)

    def column(self, role: str) -> str:
        return self.exp.dataset.columns.get(role, role)

    def model_source(self) -> str:
        """The `from_pretrained` argument: a folder next to the experiment file wins over a hub id."""
        name = self.exp.model.name
        local = self.path(name)
        return str(local) if local.exists() or name.startswith((".", "/", "~")) else name

    def resolved(self) -> dict[str, Any]:
        """The experiment after overrides, with absolute paths (saved with every run)."""
        data = self.exp.model_dump(mode="json")
        data["dataset"]["path"] = str(self.dataset_path)
        data["output_dir"] = str(self.output_dir)
        if self.exp.rewards:
            data["rewards"] = str(self.rewards_path)
        if self.exp.model.name:
            data["model"]["name"] = self.model_source()
        return data


def _set(source: Source, key: str, value: Any) -> None:
    parts = key.split(".")
    data = source.data
    if parts[0] not in Experiment.model_fields:
        parts = ["trainer", *parts]
    node = data
    for k, part in enumerate(parts[:-1]):
        if not isinstance(node, dict):
            raise SpecError(f"--set {key}: {'.'.join(parts[:k])} is not a mapping", source.file, None, key)
        if part not in node:
            if k == 0 and part in ("trainer", "lora", "evaluation") or parts[:k] == ["model"] and part == "tiny":
                node[part] = {}
            else:
                raise SpecError(f"--set {key}: no such field", source.file, None, key)
        node = node[part]
    if not isinstance(node, dict):
        raise SpecError(f"--set {key}: {'.'.join(parts[:-1])} is not a mapping", source.file, None, key)
    node[parts[-1]] = value


def load_experiment(path: str | os.PathLike, overrides: dict[str, Any] | None = None,
                    stage: str | None = None) -> LoadedExperiment:
    source = read_yaml(path)
    for key, value in (overrides or {}).items():
        _set(source, key, value)
    exp = validate(Experiment, source)
    loaded = LoadedExperiment(exp, source)
    if stage and exp.stage != stage:
        raise loaded.error(("stage",), f"this is a {exp.stage} experiment; run it with `toolkit train {exp.stage}`")
    if exp.stage == "grpo" and not exp.rewards:
        raise loaded.error(("stage",), "a grpo experiment needs `rewards:` (a reward spec path)")
    return loaded


def check_keys(loaded: LoadedExperiment, section: str, cls: type, reserved: dict[str, str] | None = None) -> None:
    """Every key of `section` must be a field of the dataclass `cls`; `reserved` keys are set elsewhere."""
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    for key in getattr(loaded.exp, section):
        if reserved and key in reserved:
            raise loaded.error((section, key), reserved[key])
        if key not in names:
            close = difflib.get_close_matches(key, sorted(names), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise loaded.error((section, key), f"not a {cls.__name__} field{hint}")


__all__ = ["Experiment", "LoadedExperiment", "TinySpec", "check_keys", "load_experiment"]
