"""Experiment files: the shipped ones carry the paper's settings; bad input fails before training."""

from __future__ import annotations

from pathlib import Path

import pytest

from toolkit.spec.experiment import load_experiment
from toolkit.spec.source import SpecError
from toolkit.train import train_grpo, train_sft
from toolkit.train.common import build_config, lora_config

ROOT = Path(__file__).resolve().parents[2]
EXP = ROOT / "experiments"
PAPER_LORA = {"r": 8, "lora_alpha": 32, "lora_dropout": 0.05,
              "target_modules": {"q_proj", "k_proj", "v_proj", "up_proj", "down_proj", "gate_proj"}}


def line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if needle in line)


def copy_experiment(tmp_path: Path, name: str, old: str = "", new: str = "") -> tuple[Path, str]:
    text = (EXP / name).read_text()
    if old:
        assert old in text, old
        text = text.replace(old, new, 1)
    text = text.replace("../rulespecs/rewards.yaml", str(ROOT / "rulespecs" / "rewards.yaml"))
    p = tmp_path / name
    p.write_text(text)
    return p, text


def small(dataset_dir: Path, out: Path, **extra) -> dict:
    return {"dataset.path": str(dataset_dir), "output_dir": str(out), **extra}


@pytest.mark.parametrize("name, stage", [("sft_qwen_math_7b.yaml", "sft"), ("grpo_qwen_math_7b.yaml", "grpo"),
                                         ("sft_tiny_cpu.yaml", "sft"), ("grpo_tiny_cpu.yaml", "grpo")])
def test_shipped_experiments_validate(name, stage):
    from trl import GRPOConfig, SFTConfig

    loaded = load_experiment(EXP / name, {"bf16": False}, stage=stage)   # bf16 needs a GPU
    cls = SFTConfig if stage == "sft" else GRPOConfig
    extra = {"reward_weights": [1.0, 1.0, 0.0]} if stage == "grpo" else {}
    config = build_config(loaded, cls, **extra)
    lora = lora_config(loaded)
    assert {k: getattr(lora, k) for k in PAPER_LORA} == PAPER_LORA
    assert config.num_train_epochs == 1 and config.optim == "adamw_torch"
    assert config.lr_scheduler_type == "cosine" and config.warmup_steps > 0
    if stage == "grpo":
        assert (config.num_generations, config.max_completion_length, config.temperature) == (4, 10, 1.0)
        assert config.scale_rewards == "none" and config.loss_type == "grpo" and config.beta == 0.0
    if "7b" in name:
        assert loaded.exp.model.name == "Qwen/Qwen2.5-Math-7B" and loaded.exp.model.dtype == "bfloat16"
        assert loaded.exp.trainer["bf16"] is False  # overridden above; the file says true
        assert config.learning_rate == {"sft": 1e-4, "grpo": 5e-6}[stage]
        assert "max_steps" not in loaded.exp.trainer
        assert "true" in line_text(EXP / name, "bf16:")


def line_text(path: Path, needle: str) -> str:
    return next(line for line in path.read_text().splitlines() if needle in line)


def test_overrides_go_to_trainer_and_nested_fields():
    loaded = load_experiment(EXP / "sft_tiny_cpu.yaml", {"max_steps": 7, "trainer.logging_steps": 1,
                                                         "model.tiny.hidden_size": 32, "lora.r": 4})
    assert loaded.exp.trainer["max_steps"] == 7 and loaded.exp.trainer["logging_steps"] == 1
    assert loaded.exp.model.tiny.hidden_size == 32 and loaded.exp.lora["r"] == 4
    with pytest.raises(SpecError, match="no such field"):
        load_experiment(EXP / "sft_tiny_cpu.yaml", {"dataset.colums.prompt": "x"})


def test_trainer_key_typo(tmp_path):
    p, text = copy_experiment(tmp_path, "sft_tiny_cpu.yaml", "  learning_rate: 3.0e-3", "  learnig_rate: 3.0e-3")
    with pytest.raises(SpecError) as exc:
        train_sft(p, small(tmp_path, tmp_path / "run"))
    assert str(exc.value) == (f"{p}:{line_of(text, 'learnig_rate')}: trainer.learnig_rate: not a SFTConfig field "
                              "(did you mean 'learning_rate'?)")
    assert not (tmp_path / "run").exists()


def test_column_not_in_dataset(tmp_path, dataset_dir):
    p, text = copy_experiment(tmp_path, "sft_tiny_cpu.yaml", "completion: completion,", "completion: answer,")
    with pytest.raises(SpecError) as exc:
        train_sft(p, small(dataset_dir, tmp_path / "run"))
    msg = str(exc.value)
    assert msg.startswith(f"{p}:{line_of(text, 'completion: answer')}: dataset.columns.completion: column 'answer' "
                          "is not in the dataset")
    assert not (tmp_path / "run").exists()          # nothing built, nothing trained


def test_reward_needs_a_column_the_dataset_lacks(tmp_path, dataset_dir):
    import datasets

    dd = datasets.load_from_disk(str(dataset_dir))
    stripped = tmp_path / "no_obs"
    dd.remove_columns("observation").save_to_disk(str(stripped))
    p, text = copy_experiment(tmp_path, "grpo_tiny_cpu.yaml", " observation: observation}", "}")
    with pytest.raises(SpecError) as exc:
        train_grpo(p, small(stripped, tmp_path / "run"))
    assert str(exc.value).startswith(f"{p}:{line_of(text, 'rewards: /')}: rewards: needs the dataset column "
                                     "'observation'")


def test_non_numeric_reward_weight(tmp_path, dataset_dir):
    rules = ROOT / "rulespecs"
    text = (rules / "rewards.yaml").read_text().replace("weight: 1.0                     # lambda_a",
                                                        "weight: 1.0x", 1)
    (tmp_path / "deconfliction.yaml").write_text((rules / "deconfliction.yaml").read_text())
    spec = tmp_path / "rewards.yaml"
    spec.write_text(text)
    p, _ = copy_experiment(tmp_path, "grpo_tiny_cpu.yaml")
    with pytest.raises(SpecError) as exc:
        train_grpo(p, small(dataset_dir, tmp_path / "run", rewards=str(spec)))
    assert str(exc.value) == f"{spec}:{line_of(text, 'weight: 1.0x')}: components[1].weight: must be a number " \
                             "(got '1.0x')"
    assert not (tmp_path / "run").exists()


def test_lora_target_the_model_lacks(tmp_path, dataset_dir):
    p, text = copy_experiment(tmp_path, "sft_tiny_cpu.yaml", "down_proj, gate_proj]", "down_proj, gate_prj]")
    with pytest.raises(SpecError) as exc:
        train_sft(p, small(dataset_dir, tmp_path / "run"))
    msg = str(exc.value)
    assert msg.startswith(f"{p}:{line_of(text, 'gate_prj')}: lora.target_modules[5]: the model (Qwen2ForCausalLM) "
                          "has no module 'gate_prj'; its linear layers are ")
    assert "gate_proj" in msg
    run = tmp_path / "run"
    assert not list(run.glob("checkpoint-*")) and not (run / "adapter").exists()  # checked before training
    assert not (run / "log_history.json").exists()


def test_stage_and_missing_dataset(tmp_path):
    with pytest.raises(SpecError, match="this is a sft experiment; run it with `toolkit train sft`"):
        train_grpo(EXP / "sft_tiny_cpu.yaml")
    with pytest.raises(SpecError, match="no saved DatasetDict"):
        train_sft(EXP / "sft_tiny_cpu.yaml", {"dataset.path": str(tmp_path / "nothing"),
                                               "output_dir": str(tmp_path / "run")})
