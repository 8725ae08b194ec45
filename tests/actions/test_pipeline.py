"""A renamed vocabulary through the whole pipeline: build-dataset, SFT, evaluate offline and in
closed loop with the spec as the rule model. A mismatch is refused before any simulation."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from tests.actions.conftest import ROOT, small_scenario
from toolkit.cli import app
from toolkit.spec.source import SpecError

runner = CliRunner()


def _dataset_spec(folder: Path, specs, templates: Path, descriptors: Path, episodes: int = 3) -> Path:
    path = folder / "renamed_ds.yaml"
    path.write_text(yaml.safe_dump({
        "name": "renamed", "scenario": str(small_scenario(folder)), "episodes": episodes, "seed": 0,
        "rules": str(specs["renamed"]), "descriptors": str(descriptors), "templates": str(templates),
        "output": {"dir": str(folder / "out")}, "workers": 1}))
    return path


@pytest.fixture(scope="module")
def data(specs, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("renamed_ds")
    spec = _dataset_spec(d, specs, specs["dir"] / "templates_renamed", specs["dir"] / "descriptors_renamed.yaml")
    r = runner.invoke(app, ["build-dataset", str(spec), "--out", str(d / "ds")])
    assert r.exit_code == 0, r.output
    return d / "ds"


def test_the_dataset_speaks_the_declared_vocabulary(data, specs):
    import datasets

    dd = datasets.load_from_disk(str(data))
    labels = {a for split in dd.values() for a in split["action"]}
    assert labels == {"speed_up", "keep", "slow_down"}
    row = dd["train"][0]
    system = row["prompt"][0]["content"]
    assert "- Speed_up: go faster by one step.\n- Keep: stay at the present speed.\n" \
           "- Slow_down: go slower by one step." in system
    assert row["target"] == f"The recommended action is: {row['action'].capitalize()}."
    manifest = json.loads((data / "manifest.json").read_text())
    assert [a["name"] for a in manifest["actions"]] == ["speed_up", "keep", "slow_down"]
    card = (data / "README.md").read_text()
    assert "| split | episodes | samples | speed_up | keep | slow_down |" in card
    assert "| speed_up | go faster by one step | speed +1 step (accel x decision interval) |" in card
    for split in dd.values():   # drones start in the idle action, then carry the previous label
        assert {json.loads(o)["ownship"]["last_action"] for o in split["observation"]} <= labels


def test_a_template_that_cannot_render_the_actions_stops_the_build_before_simulating(specs, tmp_path):
    spec = _dataset_spec(tmp_path, specs, ROOT / "templates", specs["dir"] / "descriptors_renamed.yaml")
    r = runner.invoke(app, ["build-dataset", str(spec), "--out", str(tmp_path / "ds")])
    assert r.exit_code == 2
    assert f"error: {ROOT / 'templates' / 'user.j2'}:" in r.output and str(specs["renamed"]) in r.output
    assert not (tmp_path / "ds").exists()        # nothing simulated, nothing written


def test_sft_offline_and_closed_loop(data, specs, tmp_path):
    from toolkit.train import train_sft

    run = tmp_path / "sft"
    rewards = specs["dir"] / "rewards_renamed.yaml"
    train_sft(ROOT / "experiments" / "sft_tiny_cpu.yaml",
              {"dataset.path": str(data), "output_dir": str(run), "max_steps": 4, "logging_steps": 2,
               "save_steps": 1000, "rewards": str(rewards), "evaluation.max_samples": 16})
    metrics = json.loads((run / "metrics.json").read_text())
    names = {"speed_up", "keep", "slow_down"}
    acc = metrics["evaluation"]                 # the accuracy ran with the renamed parser
    assert set(acc["labels"]) <= names and set(acc["score"]["confusion"]) <= names
    assert 0 <= metrics["action_accuracy"] <= 1
    assert (run / "rulespec.yaml").read_text() == specs["renamed"].read_text()
    # the shipped reward spec cannot read the renamed labels: refused before any training
    with pytest.raises(SpecError, match=r"has the actions keep, slow_down, speed_up, which the parser of .*rewards\.yaml"):
        train_sft(ROOT / "experiments" / "sft_tiny_cpu.yaml",
                  {"dataset.path": str(data), "output_dir": str(tmp_path / "sft2"), "max_steps": 1})

    # offline: the spec as the rule model (100%), the tiny model scored over the declared actions
    out = tmp_path / "offline"
    r = runner.invoke(app, ["evaluate", "offline", str(specs["renamed"]), str(run), "--dataset", str(data),
                            "--limit", "40", "--threads", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    rows = {row["model"]: row for row in csv.DictReader(open(out / "table2.csv"))}
    assert float(rows["Rules"]["accuracy"]) == 1.0
    assert {"keep_precision", "confusion_slow_down_invalid"} <= set(rows["Rules"])
    assert not any("hold" in k for k in rows["Rules"])
    # the shipped rule spec speaks another vocabulary: refused, naming both specs (`rules` alone
    # is the dataset's own rule set-up)
    r = runner.invoke(app, ["evaluate", "offline", str(ROOT / "rulespecs" / "deconfliction.yaml"), "--dataset",
                            str(data), "--limit", "8"])
    # (the dataset's rules are its own copy of the renamed spec, inputs/rules.yaml)
    assert r.exit_code == 2 and "deconfliction.yaml" in r.output and str(data / "inputs" / "rules.yaml") in r.output

    # closed loop: the tiny model in 2 seats, the renamed spec flies the rest and the Rules row
    out = tmp_path / "closed"
    r = runner.invoke(app, ["evaluate", "closed-loop", str(specs["renamed"]), str(run), "--rules", str(specs["renamed"]),
                            "--scenarios", str(small_scenario(tmp_path, "cl")), "--episodes", "1", "--llm-agents", "2",
                            "--workers", "1", "--threads", "1", "--no-snapshots", "--out", str(out)])
    assert r.exit_code == 0, r.output
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert not any(rec.get("error") for rec in records)
    for rec in records:
        assert set(rec["actions"]) == {"speed_up", "keep", "slow_down"} and sum(rec["actions"].values()) == \
            rec["decisions"] > 0
    # the shipped rule-based agents cannot fly among a renamed model: refused before any episode
    r = runner.invoke(app, ["evaluate", "closed-loop", str(run), "--scenarios", str(small_scenario(tmp_path, "cl2")),
                            "--episodes", "1", "--llm-agents", "2", "--workers", "1", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "differ from those of" in r.output and not (tmp_path / "x" / "episodes.jsonl").exists()
