"""One small simulated dataset (3 episodes of the shipped default spec, natural mix) shared by the tests here."""

import shutil
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = ROOT / "experiments" / "datasets" / "default.yaml"


SAMPLING_FIELDS = ("dedup", "augment", "balance", "coverage")


def spec_file(folder: Path, **changes) -> Path:
    """The shipped default spec with absolute paths, 3 episodes, no declared sampling (the
    natural mix: what a test of sampling compares against) and the given fields."""
    data = yaml.safe_load(DEFAULT.read_text())
    for key in SAMPLING_FIELDS:
        data.pop(key, None)
    for key in ("scenario", "rules", "descriptors", "templates"):
        data[key] = str((DEFAULT.parent / data[key]).resolve())
    data.update(episodes=3, **changes)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "spec.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def reuse_shards(plain: Path, out: Path) -> Path:
    """A new output folder holding the simulation of `plain`: a build there only assembles."""
    out.mkdir(parents=True)
    shutil.copytree(plain / "shards", out / "shards")
    shutil.copy(plain / "simulation.lock.json", out)
    return out


@pytest.fixture(scope="session")
def plain(tmp_path_factory) -> Path:
    from toolkit.dataset.build import build

    tmp = tmp_path_factory.mktemp("learning")
    out = tmp / "plain"
    build(spec_file(tmp / "spec"), out=out, workers=1, progress=False)
    return out
