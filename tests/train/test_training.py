"""End to end on the tiny model: SFT loss falls, GRPO logs every reward component, the adapter
loads back with the same outputs, a run resumes from its checkpoint, curves are plotted."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.train import train_grpo, train_sft

ROOT = Path(__file__).resolve().parents[2]
EXP = ROOT / "experiments"
SFT_STEPS = 30


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def sft_overrides(dataset_dir: Path, out: Path, **extra) -> dict:
    return {"dataset.path": str(dataset_dir), "output_dir": str(out), "max_steps": SFT_STEPS,
            "per_device_train_batch_size": 8, "logging_steps": 5, "save_steps": 20, "evaluation.max_samples": 24,
            "evaluation.batch_size": 24, **extra}


@pytest.fixture(scope="session")
def sft_run(dataset_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "sft"
    metrics = train_sft(EXP / "sft_tiny_cpu.yaml", sft_overrides(dataset_dir, out))
    return out, metrics


@pytest.fixture(scope="session")
def grpo_run(dataset_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "grpo"
    metrics = train_grpo(EXP / "grpo_tiny_cpu.yaml", {
        "dataset.path": str(dataset_dir), "output_dir": str(out), "max_steps": 4, "logging_steps": 1,
        "save_steps": 100, "evaluation.max_samples": 8})
    return out, metrics


@pytest.mark.slow
def test_sft_loss_falls_and_run_is_complete(sft_run):
    out, metrics = sft_run
    log = json.loads((out / "log_history.json").read_text())
    losses = [h["loss"] for h in log if "loss" in h]
    assert len(losses) == SFT_STEPS // 5
    assert losses[-1] < 0.25 * losses[0], losses
    for f in ("adapter/adapter_config.json", "adapter/adapter_model.safetensors", "experiment.yaml",
              "trainer_config.json", "dataset_manifest.json", "dataset_card.md", "rewards.yaml", "run.json",
              "metrics.json", "base_model/config.json", "base_model/tokenizer.json"):
        assert (out / f).is_file(), f
    trainer_config = json.loads((out / "trainer_config.json").read_text())
    assert trainer_config["completion_only_loss"] in (None, True)        # TRL's default: completion only
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["ceiling"] == 1.0 and saved["split"] == "validation"
    assert saved["evaluation"]["samples"] == 24
    assert 0.0 <= saved["action_accuracy"] <= 1.0
    assert saved["fraction_of_ceiling"] == pytest.approx(saved["action_accuracy"])
    assert set(saved["evaluation"]) >= {"generate", "score"}
    assert metrics["loss_first"] == losses[0]


@pytest.mark.slow
def test_adapter_loads_back_with_the_same_outputs(sft_run, dataset_dir):
    import datasets
    import torch
    from peft import PeftModel
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from toolkit.rewards import load_parser
    from toolkit.train.accuracy import action_accuracy

    out, _ = sft_run
    saved = json.loads((out / "metrics.json").read_text())["evaluation"]
    base = AutoModelForCausalLM.from_pretrained(out / "base_model")
    tok = AutoTokenizer.from_pretrained(out / "adapter")
    val = datasets.load_from_disk(str(dataset_dir))["validation"].select(range(24))
    plain = action_accuracy(base, tok, val, load_parser(ROOT / "rulespecs" / "rewards.yaml"), "score", 24)
    model = PeftModel.from_pretrained(base, out / "adapter")
    again = action_accuracy(model, tok, val, load_parser(ROOT / "rulespecs" / "rewards.yaml"), "both", 24)
    assert again["score"]["logprob_sum"] == pytest.approx(saved["score"]["logprob_sum"], rel=1e-5)
    assert again["score"]["confusion"] == saved["score"]["confusion"]
    assert again["generate"]["confusion"] == saved["generate"]["confusion"]
    assert abs(plain["score"]["logprob_sum"] - again["score"]["logprob_sum"]) > 1.0   # the adapter matters
    ids = tok("hello", return_tensors="pt")["input_ids"]
    with torch.no_grad():
        merged = model.merge_and_unload()(ids).logits
    reloaded = PeftModel.from_pretrained(AutoModelForCausalLM.from_pretrained(out / "base_model"), out / "adapter")
    with torch.no_grad():
        assert torch.allclose(reloaded(ids).logits, merged, atol=1e-4)


@pytest.mark.slow
def test_resume_from_last_checkpoint(sft_run, dataset_dir, tmp_path):
    out, _ = sft_run
    copy = tmp_path / "sft"
    shutil.copytree(out, copy)
    first = json.loads((out / "log_history.json").read_text())
    last = max(int(p.name.split("-")[1]) for p in copy.glob("checkpoint-*"))
    assert last >= 20
    # a different seed would change every step of a fresh start; a resumed run keeps the logged
    # steps up to its checkpoint and adds the new ones
    train_sft(EXP / "sft_tiny_cpu.yaml", sft_overrides(dataset_dir, copy, max_steps=SFT_STEPS + 5, seed=1,
                                                       **{"evaluation.split": None}))
    log = json.loads((copy / "log_history.json").read_text())
    steps = [h["step"] for h in log if "loss" in h]
    assert steps == list(range(5, SFT_STEPS + 6, 5))
    kept = [h for h in log if "loss" in h and h["step"] <= last]
    assert kept == [h for h in first if "loss" in h and h["step"] <= last]
    assert sha(copy / "base_model" / "model.safetensors") == sha(out / "base_model" / "model.safetensors")


@pytest.mark.slow
def test_grpo_logs_every_reward_component(grpo_run):
    out, metrics = grpo_run
    log = json.loads((out / "log_history.json").read_text())
    steps = [h for h in log if "reward" in h]
    assert len(steps) == 4
    weights = json.loads((out / "trainer_config.json").read_text())["reward_weights"]
    assert weights == [1.0, 1.0, 0.0]
    for h in steps:
        comps = [h[f"rewards/{n}/mean"] for n in ("format", "action", "safety")]
        assert 0.0 <= comps[0] <= 1.0 and comps[1] in (-0.5, -0.375, -0.25, -0.125, 0.0, 0.125, 0.25, 0.375, 0.5)
        assert -0.5 <= comps[2] <= 0.5
        assert h["reward"] == pytest.approx(sum(w * c for w, c in zip(weights, comps)), abs=1e-5)
        assert h["completions/max_length"] <= 10
    assert (out / "adapter" / "adapter_model.safetensors").is_file()
    assert metrics["reward_first"] == steps[0]["reward"]


@pytest.mark.slow
def test_sft_and_grpo_share_the_tiny_base(sft_run, grpo_run):
    for f in ("model.safetensors", "tokenizer.json"):
        assert sha(sft_run[0] / "base_model" / f) == sha(grpo_run[0] / "base_model" / f)


@pytest.mark.slow
def test_plot_training(sft_run, grpo_run, tmp_path):
    png = tmp_path / "curves.png"
    res = CliRunner().invoke(app, ["plot-training", str(sft_run[0]), str(grpo_run[0]), "--out", str(png)])
    assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    res = CliRunner().invoke(app, ["plot-training", str(tmp_path / "missing")])
    assert res.exit_code == 2 and "no log history" in res.output


def test_tiny_build_is_deterministic(dataset_dir, tmp_path):
    import datasets
    from transformers import AutoTokenizer

    from toolkit.spec.experiment import TinySpec
    from toolkit.train.tiny import build_tiny

    train = datasets.load_from_disk(str(dataset_dir))["train"]
    spec = TinySpec(vocab_size=512)
    a, b = build_tiny(train, spec, tmp_path / "a"), build_tiny(train, spec, tmp_path / "b")
    for f in ("model.safetensors", "tokenizer.json", "config.json"):
        assert sha(a / f) == sha(b / f), f
    tok = AutoTokenizer.from_pretrained(a)
    assert len(tok) <= 512
    msgs = train[0]["prompt"]
    text = tok.apply_chat_template(msgs, tokenize=False, add_generation_prompt=True)
    assert text == "".join(f"<|im_start|>{m['role']}\n{m['content']}<|im_end|>\n" for m in msgs) + \
        "<|im_start|>assistant\n"
    assert tok.decode(tok(text)["input_ids"]) == text                   # byte-level: lossless
    c = build_tiny(train, TinySpec(vocab_size=512, seed=1), tmp_path / "c")
    assert sha(c / "model.safetensors") != sha(a / "model.safetensors")


@pytest.mark.slow
def test_resume_refuses_another_experiments_checkpoints(sft_run, dataset_dir, tmp_path):
    from toolkit.spec.source import SpecError

    copy = tmp_path / "sft"
    shutil.copytree(sft_run[0], copy, ignore=shutil.ignore_patterns("base_model"))
    with pytest.raises(SpecError, match="holds checkpoints of a run with another lora"):
        train_sft(EXP / "sft_tiny_cpu.yaml", sft_overrides(dataset_dir, copy, **{"lora.r": 4}))


@pytest.mark.slow
def test_run_folder_reward_spec_loads_on_its_own(grpo_run):
    from toolkit.rewards import compile_rewards

    r = compile_rewards(grpo_run[0] / "rewards.yaml")
    assert r.names == ["format", "action", "safety"] and r.weights == [1.0, 1.0, 0.0]
    assert r.spec.rulespec_path == (grpo_run[0] / "rulespec.yaml").resolve()
