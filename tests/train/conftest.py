"""A small stand-in for `toolkit build-dataset` output, until the real builder lands.

`make_dataset(DIR, ...)` writes a DatasetDict (train/validation/test) with the dataset
contract's columns: random observations near the rule spec's example defaults, labelled by the
real rule engine, rendered into short prompts whose qualitative words determine the action (the
numbers around them are noise), plus manifest.json with a `determinability` section and a
README.md card. Tests take the dataset from the `dataset_dir` fixture, so switching them to a
real built dataset is a one-line change there.
"""

from __future__ import annotations

import random
from collections import Counter, defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RULES = ROOT / "rulespecs" / "deconfliction.yaml"

SYSTEM = ("You are a tactical deconfliction assistant for small drones in shared low-altitude airspace. "
          "Keep safe separation from every intruder, respect right of way at merging points and "
          "intersections, and avoid needless speed changes. Answer with one action: Accelerate, Hold "
          "or Decelerate, in the form 'The recommended action is: <action>.'")


def _band(x: float, edges: list[float], labels: list[str]) -> str:
    return next((lab for e, lab in zip(edges, labels) if x <= e), labels[-1])


def _observation(rng: random.Random, defaults: dict) -> dict:
    own = dict(defaults["ownship"])
    own.update(speed_mps=round(rng.uniform(5, 44), 2), dist_to_next_wpt_m=round(rng.uniform(30, 3000), 1),
               heading_deg=round(rng.uniform(0, 360), 1), lat=round(33.1 + rng.random() * 0.1, 5))
    intruders = []
    for k in range(rng.choice([0, 1, 1, 2, 2])):
        i = dict(defaults["intruder"])
        i.update(id=f"B{k:02d}", distance_m=round(rng.uniform(40, 1000), 1), ahead=rng.random() < 0.6,
                 same_route=rng.random() < 0.5, speed_mps=round(rng.uniform(10, 40), 2),
                 time_to_collision_s=round(rng.uniform(5, 200), 1))
        intruders.append(i)
    intruders.sort(key=lambda i: i["distance_m"])
    return {"ownship": own, "intruders": intruders}


def _user_prompt(o: dict, words: bool) -> str:
    own = o["ownship"]
    near = "near" if own["dist_to_next_wpt_m"] <= 400 else "far from"
    speed = "below" if own["speed_mps"] < own["desired_speed_mps"] else "at or above"
    limit = ("close to its maximum speed" if own["speed_mps"] + own["accel_mps2"] * 5 > own["max_speed_mps"]
             else "close to its minimum speed" if own["speed_mps"] - own["accel_mps2"] * 5 < own["min_speed_mps"]
             else "well within its speed limits")
    lines = [f"Ownship {own['id']} ({own['type']}, configuration {own['config']}) flies at "
             f"{own['speed_mps']:.1f} m/s heading {own['heading_deg']:.0f} degrees at {own['alt_m']:.0f} m.",
             f"It is {near} its next waypoint {own['next_wpt_id']} ({own['next_wpt_type']}), "
             f"{own['dist_to_next_wpt_m']:.0f} m away.",
             f"Its speed is {speed} its desired speed and it is {limit}."]
    if not o["intruders"]:
        lines.append("No intruder is within sensing range.")
    for n, i in enumerate(o["intruders"], 1):
        dist = _band(i["distance_m"], [150, 400], ["critical", "unsafe", "safe"])
        rel = "faster than" if i["speed_mps"] < own["speed_mps"] else "slower than"
        lines.append(f"Intruder {n} ({i['type']}) is {i['distance_m']:.0f} m away, a {dist} distance, "
                     f"{'ahead of' if i['ahead'] else 'behind'} the ownship on "
                     f"{'the same route' if i['same_route'] else 'a merging route'}; the ownship is {rel} it. "
                     f"Time to collision {i['time_to_collision_s']:.0f} s.")
    if words:
        lines.append("Weigh the separation to each intruder, the right of way at the next waypoint, the "
                     "speed limits of the ownship and the desired speed before choosing one action.")
    lines.append("What is the recommended action?")
    return " ".join(lines)


def make_dataset(path: Path, n_train: int = 200, n_val: int = 60, n_test: int = 40, seed: int = 0,
                 words: bool = True) -> Path:
    """Write the stand-in dataset to `path` (DatasetDict + manifest.json + README.md)."""
    import datasets
    import yaml

    from toolkit.rules import load_engine
    from toolkit.spec.observation import Observation

    engine = load_engine(RULES)
    defaults = yaml.safe_load(RULES.read_text())["examples"]["defaults"]
    rng = random.Random(seed)
    splits, det = {}, {}
    for split, n in (("train", n_train), ("validation", n_val), ("test", n_test)):
        rows = []
        for k in range(n):
            o = _observation(rng, defaults)
            obs = Observation.model_validate(o)
            d = engine.decide(obs)
            target = f"The recommended action is: {d.action.capitalize()}."
            prompt = [{"role": "system", "content": SYSTEM}, {"role": "user", "content": _user_prompt(o, words)}]
            completion = [{"role": "assistant", "content": target}]
            rows.append({"episode": k // 10 + (0 if split == "train" else 10_000 * (1 + (split == "test"))),
                         "step": k % 10, "time_s": 5.0 * (k % 10), "agent_id": o["ownship"]["id"],
                         "observation": obs.model_dump_json(), "action": d.action, "rule_id": d.rule_id,
                         "selected_action": d.selected, "override_id": d.override_id, "prompt": prompt,
                         "completion": completion, "messages": prompt + completion, "target": target})
        splits[split] = datasets.Dataset.from_list(rows)
        groups: dict[str, Counter] = defaultdict(Counter)
        for r in rows:
            groups[r["prompt"][1]["content"]][r["action"]] += 1
        best = sum(c.most_common(1)[0][1] for c in groups.values())
        det[split] = {"ceiling": best / max(1, len(rows)), "samples": len(rows), "distinct_prompts": len(groups)}
    dd = datasets.DatasetDict(splits)
    dd.save_to_disk(str(path))
    _write_manifest(path, engine, seed, {s: len(d) for s, d in splits.items()}, det)
    (path / "README.md").write_text("---\n" + yaml.safe_dump({"determinability": det}) + "---\n# stand-in dataset\n")
    return path


def _write_manifest(path: Path, engine, seed: int, counts: dict, det: dict) -> None:
    """A DatasetManifest as build-dataset writes one, with copies of the shipped inputs."""
    import shutil

    from toolkit.spec.manifest import DatasetManifest, RuleSetup, write_manifest

    shutil.copytree(ROOT / "templates", path / "inputs" / "templates")
    shutil.copyfile(RULES, path / "inputs" / "rules.yaml")
    shutil.copyfile(ROOT / "rulespecs" / "descriptors.yaml", path / "inputs" / "descriptors.yaml")
    write_manifest(path, DatasetManifest(
        name="stand-in", command="tests/train/conftest.py", seed=seed, episodes=0, episode_splits={},
        simulation={}, spec={}, rules=RuleSetup(path=Path("inputs/rules.yaml"), seed=seed),
        rule_parameters=engine.parameters, descriptors="inputs/descriptors.yaml", templates="inputs/templates",
        counts=counts, statistics={}, determinability=det, hashes={"content": "stand-in", "files": {}},
        versions={}))


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory) -> Path:
    """The small dataset every training test uses (swap in a real built dataset here)."""
    return make_dataset(tmp_path_factory.mktemp("data") / "ds", n_train=160, n_val=48, n_test=16, words=False)
