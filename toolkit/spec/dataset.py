"""A dataset spec (experiments/datasets/*.yaml): what to simulate, how to label and render it.

Paths are relative to the spec file. `--set key=value` overrides any field (the grammar of
toolkit.spec.source); the two mappings `rule_parameters` and `descriptor_overrides` also take
new keys, so `--set rule_parameters.safe_distance_m=500` (what `--param safe_distance_m=500`
means) or `--set descriptor_overrides.intruder_distance.edges[1]=300` need no file edit.

Bounds: at most MAX_EPISODES episodes and MAX_WORKERS workers, declared row counts at most MAX_ROWS; rule parameters are finite
numbers within +-1e9 (the rule spec checks the names).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from toolkit.spec.source import OverrideMap, Source, read_yaml, set_overrides, validate

MAX_EPISODES = 100_000  # the paper's dataset is 40 episodes; each is a BlueSky run
MAX_WORKERS = 1024
PARAMETER_BOUND = 1e9


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Splits(_Strict):
    """Fractions of episodes per split; whole episodes go to one split, so none leaks."""

    train: float = Field(0.8, ge=0, le=1)
    validation: float = Field(0.1, ge=0, le=1)
    test: float = Field(0.1, ge=0, le=1)

    @model_validator(mode="after")
    def _sum(self):
        if abs(self.train + self.validation + self.test - 1) > 1e-9:
            raise ValueError("split fractions must add up to 1")
        return self


class Record(_Strict):
    configs: list[Literal["X", "Y"]] = Field(default_factory=lambda: ["X", "Y"],
                                             description="record ownships of these configurations")
    every: int = Field(1, ge=1, le=1_000_000, description="record every n-th decision step (1..1e6)")


class Output(_Strict):
    dir: str = Field(description="output folder, relative to the working directory")
    parquet: bool = True


SPLIT_NAMES = Literal["train", "validation", "test"]
MAX_ROWS = 10_000_000  # bound on any declared row count


class Balance(_Strict):
    """Per split, cap every group's share (seeded down-sampling) and lift small groups to a
    minimum count (seeded oversampling with replacement); the cap wins where both apply."""

    by: Literal["action", "rule_id", "cell"]
    max_share: float = Field(1.0, gt=0, le=1,
                             description="largest fraction of a split's rows one group may hold")
    min_count: int = Field(0, ge=0, le=MAX_ROWS, description="rows a group is oversampled up to")
    splits: list[SPLIT_NAMES] = Field(default_factory=lambda: ["train"],
                                      description="splits balanced; an evaluation split keeps its natural mix")


class Augment(_Strict):
    """Synthetic rows for feasible cells a split's recorded rows never reach: recorded
    observations perturbed (seeded) towards the cell's witness until the engine places them in it."""

    cover: Literal["cells"]
    per_cell: int = Field(ge=1, le=10_000, description="synthetic rows per unreached cell")
    splits: list[SPLIT_NAMES] = Field(default_factory=lambda: ["train"],
                                      description="splits augmented; test only when listed here")


class Coverage(_Strict):
    min_rule_samples: int = Field(0, ge=0, le=MAX_ROWS, description="rules with fewer rows are listed in the card")


class DatasetSpec(_Strict):
    name: str = Field(min_length=1, max_length=200, pattern=r"^[^\r\n]+$",
                      description="one line: the dataset card's title")
    description: str = ""
    scenario: str
    episodes: int = Field(ge=1, le=MAX_EPISODES, description=f"1..{MAX_EPISODES}")
    seed: int = Field(0, ge=0, lt=2**63, description="0..2**63-1")
    rules: str
    rule_parameters: dict[str, Annotated[float, Field(ge=-PARAMETER_BOUND, le=PARAMETER_BOUND)]] = Field(
        default_factory=dict, description="rule parameter overrides: finite, within +-1e9")
    descriptors: str
    descriptor_overrides: OverrideMap = Field(default_factory=dict,
                                              description="--set keys of the descriptor file")
    templates: str
    decision_interval_s: float | None = Field(None, ge=0.05, le=3600,
                                              description="None: the scenario's; else 0.05..3600 s")
    record: Record = Field(default_factory=Record)
    splits: Splits = Field(default_factory=Splits)
    output: Output
    workers: int = Field(0, ge=0, le=MAX_WORKERS, description="simulation processes; 0 = one per core")
    dedup: Literal["prompt"] | None = Field(None, description="prompt: one row per distinct prompt, label and "
                                                              "decision cell, with a `count` column")
    balance: Balance | None = None
    augment: Augment | None = None
    coverage: Coverage = Field(default_factory=Coverage)


class LoadedDatasetSpec:
    """A validated dataset spec with its paths resolved against the spec's folder."""

    def __init__(self, spec: DatasetSpec, source: Source):
        self.spec, self.source, self.file = spec, source, Path(source.file)
        base = self.file.parent
        for name in ("scenario", "rules", "descriptors", "templates"):
            path = (base / getattr(spec, name)).resolve()
            if not path.exists():
                raise source.error((name,), f"{getattr(spec, name)!r} not found (looked in {base})")
            setattr(self, name, path)

    def resolved(self) -> dict[str, Any]:
        """The spec as used, with absolute paths: what the manifest records."""
        d = self.spec.model_dump()
        for name in ("scenario", "rules", "descriptors", "templates"):
            d[name] = str(getattr(self, name))
        return d


def load_dataset_spec(path: str | os.PathLike, overrides: dict[str, Any] | None = None) -> LoadedDatasetSpec:
    source = read_yaml(path)
    set_overrides(source, overrides, DatasetSpec)
    return LoadedDatasetSpec(validate(DatasetSpec, source), source)
