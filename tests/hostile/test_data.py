"""Data safety against hostile or unlucky inputs: nothing outside the output folder is touched,
nothing is half-written, a manifest can only name files inside its dataset, every failure is one
`error:` line with exit status 2.

The datasets here are made without BlueSky (hand-made observations labelled, rendered and
published by the same code as `build-dataset`), so every test runs in seconds."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.dataset.assemble import Inputs, label_and_render, publish
from toolkit.files import OutputError, lock_path, output_lock, switch_in, write_atomic
from toolkit.prompts import load_renderer
from toolkit.rules import load_rules
from toolkit.spec.manifest import RuleSetup, read_manifest
from toolkit.spec.source import SpecError

ROOT = Path(__file__).resolve().parents[2]
RULES = ROOT / "rulespecs" / "deconfliction.yaml"
DESCRIPTORS = ROOT / "rulespecs" / "descriptors.yaml"
TEMPLATES = ROOT / "templates"
SPEC = ROOT / "experiments" / "datasets" / "default.yaml"
runner = CliRunner()


def tree(folder: Path) -> dict[str, bytes | None]:
    """Every path under `folder` with its bytes (None for folders): a snapshot to compare."""
    return {str(p.relative_to(folder)): None if p.is_dir() else p.read_bytes()
            for p in sorted(folder.rglob("*"))}


def _observations(n: int) -> list[dict]:
    defaults = yaml.safe_load(RULES.read_text())["examples"]["defaults"]
    out = []
    for k in range(n):
        own = {**defaults["ownship"], "speed_mps": 10.0 + k % 30, "dist_to_next_wpt_m": 150.0 + 97.0 * k}
        intruders = [{**defaults["intruder"], "distance_m": 60.0 + 41.0 * ((k * 7) % 23),
                      "ahead": k % 3 != 0}][: k % 2 + (k % 5 == 0)]
        out.append({"ownship": own, "intruders": intruders})
    return out


def make_dataset(folder: Path, parameters: dict | None = None, descriptor_overrides: dict | None = None) -> Path:
    """A small published dataset: 6 episodes of 8 observations, labelled by the shipped rules."""
    setup = RuleSetup(path=RULES, parameters={"decision_interval_s": 5.0, **(parameters or {})}, seed=3)
    engine = load_rules(setup)
    renderer = load_renderer(DESCRIPTORS, TEMPLATES, engine.parameters, overrides=descriptor_overrides)
    obs = _observations(48)
    raw = [{"episode": k // 8, "step": k % 8, "time_s": 5.0 * (k % 8), "agent_id": f"A{k:02d}", "observation": o}
           for k, o in enumerate(obs)]
    splits = {e: "train" if e < 4 else "validation" if e == 4 else "test" for e in range(6)}
    rows = label_and_render(raw, engine, renderer)
    by_split = {s: [r for r in rows if splits[r["episode"]] == s] for s in ("train", "validation", "test")}
    fields = {"name": "hand-made", "command": "tests/hostile/test_data.py", "seed": 3, "episodes": 6,
              "episode_splits": {str(e): s for e, s in splits.items()}, "simulation": {}, "spec": {},
              "rule_parameters": engine.parameters, "descriptor_overrides": descriptor_overrides or {},
              "files": {"rules": "x", **renderer.hashes()}}
    publish(folder, by_split, fields, Inputs(setup, DESCRIPTORS, renderer), parquet=False)
    return folder


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("hostile") / "ds",
                        descriptor_overrides={"intruder_distance.edges[1]": 300})


@pytest.fixture
def copy(dataset, tmp_path) -> Path:
    """A private copy of the dataset (tests that write into it)."""
    shutil.copytree(dataset, tmp_path / "ds")
    return tmp_path / "ds"


def _rows(folder: Path) -> dict[str, list]:
    from datasets import load_from_disk

    dd = load_from_disk(str(folder))
    return {s: [(r["observation"], r["action"], r["prompt"][1]["content"]) for r in dd[s]] for s in dd}


# -- the atomic writer --------------------------------------------------------------------
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_get_the_umask_mode(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        write_atomic(tmp_path / "f.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "f.txt").stat().st_mode & 0o777 == mode
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]


@pytest.mark.parametrize("exchange", [True, False])
def test_a_folder_is_switched_whole(tmp_path, monkeypatch, exchange):
    import toolkit.files as files

    if not exchange:   # the two-rename path of systems without renameat2
        monkeypatch.setattr(files, "_exchange", lambda a, b: False)
    target, new = tmp_path / "d", tmp_path / "new"
    target.mkdir(), new.mkdir()
    (target / "old.txt").write_text("old")
    (new / "new.txt").write_text("new")
    switch_in(new, target)
    assert tree(tmp_path) == {"d": None, "d/new.txt": b"new"}


def test_one_writer_per_folder_and_no_lock_left(tmp_path):
    out = tmp_path / "out"
    with output_lock(out):
        with pytest.raises(OutputError, match="another toolkit process is writing this folder"):
            with output_lock(out):
                pass
    assert not lock_path(out).exists() and list(tmp_path.iterdir()) == []
    with output_lock(out):   # free again
        pass


def test_a_second_build_into_a_locked_folder_is_one_error_line(tmp_path):
    """Another process holds the folder (a running build): `build-dataset` exits 2 at once."""
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom toolkit.files import output_lock\n"
                               f"with output_lock({str(out)!r}):\n    print('held', flush=True)\n    time.sleep(120)"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert holder.stdout.readline().strip() == "held"
        r = subprocess.run([sys.executable, "-m", "toolkit.cli", "build-dataset", str(SPEC), "--out", str(out),
                            "--set", "episodes=1", "--quiet"], capture_output=True, text=True, cwd=tmp_path,
                           env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    finally:
        holder.kill()
        holder.wait()
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("error: ") and "another toolkit process is writing this folder" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not out.exists()


# -- build-dataset: where it may write -----------------------------------------------------
def test_out_inside_the_templates_folder_is_refused(tmp_path):
    tpl = shutil.copytree(TEMPLATES, tmp_path / "tpl")
    before = tree(tmp_path)
    r = runner.invoke(app, ["build-dataset", str(SPEC), "--out", str(tpl / "data"), "--set", f"templates={tpl}",
                            "--quiet"])
    assert r.exit_code == 2 and "lies inside the templates folder" in r.output
    assert tree(tmp_path) == before


def test_out_holding_a_source_is_refused(tmp_path):
    specs = tmp_path / "specs"
    specs.mkdir()
    spec = specs / "d.yaml"
    spec.write_text(SPEC.read_text().replace("../scenarios/", f"{SPEC.parent.parent}/scenarios/")
                    .replace("../../", f"{ROOT}/"))
    before = tree(tmp_path)
    r = runner.invoke(app, ["build-dataset", str(spec), "--out", str(tmp_path), "--quiet"])
    assert r.exit_code == 2 and "holds the dataset spec" in r.output
    assert tree(tmp_path) == before


def test_a_rule_parameter_interval_that_contradicts_the_scenario_is_refused(tmp_path):
    r = runner.invoke(app, ["build-dataset", str(SPEC), "--out", str(tmp_path / "o"),
                            "--set", "rule_parameters.decision_interval_s=7"])
    assert r.exit_code == 2 and "rule_parameters.decision_interval_s" in r.output
    assert "contradicts the decision interval" in r.output and not (tmp_path / "o").exists()


def test_a_damaged_lock_file_is_one_error_line(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "simulation.lock.json").write_text('{"scenario_dig')
    before = tree(tmp_path)
    r = runner.invoke(app, ["build-dataset", str(SPEC), "--out", str(out), "--quiet"])
    assert r.exit_code == 2 and "simulation.lock.json: damaged" in r.output
    assert len(r.output.strip().splitlines()) == 1 and tree(tmp_path) == before


def test_a_build_that_yields_no_samples_is_an_error():
    from toolkit.dataset.build import Plan, assemble

    plan = Plan(SPEC, {"episodes": 1})
    with pytest.raises(SpecError, match="the build yields no samples"):
        assemble(plan, {0: {"rows": [], "seed": 0}}, {})


# -- relabel -------------------------------------------------------------------------------
def test_relabel_into_a_folder_that_is_not_a_dataset_touches_nothing(dataset, tmp_path):
    foreign = tmp_path / "mine"
    (foreign / "sub").mkdir(parents=True)
    (foreign / "README.md").write_text("my notes")
    (foreign / "sub" / "data.bin").write_bytes(b"\x00\x01")
    before, source = tree(tmp_path), tree(dataset)
    r = runner.invoke(app, ["relabel", str(dataset), "--out", str(foreign)])
    assert r.exit_code == 2 and "not empty and holds no toolkit dataset" in r.output
    assert tree(tmp_path) == before and tree(dataset) == source


@pytest.mark.parametrize("setting, message", [
    ("safe_distanse_m=800", "did you mean 'safe_distance_m'"),
    ("safe_distance_m=.nan", "finite number"),
    ("safe_distance_m=.inf", "finite number"),
])
def test_relabel_rejects_bad_parameters(dataset, tmp_path, setting, message):
    before = tree(dataset)
    r = runner.invoke(app, ["relabel", str(dataset), "--out", str(tmp_path / "re"), "--param", setting])
    assert r.exit_code == 2 and message in r.output and r.output.startswith("error: ")
    assert not (tmp_path / "re").exists() and tree(dataset) == before
    assert list(tmp_path.iterdir()) == []


def test_relabel_records_what_it_applied_so_relabelling_again_changes_nothing(dataset, tmp_path):
    r = runner.invoke(app, ["relabel", str(dataset), "--out", str(tmp_path / "re"), "--param", "safe_distance_m=800"])
    assert r.exit_code == 0, r.output
    m = read_manifest(tmp_path / "re").manifest
    assert m.rules.parameters == {"decision_interval_s": 5.0, "safe_distance_m": 800.0} and m.rules.seed == 3
    assert m.descriptor_overrides == {"intruder_distance.edges[1]": 300}
    assert m.rule_parameters["safe_distance_m"] == 800.0
    assert m.relabelled_from == read_manifest(dataset).manifest.hashes.content
    assert _rows(tmp_path / "re") != _rows(dataset)
    r = runner.invoke(app, ["relabel", str(tmp_path / "re"), "--out", str(tmp_path / "again")])
    assert r.exit_code == 0, r.output
    assert _rows(tmp_path / "again") == _rows(tmp_path / "re")


def test_relabel_in_place_is_switched_whole_and_verified(copy, monkeypatch):
    """A failure while writing the new dataset (here: its verification) leaves the old one
    byte for byte, and nothing beside it."""
    import toolkit.dataset.assemble as assemble

    before = tree(copy)

    def broken(folder):
        raise RuntimeError("disk full")

    monkeypatch.setattr(assemble, "read_manifest", broken)
    r = runner.invoke(app, ["relabel", str(copy), "--param", "safe_distance_m=800"])
    assert r.exit_code == 2 and "disk full" in r.output
    assert tree(copy) == before and sorted(p.name for p in copy.parent.iterdir()) == ["ds"]
    monkeypatch.undo()
    r = runner.invoke(app, ["relabel", str(copy), "--param", "safe_distance_m=800"])
    assert r.exit_code == 0, r.output
    assert read_manifest(copy).manifest.rules.parameters["safe_distance_m"] == 800.0
    assert sorted(p.name for p in copy.parent.iterdir()) == ["ds"]


def test_relabel_into_another_dataset_replaces_it_whole(dataset, tmp_path):
    other = make_dataset(tmp_path / "other", parameters={"safe_distance_m": 600})
    (other / "stray.txt").write_text("left by hand")
    r = runner.invoke(app, ["relabel", str(dataset), "--out", str(other)])
    assert r.exit_code == 0, r.output
    assert not (other / "stray.txt").exists() and _rows(other) == _rows(dataset)


# -- the manifest: only files inside its dataset ----------------------------------------------
def _edit_manifest(folder: Path, **changes) -> None:
    f = folder / "manifest.json"
    data = json.loads(f.read_text())
    data.update(changes)
    f.write_text(json.dumps(data))


@pytest.mark.parametrize("field, value", [
    ("templates", "/tmp/evil/templates"),
    ("templates", "../../evil"),
    ("descriptors", "/etc/passwd"),
    ("rules", {"path": "/tmp/evil.yaml", "parameters": {}, "seed": 0}),
])
def test_a_manifest_naming_files_outside_its_dataset_is_refused(copy, tmp_path, field, value):
    _edit_manifest(copy, **{field: value})
    with pytest.raises(SpecError, match="lies outside the dataset folder"):
        read_manifest(copy)
    r = runner.invoke(app, ["relabel", str(copy), "--out", str(tmp_path / "re")])
    assert r.exit_code == 2 and "manifest.json" in r.output and "lies outside the dataset folder" in r.output
    assert not (tmp_path / "re").exists()


def test_a_symlink_out_of_the_dataset_is_refused(copy, tmp_path):
    evil = shutil.copytree(TEMPLATES, tmp_path / "evil")
    shutil.rmtree(copy / "inputs" / "templates")
    (copy / "inputs" / "templates").symlink_to(evil, target_is_directory=True)
    with pytest.raises(SpecError, match="templates: 'inputs/templates' lies outside the dataset folder"):
        read_manifest(copy)


@pytest.mark.parametrize("text, message", [
    ('{"format": 1, "name": NaN}', "not valid JSON"),
    ('[1, 2]', "expected a JSON object"),
    ('{"name": "old"}', "format None is not this toolkit's manifest format"),
    ('{"format": 1', "not valid JSON"),
    ('\xff\xfe', "not valid JSON"),
])
def test_a_damaged_manifest_is_one_error_line(copy, tmp_path, text, message):
    (copy / "manifest.json").write_bytes(text.encode("latin-1"))
    r = runner.invoke(app, ["relabel", str(copy), "--out", str(tmp_path / "re")])
    assert r.exit_code == 2 and message in r.output and len(r.output.strip().splitlines()) == 1


def test_non_finite_numbers_never_reach_a_manifest(copy):
    _edit_manifest(copy, rule_parameters={"safe_distance_m": 1e999})   # json writes Infinity
    with pytest.raises(SpecError, match="not valid JSON"):
        read_manifest(copy)
    with pytest.raises(Exception, match="finite"):
        RuleSetup(path=RULES, parameters={"safe_distance_m": math.nan})


# -- train: never writes into a folder that is not a run ------------------------------------------
def test_train_refuses_an_output_dir_that_is_not_a_run(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "README.md").write_text("my project")
    before = tree(tmp_path)
    r = runner.invoke(app, ["train", "sft", str(ROOT / "experiments" / "sft_tiny_cpu.yaml"),
                            "--set", f"output_dir={mine}"])
    assert r.exit_code == 2 and "is not a toolkit run folder" in r.output
    assert tree(tmp_path) == before


# -- one rule set-up everywhere --------------------------------------------------------------
def test_the_safety_reward_judges_by_the_dataset_rules(dataset):
    from toolkit.rewards import compile_rewards

    rules = read_manifest(dataset).rules
    reward = compile_rewards(ROOT / "rulespecs" / "rewards.yaml", rules=rules)
    assert reward.context.engine.parameters["decision_interval_s"] == 5.0 and reward.context.engine.seed == 3
    wider = rules.with_parameters(safe_distance_m=900)
    assert compile_rewards(ROOT / "rulespecs" / "rewards.yaml", rules=wider).context.engine.parameters[
        "safe_distance_m"] == 900


def test_closed_loop_rule_agents_keep_the_dataset_parameters_and_seed(dataset):
    from toolkit.evaluate.closed_loop import rest_setup

    rest = rest_setup(RULES, read_manifest(dataset))
    assert rest.parameters == {"decision_interval_s": 5.0} and rest.seed == 3 and rest.path == RULES
    assert rest_setup(RULES, None) == RuleSetup(path=RULES)


def test_offline_rule_row_uses_the_dataset_rules(dataset):
    from toolkit.evaluate.models import resolve_model
    from toolkit.evaluate.offline import evaluate_offline

    result = evaluate_offline([resolve_model("rules")], dataset, split="test")
    assert result.rows[0]["metrics"]["accuracy"] == pytest.approx(1.0)


# -- the executor -------------------------------------------------------------------------------
def _sometimes(task: int) -> dict:
    if task == 1:
        raise ValueError("always")
    return {"value": task * 2}


def test_the_executor_turns_exceptions_into_retried_error_records():
    from toolkit.sim.executor import run_all

    seen = []
    records = run_all([0, 1, 2], _sometimes, workers=1, retries=2, progress=seen.append)
    assert [r.get("value") for r in records] == [0, None, 4]
    assert records[1]["attempts"] == 3 and records[1]["error"] == "ValueError: always"
    assert records[1]["first_error"] == "ValueError: always" and len(seen) == 3


def test_one_episode_seed_for_both_uses():
    import numpy as np

    from toolkit.sim.executor import CLOSED_LOOP_STREAM, episode_seed

    # the seeds the two former functions gave: datasets and closed-loop episodes keep their traffic
    assert episode_seed(0, 4) == int(np.random.SeedSequence([0, 4]).generate_state(1)[0])
    assert episode_seed(0, 4, CLOSED_LOOP_STREAM) == int(np.random.SeedSequence([0, 4, 0x5EED]).generate_state(1)[0])
    assert episode_seed(0, 4) != episode_seed(0, 4, CLOSED_LOOP_STREAM)


# -- packaging ----------------------------------------------------------------------------------
def test_the_shipped_files_are_found_through_the_package():
    from importlib import resources

    from toolkit.shipped import root, shipped

    assert shipped("experiments", "datasets", "default.yaml").is_file()
    assert shipped("rulespecs", "deconfliction.yaml").read_bytes() == RULES.read_bytes()
    assert root() == ROOT   # a checkout: its own files, the ones being edited
    assert (Path(str(resources.files("toolkit.shipped"))) / "__init__.py").is_file()


def test_pyproject_names_every_package():
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "toolkit").rglob("__init__.py")}
    listed = set(config["packages"])
    assert found <= listed, f"add {sorted(found - listed)} to pyproject.toml's packages"
    assert set(config["package-dir"]) == listed - found


def test_a_non_editable_install_carries_the_shipped_files(tmp_path):
    """`pip install . --target` (no build isolation: nothing downloaded) holds every shipped YAML
    and Jinja file, and from another folder the package finds its copies, the default spec too."""
    src = tmp_path / "src"
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        if (ROOT / f).is_file() and not f.startswith("tests/"):
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, src / f)
    target = tmp_path / "site"
    t0 = time.time()
    subprocess.run([sys.executable, "-m", "pip", "install", str(src), "--target", str(target), "--no-deps",
                    "--no-build-isolation", "--no-index", "-q"], check=True, capture_output=True, timeout=300)
    assert time.time() - t0 < 300
    shipped = target / "toolkit" / "shipped"
    for folder in ("rulespecs", "templates", "experiments"):
        want = sorted(str(p.relative_to(ROOT / folder)) for p in (ROOT / folder).rglob("*")
                      if p.suffix in (".yaml", ".j2"))
        have = sorted(str(p.relative_to(shipped / folder)) for p in (shipped / folder).rglob("*")
                      if p.suffix in (".yaml", ".j2"))
        assert have == want and want
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = ("from toolkit.shipped import root\nfrom toolkit.cli.dataset import DEFAULT_SPEC\n"
             "from toolkit.spec.dataset import load_dataset_spec\n"
             "print(root()); print(load_dataset_spec(DEFAULT_SPEC).templates)")
    r = subprocess.run([sys.executable, "-c", probe], cwd=elsewhere, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(target)}, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(shipped), str(shipped / "templates")]
    assert list(elsewhere.iterdir()) == []


_STATE: dict[str, int] = {}


def _init(offset: int) -> None:
    _STATE["offset"] = offset


def _offset_worker(task: int) -> dict:
    if task == 1:
        raise ValueError("always")
    return {"value": task + _STATE["offset"], "pid": os.getpid()}


def test_the_executor_on_ray_runs_init_and_retries():
    ray = pytest.importorskip("ray")
    from toolkit.sim.executor import run_all

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        records = run_all([0, 1, 2], _offset_worker, workers=1, retries=1, init=_init, initargs=(100,),
                          executor="ray")
    finally:
        ray.shutdown()
    assert [r.get("value") for r in records] == [100, None, 102]
    assert records[1]["attempts"] == 2 and records[1]["error"] == "ValueError: always"
    assert records[0]["pid"] != os.getpid()
