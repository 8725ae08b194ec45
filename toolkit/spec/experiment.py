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
key=value` overrides any field by its dotted path (the grammar of toolkit.spec.source); a key that
is not a top-level field goes to `trainer` (`--set max_steps=5` is `trainer.max_steps=5`), and
trainer/lora keys may be new. The usual trainer and LoRA numbers are typed and bounded here
(`TrainerNumbers`, `LoraNumbers`), so `--set max_steps=abc` fails when the file loads, before
TRL is imported.
`trainer` and `lora` keys are checked against the TRL/peft dataclasses, so a typo is
`experiments/x.yaml:12: trainer.learnig_rate: not a SFTConfig field (did you mean 'learning_rate'?)`.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, model_validator, with_config
from typing_extensions import TypedDict

from toolkit.spec.source import Source, SpecError, read_yaml, set_overrides, validate

STAGES = ("sft", "grpo")
SEED = Field(0, ge=0, lt=2**32, description="0..2**32-1 (numpy's seed range)")


def _bounded(kind: type, ge: float | None = None, le: float | None = None, gt: float | None = None,
             lt: float | None = None) -> Any:
    """`kind` within the bounds; a float field keeps an int as written (TRL and peft take both)."""
    return Annotated[int | float if kind is float else kind, Field(ge=ge, le=le, gt=gt, lt=lt)]


@with_config(ConfigDict(extra="allow", allow_inf_nan=False))
class TrainerNumbers(TypedDict, total=False):
    """Bounds of the trainer settings that experiments set most; any other key goes to TRL as is
    (and must be a field of its config class, see `check_keys`)."""

    learning_rate: _bounded(float, gt=0, le=1)
    num_train_epochs: _bounded(float, ge=0, le=10_000)
    max_steps: _bounded(int, ge=-1, le=10_000_000)
    per_device_train_batch_size: _bounded(int, ge=1, le=65_536)
    per_device_eval_batch_size: _bounded(int, ge=1, le=65_536)
    gradient_accumulation_steps: _bounded(int, ge=1, le=65_536)
    warmup_steps: _bounded(float, ge=0, le=10_000_000)
    warmup_ratio: _bounded(float, ge=0, le=1)
    weight_decay: _bounded(float, ge=0, le=1_000)
    max_grad_norm: _bounded(float, ge=0, le=1e6)
    max_length: Optional[_bounded(int, ge=1, le=1 << 20)]
    max_prompt_length: Optional[_bounded(int, ge=1, le=1 << 20)]
    max_completion_length: Optional[_bounded(int, ge=1, le=1 << 20)]
    logging_steps: _bounded(float, gt=0, le=10_000_000)
    save_steps: _bounded(float, gt=0, le=10_000_000)
    eval_steps: Optional[_bounded(float, gt=0, le=10_000_000)]
    save_total_limit: Optional[_bounded(int, ge=1, le=1_000_000)]
    num_generations: _bounded(int, ge=1, le=1_024)
    temperature: _bounded(float, gt=0, le=100)
    beta: _bounded(float, ge=0, le=1_000)
    epsilon: _bounded(float, ge=0, le=10)
    dataloader_num_workers: _bounded(int, ge=0, le=1_024)
    seed: _bounded(int, ge=0, lt=2**32)


@with_config(ConfigDict(extra="allow", allow_inf_nan=False))
class LoraNumbers(TypedDict, total=False):
    """Bounds of the LoRA numbers; other peft.LoraConfig keys pass as they are."""

    r: _bounded(int, ge=1, le=4_096)
    lora_alpha: _bounded(float, gt=0, le=1e6)
    lora_dropout: _bounded(float, ge=0, lt=1)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class TinySpec(_Strict):
    hidden_size: int = Field(64, gt=0, le=16_384)
    num_hidden_layers: int = Field(2, gt=0, le=256)
    num_attention_heads: int = Field(8, gt=0, le=1_024, description="with hidden 64: head dim 8; 8 heads reach 0.99 "
                                                          "validation accuracy in 400 SFT steps where 4 reach 0.77")
    num_key_value_heads: int = Field(4, gt=0, le=1_024)
    intermediate_size: int = Field(256, gt=0, le=65_536)
    vocab_size: int = Field(1024, ge=300, le=1_000_000, description="BPE vocabulary target (256 bytes + specials + merges)")
    max_position_embeddings: int = Field(2048, ge=1, le=1 << 20)
    tie_word_embeddings: bool = True
    initializer_range: float = Field(
        0.1, gt=0, le=10, description="std of the random weights. Qwen2's 0.02 leaves a frozen random base with near-"
                               "uniform attention that LoRA barely steers (measured: 0.52 validation accuracy "
                               "after 150 SFT steps); 0.1 reaches 0.97 in 400 steps, 0.2 is worse again")
    embedding_std: float | None = Field(
        0.25, gt=0, le=10, description="std of the (tied) token embeddings; None: initializer_range. Logits are "
                                "normed hidden states (length ~sqrt(hidden)) times embeddings, so with 0.02 a "
                                "frozen random base caps the logit range near 64*0.02 = 1.3 and LoRA alone "
                                "can never make a confident prediction")
    seed: int = SEED
    tokenizer_split: str = Field("train", description="split whose text trains the tokenizer")
    tokenizer_samples: int | None = Field(None, gt=0, le=100_000_000, description="first N rows only (None: all)")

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
    max_train_samples: int | None = Field(None, gt=0, le=1_000_000_000)


class EvaluationSpec(_Strict):
    split: str | None = Field("validation", description="split for the post-training action accuracy; null: skip")
    method: Literal["generate", "score", "both"] = Field(
        "both", description="generate: greedy decoding parsed by the reward spec's parser (the paper); "
                            "score: the most likely of the three responses")
    max_samples: int | None = Field(None, gt=0, le=100_000_000)
    batch_size: int = Field(32, gt=0, le=65_536)
    max_new_tokens: int = Field(10, gt=0, le=1 << 20)


class Experiment(_Strict):
    SET_DEFAULT: ClassVar[str] = "trainer"  # `--set max_steps=5` is trainer.max_steps

    name: str
    stage: Literal["sft", "grpo"]
    description: str = ""
    model: ModelSpec
    dataset: DatasetSpec
    lora: LoraNumbers = Field(description="peft.LoraConfig arguments")
    trainer: TrainerNumbers = Field(default_factory=dict, description="trl.SFTConfig / trl.GRPOConfig arguments")
    rewards: str | None = Field(None, description="reward spec path (GRPO rewards; the SFT evaluation's parser)")
    evaluation: EvaluationSpec = Field(default_factory=EvaluationSpec)
    output_dir: str
    resume: bool = Field(True, description="continue from the last checkpoint in output_dir, if any")
    torch_threads: int | None = Field(None, gt=0, le=1_024, description="torch CPU threads (None: torch's default); 1 is "
                                                              "fastest for tiny models on shared cores")
    seed: int = SEED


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


def load_experiment(path: str | os.PathLike, overrides: dict[str, Any] | None = None,
                    stage: str | None = None) -> LoadedExperiment:
    source = read_yaml(path)
    set_overrides(source, overrides, Experiment)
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
