"""Evaluation pieces without BlueSky or a model: metrics, Table 3 bolding, retries, model resolution."""

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.evaluate.closed_loop import Task, resolve_scenarios, run_all
from toolkit.evaluate.metrics import aggregate, bold_table3, classification, table2, table3
from toolkit.evaluate.models import EvaluationError, ModelError, resolve_model, resolve_models

runner = CliRunner()


# -- Table 2 metrics ------------------------------------------------------------------------
def test_classification_hand_worked():
    labels = ["hold", "hold", "hold", "accelerate", "decelerate", "decelerate"]
    pred = ["hold", "accelerate", None, "accelerate", "decelerate", "hold"]
    m = classification(pred, labels, ("accelerate", "hold", "decelerate"))
    assert m["accuracy"] == pytest.approx(3 / 6)
    assert m["invalid"] == 1 and m["invalid_rate"] == pytest.approx(1 / 6)
    assert m["confusion"]["hold"] == {"accelerate": 1, "hold": 1, "decelerate": 0, "invalid": 1}
    # hold: tp 1, predicted 2 (one wrong from decelerate), support 3
    assert m["per_class"]["hold"]["precision"] == pytest.approx(1 / 2)
    assert m["per_class"]["hold"]["recall"] == pytest.approx(1 / 3)
    assert m["per_class"]["hold"]["f1"] == pytest.approx(2 * (1 / 2) * (1 / 3) / (1 / 2 + 1 / 3))
    assert m["per_class"]["accelerate"]["precision"] == pytest.approx(1 / 2)
    assert m["per_class"]["decelerate"]["recall"] == pytest.approx(1 / 2)
    macro_p = (1 / 2 + 1 / 2 + 1) / 3
    assert m["macro"]["precision"] == pytest.approx(macro_p)
    tables = table2([{"label": "M", "decoder": "score", "metrics": m, "latency_per_sample_s": 0.01}], "cap")
    assert "| M | score | 50 |" in tables["md"]
    assert tables["csv"].splitlines()[1].startswith("M,score,6,0.5,")
    assert "\\textbf{M} & 50" in tables["tex"]


def test_unparseable_is_never_correct():
    m = classification([None, None], ["hold", "hold"], ("accelerate", "hold", "decelerate"))
    assert m["accuracy"] == 0 and m["invalid_rate"] == 1


# -- Table 3 aggregation and bolding --------------------------------------------------------
def _ep(all_, ll, sr, t, error=None):
    return {"nmac_all": all_, "nmac_ll": ll, "nmac_lr": all_ - ll, "nmac_rr": 0, "success_rate": sr,
            "mean_flight_time_s": None if t is None else 60 * t, "decisions": 10, "invalid": 0,
            "policy_seconds": 0.1, "error": error}


def test_aggregate_mean_std_and_failures():
    st = aggregate([_ep(1, 1, 0.8, 5), _ep(3, 1, 0.6, 7), _ep(0, 0, 0, None, error="boom")])
    assert st["episodes"] == 3 and st["failed"] == 1 and st["completed_episodes"] == 2
    assert st["all"]["mean"] == pytest.approx(2) and st["all"]["std"] == pytest.approx(1)
    assert st["sr"]["mean"] == pytest.approx(0.7) and st["time"]["mean"] == pytest.approx(6)


def test_bolding_follows_the_caption():
    # SR best 0.80: Fast (SR 0.70 < 0.72) is not eligible for Time though it is fastest; Mid (0.75) is.
    stats = {"A": {"Safe": aggregate([_ep(1, 0, 0.80, 8)]), "Mid": aggregate([_ep(2, 2, 0.75, 6)]),
                   "Fast": aggregate([_ep(4, 1, 0.70, 3)])}}
    bold = bold_table3(stats)["A"]
    assert bold["Safe"] == {"all", "ll", "sr"}
    assert bold["Mid"] == {"lr", "time"}
    assert bold["Fast"] == set()
    md = table3(stats, "caption")["md"]
    assert "| A | Mid | 2.0±0.0 | 2.0±0.0 | **0.0±0.0** | 0.75±0.00 | **6.0±0.0** |" in md
    tex = table3(stats, "caption")["tex"]
    assert "\\multicolumn{5}{c}{\\textbf{Safe}}" in tex and "\\textbf{0.80$\\pm$0.00}" in tex


def test_ties_are_all_bold():
    stats = {"B": {"X": aggregate([_ep(1, 0, 0.5, 6)]), "Y": aggregate([_ep(1, 0, 0.5, 6)])}}
    assert bold_table3(stats)["B"]["X"] == bold_table3(stats)["B"]["Y"] == {"all", "ll", "lr", "sr", "time"}


# -- retries: a crashed episode is retried once, then reported ------------------------------
def _task(episode):
    return Task(0, "A", "A.yaml", (), episode, episode, 1, "rules.yaml")


def flaky_worker(task):
    """Episode 1 fails on its first attempt; episode 2 always fails; episode 3 kills its worker once."""
    if task.episode == 1 and task.attempt == 1:
        raise RuntimeError("transient")
    if task.episode == 3 and task.attempt == 1 and os.environ.get("EVAL_TEST_IN_POOL"):
        os._exit(3)
    if task.episode == 2:
        return {"scenario": "A", "episode": 2, "error": "RuntimeError: always"}
    if task.episode == 1:
        return {"scenario": "A", "episode": 1, "ok": True}
    return {"scenario": "A", "episode": task.episode, "ok": True}


def _safe_worker(task):
    try:
        return flaky_worker(task)
    except RuntimeError as exc:
        return {"scenario": "A", "episode": task.episode, "error": str(exc)}


def test_retry_in_process():
    records = run_all([_task(e) for e in range(3)], _safe_worker, workers=1)
    assert [r["episode"] for r in records] == [0, 1, 2]
    assert records[0]["attempts"] == 1 and records[0]["ok"]
    assert records[1]["attempts"] == 2 and records[1]["ok"] and records[1]["first_error"] == "transient"
    assert records[2]["attempts"] == 2 and records[2]["error"] == "RuntimeError: always"


def test_retry_in_a_pool_survives_a_dead_worker(monkeypatch):
    monkeypatch.setenv("EVAL_TEST_IN_POOL", "1")
    records = run_all([_task(e) for e in range(4)], _safe_worker, workers=2)
    assert [r["episode"] for r in records] == [0, 1, 2, 3]
    assert records[2]["error"] and records[2]["attempts"] == 2          # reported, not dropped
    assert records[3].get("ok") and records[3]["attempts"] >= 2          # the killed one ran again
    assert "died" in records[3]["first_error"]
    assert records[1].get("ok")


# -- model and scenario resolution ------------------------------------------------------------
def _fake_model(folder: Path, **config) -> Path:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"model_type": "qwen2", **config}))
    return folder


def _fake_adapter(folder: Path, base: str) -> Path:
    folder.mkdir(parents=True)
    (folder / "adapter_config.json").write_text(json.dumps({"base_model_name_or_path": base, "peft_type": "LORA"}))
    return folder


def test_resolution(tmp_path):
    base = _fake_model(tmp_path / "base", hidden_size=64)
    adapter = _fake_adapter(tmp_path / "run" / "adapter", str(base))
    assert resolve_model("rules").kind == "rules"
    ref = resolve_model(str(adapter))
    assert ref.base == str(base.resolve()) and ref.adapter == adapter and ref.label == "RUN"
    ref = resolve_model(f"Mine={base}+{adapter}")
    assert ref.label == "Mine" and ref.adapter == adapter
    refs = resolve_models(["rules", f"{base}", f"{base}"])
    assert [r.label for r in refs] == ["Rules", "Base", "Base-2"]


def test_missing_model_path(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        resolve_model(str(tmp_path / "nope"))
    with pytest.raises(ModelError, match="does not exist"):
        resolve_model("./runs/never_trained/adapter")


def test_adapter_of_another_base(tmp_path):
    base = _fake_model(tmp_path / "base", hidden_size=64)
    other = _fake_model(tmp_path / "other", hidden_size=32)
    adapter = _fake_adapter(tmp_path / "run" / "adapter", str(base))
    with pytest.raises(ModelError, match="was trained on the base model"):
        resolve_model(f"{other}+{adapter}")
    gone = _fake_adapter(tmp_path / "run2" / "adapter", str(tmp_path / "deleted_base"))
    with pytest.raises(ModelError, match="does not exist"):
        resolve_model(str(gone))


def test_unknown_scenario():
    assert set(resolve_scenarios(["A", "B", "C"])) == {"A", "B", "C"}
    with pytest.raises(EvaluationError, match="unknown scenario 'Z'.*declared scenarios: A, B, C"):
        resolve_scenarios(["A", "Z"])


@pytest.mark.parametrize("args, message", [
    (["offline", "/no/such/model", "--dataset", "/tmp"], "does not exist"),
    (["closed-loop", "rules", "--scenarios", "A", "Q", "--episodes", "1"], "unknown scenario 'Q'"),
])
def test_cli_bad_input_fails_before_running(tmp_path, args, message):
    out = tmp_path / "out"
    result = runner.invoke(app, ["evaluate", *args, "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert not out.exists()                                   # nothing ran, nothing written


def test_cli_adapter_of_another_base(tmp_path):
    base = _fake_model(tmp_path / "base", hidden_size=64)
    other = _fake_model(tmp_path / "other", hidden_size=32)
    adapter = _fake_adapter(tmp_path / "run" / "adapter", str(base))
    out = tmp_path / "out"
    result = runner.invoke(app, ["evaluate", "closed-loop", f"{other}+{adapter}", "--scenarios", "A",
                                 "--episodes", "1", "--out", str(out)])
    assert result.exit_code == 2 and "was trained on the base model" in result.output
    assert not out.exists()


def test_experiment_resolves_to_its_run(tmp_path, root):
    base = _fake_model(tmp_path / "run" / "base_model", hidden_size=64)
    _fake_adapter(tmp_path / "run" / "adapter", str(base))
    (tmp_path / "run" / "run.json").write_text(json.dumps({"stage": "sft", "base_model": str(base),
                                                           "adapter": "adapter"}))
    exp = (root / "experiments" / "sft_tiny_cpu.yaml").read_text()
    (tmp_path / "exp.yaml").write_text(exp.replace("output_dir: ../runs/sft_tiny_cpu", "output_dir: run"))
    ref = resolve_model(str(tmp_path / "exp.yaml"))
    assert ref.label == "SFT" and ref.adapter == tmp_path / "run" / "adapter" and ref.base == str(base.resolve())
    (tmp_path / "untrained.yaml").write_text(exp.replace("output_dir: ../runs/sft_tiny_cpu", "output_dir: nowhere"))
    with pytest.raises(ModelError, match="train it first"):
        resolve_model(str(tmp_path / "untrained.yaml"))


def test_shipped_evaluation_spec(root):
    from toolkit.spec.evaluation import is_evaluation_spec, load_evaluation

    path = root / "experiments" / "eval_tiny_cpu.yaml"
    assert is_evaluation_spec(path) and not is_evaluation_spec(root / "experiments" / "sft_tiny_cpu.yaml")
    loaded = load_evaluation(path)
    assert loaded.model_items()[0] == "Base=../runs/sft_tiny_cpu/base_model"
    assert loaded.spec.scenarios == ["A", "B", "C"] and loaded.spec.llm_agents == 10
