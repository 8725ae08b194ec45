"""`toolkit build-dataset` end to end: real BlueSky, the rule engine, datasets on disk."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from datasets import load_from_disk
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.dataset.build import build
from toolkit.prompts import load_renderer
from toolkit.rules import load_engine
from toolkit.spec.observation import Observation
from toolkit.spec.source import SpecError

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "experiments" / "datasets" / "default.yaml"
NATURAL = ROOT / "experiments" / "datasets" / "natural.yaml"   # the default without its declared sampling
SMALL = {"episodes": 3}
runner = CliRunner()


def files_of(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "default"
    result = build(SPEC, SMALL, out, workers=1, progress=False)
    return out, result


@pytest.fixture(scope="module")
def natural(built, tmp_path_factory) -> Path:
    """The same simulation assembled without the default's sampling: the reference of the tests
    that compare rows one by one, or that exercise the simulation itself (resume, executors)."""
    import shutil

    out, _ = built
    plain = tmp_path_factory.mktemp("natural") / "natural"
    plain.mkdir()
    shutil.copytree(out / "shards", plain / "shards")
    shutil.copy(out / "simulation.lock.json", plain)
    build(NATURAL, SMALL, plain, workers=1, progress=False)
    return plain


def test_rows_labels_prompts_and_splits(built):
    out, result = built
    dd = load_from_disk(str(out))
    assert set(dd) == {"train", "validation", "test"} and sum(result.counts.values()) > 200
    manifest = json.loads((out / "manifest.json").read_text())
    engine = load_engine(ROOT / "rulespecs" / "deconfliction.yaml", manifest["rule_parameters"], seed=manifest["seed"])
    durable = load_engine(ROOT / "rulespecs" / "deconfliction.yaml", manifest["rule_parameters"],
                          seed=manifest["seed"], engine="durable")
    renderer = load_renderer(descriptors=ROOT / "rulespecs" / "descriptors.yaml", templates=ROOT / "templates",
                             parameters=engine.parameters)
    episodes = {}
    for split, ds in dd.items():
        episodes[split] = set(ds["episode"])
        obs = [Observation.model_validate_json(o) for o in ds["observation"]]
        decisions = engine.decide_batch(obs)
        assert [d.action for d in decisions] == ds["action"]
        assert [d.rule_id for d in decisions] == ds["rule_id"]
        assert [d.action for d in durable.decide_batch(obs[:300])] == ds["action"][:300]
        for row, o in zip(ds.select(range(min(len(ds), 200))), obs):
            text = renderer.render(o, row["action"])
            assert row["prompt"] == [{"role": "system", "content": text.system}, {"role": "user", "content": text.user}]
            assert row["completion"] == [{"role": "assistant", "content": text.response}]
            assert row["messages"] == row["prompt"] + row["completion"]
            assert row["target"] == f"The recommended action is: {row['action'].capitalize()}."
    assert not (episodes["train"] & episodes["validation"] or episodes["train"] & episodes["test"]
                or episodes["validation"] & episodes["test"])
    assert all(episodes.values())
    card = (out / "README.md").read_text()
    assert "## Determinability" in card and "## Rule firings" in card
    assert manifest["hashes"]["files"]["rules"] and manifest["versions"]["bluesky-simulator"]
    ceiling = manifest["determinability"]["train"]["ceiling"]
    assert 0 < ceiling <= 1
    assert (out / "parquet" / "train.parquet").is_file()


def test_rebuild_is_byte_identical_and_parallel_equal(built, tmp_path):
    out, _ = built
    again = tmp_path / "again"
    build(SPEC, SMALL, again, workers=2, progress=False)
    a, b = files_of(out), files_of(again)
    a.pop("simulation.lock.json"), b.pop("simulation.lock.json")
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_threshold_change_changes_prompts_and_nothing_else(built, natural, tmp_path):
    out, _ = built
    # the shards are the same simulation: reuse them, only labels/prompts are re-derived; row by
    # row, so the natural mix (the default's dedup and balance regroup rows by their prompts)
    other = tmp_path / "other"
    other.mkdir()
    for name in ("shards", "simulation.lock.json"):
        src = out / name
        (other / name).symlink_to(src, target_is_directory=src.is_dir())
    base = load_from_disk(str(natural))["train"]
    # the "unsafe"/"safe" intruder-distance edge (safe_distance_m = 400) moved down to 250 m: the
    # prompts no longer determine the labels, refused before simulating unless allowed
    moved = {**SMALL, "descriptor_overrides.intruder_distance.edges[1]": 250}
    with pytest.raises(SpecError, match="not proven to determine the labels"):
        build(NATURAL, moved, tmp_path / "refused", workers=1, progress=False)
    assert not (tmp_path / "refused").exists()
    build(NATURAL, moved, other, workers=1, progress=False, allow_undetermined=True)
    assert json.loads((other / "manifest.json").read_text())["prompt_check"]["status"] == "counterexample"
    assert "descriptor `intruder_distance` (quantity `intruder.distance_m`) has no edge at safe_distance_m = 400" \
        in (other / "README.md").read_text()
    assert "Static check (`toolkit prompts check`" in (out / "README.md").read_text()
    assert json.loads((out / "manifest.json").read_text())["prompt_check"]["status"] == "proven"
    changed = load_from_disk(str(other))["train"]
    for col in ("episode", "step", "agent_id", "observation", "action", "rule_id", "target"):
        assert base[col] == changed[col]
    users = [(p[1]["content"], q[1]["content"]) for p, q in zip(base["prompt"], changed["prompt"])]
    assert any(a != b for a, b in users)


def test_relabel_with_new_rules_without_resimulating(built, tmp_path):
    out, _ = built
    new_rules = tmp_path / "wide.yaml"
    new_rules.write_text((ROOT / "rulespecs" / "deconfliction.yaml").read_text().replace("value: 400", "value: 700"))
    r = runner.invoke(app, ["relabel", str(out), "--rules", str(new_rules), "--out", str(tmp_path / "re")])
    assert r.exit_code == 0, r.output
    base, re = load_from_disk(str(out))["train"], load_from_disk(str(tmp_path / "re"))["train"]
    assert base["observation"] == re["observation"]
    engine = load_engine(new_rules)
    assert re["action"] == [d.action for d in engine.decide_batch(
        [Observation.model_validate_json(o) for o in re["observation"]])]
    assert base["action"] != re["action"]


def test_render_command_prints_a_sample(built):
    out, _ = built
    r = runner.invoke(app, ["render", str(SPEC), "--index", "3", "--set", "episodes=3", "--set",
                            f"output.dir={out}"])
    assert r.exit_code == 0, r.output
    assert "## system" in r.output and "## user" in r.output and "The recommended action is:" in r.output


def test_output_folder_of_another_spec_is_refused(built):
    out, _ = built
    before = files_of(out)
    with pytest.raises(SpecError, match="holds data of a different spec"):
        build(SPEC, {**SMALL, "seed": 5}, out, workers=1, progress=False)
    assert files_of(out) == before


@pytest.mark.parametrize("override, message", [
    ({"episodes": "many"}, "episodes: Input should be a valid integer"),
    ({"scenario": "nowhere.yaml"}, "scenario: 'nowhere.yaml' not found"),
    ({"rule_parameters.safe_distance_m": "far"}, "rule_parameters.safe_distance_m: Input should be a valid number"),
])
def test_bad_input_fails_before_simulating(tmp_path, override, message):
    with pytest.raises(SpecError, match=message):
        build(SPEC, override, tmp_path / "o", workers=1, progress=False)
    assert not (tmp_path / "o").exists()


def test_template_error_fails_before_simulating(tmp_path):
    tpl = tmp_path / "templates"
    tpl.mkdir()
    for p in (ROOT / "templates").iterdir():
        (tpl / p.name).write_text(p.read_text())
    (tpl / "user.j2").write_text((tpl / "user.j2").read_text() + "\n{{ ownship.no_such_field }}\n")
    with pytest.raises(Exception, match="user.j2"):
        build(SPEC, {"templates": str(tpl)}, tmp_path / "o", workers=1, progress=False)
    assert not (tmp_path / "o").exists()


def test_failing_rule_spec_fails_before_simulating(tmp_path):
    bad = tmp_path / "gap.yaml"
    bad.write_text((ROOT / "rulespecs" / "deconfliction.yaml").read_text().replace(
        "when: not near and threat and not threat_ahead", "when: not near and threat and not threat_ahead and false"))
    with pytest.raises(SpecError, match="fails `toolkit rules check`"):
        build(SPEC, {"rules": str(bad)}, tmp_path / "o", workers=1, progress=False)


def test_killed_build_resumes_to_the_same_result(natural, tmp_path):
    out = natural   # the simulation is what resumes: assembled without sampling, to keep it quick
    resumed = tmp_path / "resumed"
    cmd = [sys.executable, "-m", "toolkit.cli", "build-dataset", str(NATURAL), "--out", str(resumed),
           "--set", "episodes=3", "--workers", "1", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and not list((resumed / "shards").glob("episode-*.json")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    shards = list((resumed / "shards").glob("episode-*.json"))
    assert 1 <= len(shards) < 3 and not (resumed / "dataset_dict.json").exists()
    result = build(NATURAL, SMALL, resumed, workers=1, progress=False)
    assert result.reused == len(shards) and result.simulated == 3 - len(shards)
    a, b = files_of(out), files_of(resumed)
    assert [k for k in a if a[k] != b.get(k)] == []


def test_ray_executor_gives_the_same_bytes(natural, tmp_path):
    import ray
    out = natural   # the executor runs the simulation: assembled without sampling, to keep it quick
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        build(NATURAL, SMALL, tmp_path / "ray", progress=False, executor="ray")
    finally:
        ray.shutdown()
    a, b = files_of(out), files_of(tmp_path / "ray")
    assert [k for k in a if a[k] != b.get(k)] == []


def _copy_build(built, folder: Path) -> Path:
    import shutil
    out, _ = built
    shutil.copytree(out, folder)
    return folder


def test_a_damaged_shard_is_simulated_again(built, tmp_path, monkeypatch):
    """A truncated shard (a disk that filled, a copy cut short) is simulated again; the build
    then gives the same bytes. (Simulation is replaced by the stored shard: the loop is tested
    here, real resumption by test_killed_build_resumes_to_the_same_result.)"""
    import toolkit.dataset.build as build_module

    out, _ = built
    copy = _copy_build(built, tmp_path / "d")
    shard = copy / "shards" / "episode-00001.json"
    whole = shard.read_bytes()
    shard.write_bytes(whole[: len(whole) // 2])
    calls = []

    def restore(plan, todo, advance, executor, address, retries):
        calls.append(list(todo))
        for e in todo:
            (plan.shards / f"episode-{e:05d}.json").write_bytes(whole)

    monkeypatch.setattr(build_module, "_simulate", restore)
    result = build(SPEC, SMALL, copy, workers=1, progress=False)
    assert calls == [[], [1]] and result.simulated == 1 and result.reused == 2
    a, b = files_of(out), files_of(copy)
    assert [k for k in a if a[k] != b.get(k)] == [] and a.keys() == b.keys()
    assert b["inputs/rules.yaml"] == (ROOT / "rulespecs" / "deconfliction.yaml").read_bytes()


def test_a_failing_episode_is_retried_then_reported_and_the_shards_are_kept(built, tmp_path, monkeypatch):
    import toolkit.dataset.build as build_module

    copy = _copy_build(built, tmp_path / "d")
    (copy / "shards" / "episode-00002.json").unlink()
    before = files_of(copy)
    attempts = []

    def broken(task):
        attempts.append(task.episode)
        raise OSError("BlueSky crashed")

    monkeypatch.setattr(build_module, "simulate", broken)
    r = runner.invoke(app, ["build-dataset", str(SPEC), "--out", str(copy), "--set", "episodes=3", "--workers", "1",
                            "--quiet"])
    assert r.exit_code == 2 and "1 of 1 episodes failed after 2 attempts" in r.output
    assert "episode 2: OSError: BlueSky crashed" in r.output and attempts == [2, 2]
    assert files_of(copy) == before


@pytest.mark.parametrize("value", ["out/cells_eval", "123", "x # y", "a`b <img src=x>\n\n# heading", "true", "",
                                   3, 0.25, ["test"], {"cover": "cells"}, True, None])
def test_the_cards_command_reads_back_to_the_same_overrides(value):
    """The card's `Built by` line quotes each --set value so that the command, run again, applies
    the same value (a string YAML would read as a number, or cut at `#`, is written in JSON)."""
    import shlex

    from toolkit.dataset.build import _set_value
    from toolkit.spec.source import parse_overrides

    word = shlex.split(shlex.quote(f"key={_set_value(value)}"))
    assert parse_overrides(word) == {"key": value} and "\n" not in _set_value(value)
