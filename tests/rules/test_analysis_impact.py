"""`rules impact OLD NEW --dataset DIR`: label changes over a dataset's stored observations."""

import json
import random
import shutil

import pytest
import yaml
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.rules import load_engine

pytest.importorskip("datasets")
runner = CliRunner()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, root=None):
    """A small dataset written by the toolkit's own publisher from perturbed example observations
    of the shipped spec (no simulation needed)."""
    from pathlib import Path

    from toolkit.dataset.assemble import Inputs, label_and_render, publish
    from toolkit.prompts import load_renderer
    from toolkit.spec.manifest import RuleSetup

    root = Path(__file__).resolve().parents[2]
    spec = root / "rulespecs" / "deconfliction.yaml"
    engine = load_engine(spec)
    rng = random.Random(0)
    raw = []
    for n in range(200):
        obs = json.loads(rng.choice(engine.compiled.examples)[1].model_dump_json())
        obs["ownship"]["dist_to_next_wpt_m"] = rng.uniform(0, 1000)
        for i in obs["intruders"]:
            i["distance_m"] = rng.uniform(100, 450)
        obs["intruders"].sort(key=lambda i: i["distance_m"])
        raw.append({"episode": n % 4, "step": n, "time_s": float(n), "agent_id": f"A{n}", "observation": obs})
    renderer = load_renderer(root / "rulespecs" / "descriptors.yaml", root / "templates", engine.parameters)
    out = tmp_path_factory.mktemp("ds") / "d"
    out.mkdir()
    by_split = {"train": label_and_render(raw[:150], engine, renderer), "test": label_and_render(raw[150:], engine, renderer)}
    publish(out, by_split, {"name": "t", "command": "test", "seed": 0, "episodes": 4,
                            "episode_splits": {str(e): "train" for e in range(4)}, "simulation": {}, "spec": {},
                            "rule_parameters": engine.parameters, "descriptor_overrides": {}, "files": {}},
            Inputs(RuleSetup(path=spec), root / "rulespecs" / "descriptors.yaml", renderer), parquet=False)
    return out, spec, by_split


def test_impact_counts_equal_a_direct_relabel(dataset, tmp_path):
    out, spec, by_split = dataset
    doc = yaml.safe_load(spec.read_text())
    doc["parameters"]["safe_distance_m"]["value"] = 300
    new = tmp_path / "new.yaml"
    new.write_text(yaml.safe_dump(doc, sort_keys=False))
    r = runner.invoke(app, ["rules", "impact", str(spec), str(new), "--dataset", str(out), "--format", "json"])
    assert r.exit_code == 0, r.output
    report = json.loads(r.output)
    engine = load_engine(new)
    from toolkit.spec.observation import Observation
    rows = [row for split in by_split.values() for row in split]
    relabelled = engine.decide_batch([Observation.model_validate_json(row["observation"]) for row in rows])
    moved = sum(row["action"] != d.action for row, d in zip(rows, relabelled))
    assert report["rows"] == len(rows) and report["changed"] == moved > 0
    assert sum(n for v in report["confusion"].values() for n in v.values()) == len(rows)
    assert sum(x["rows"] for x in report["rules"]) == moved
    assert set(report["ceiling"]) == {"train", "test"}
    same = runner.invoke(app, ["rules", "impact", str(spec), str(spec), "--dataset", str(out)])
    assert same.exit_code == 0 and same.output.startswith("0 of 200 labels change")


def test_impact_refuses_a_dataset_with_a_bad_observation(dataset, tmp_path):
    from datasets import load_from_disk

    out, spec, _ = dataset
    r = runner.invoke(app, ["rules", "impact", str(spec), str(spec), "--dataset", str(tmp_path)])
    assert r.exit_code == 2 and "not a toolkit dataset" in r.output
    dd = load_from_disk(str(out))
    broken = dd["test"].map(lambda row, k: {"observation": row["observation"].replace('"speed_mps":', '"speed_mps":"x",'
                                                                                       '"_":', 1) if k == 3 else
                                           row["observation"]}, with_indices=True)
    bad = tmp_path / "bad"
    type(dd)({"train": dd["train"], "test": broken}).save_to_disk(str(bad))
    (bad / "manifest.json").write_text((out / "manifest.json").read_text())
    shutil.copytree(out / "inputs", bad / "inputs")   # the manifest names the dataset's own input copies
    r = runner.invoke(app, ["rules", "impact", str(spec), str(spec), "--dataset", str(bad)])
    assert r.exit_code == 2 and "row 3 of split 'test'" in r.output, r.output
