"""The one contract between stages: a dataset's `manifest.json`, and the rule set-up in it.

`build-dataset` and `relabel` write a `DatasetManifest`; `train` copies it into its run;
`evaluate` and `relabel` read it back. A dataset carries copies of the files its labels and
prompts came from (`inputs/`: the rule spec, the descriptors, the templates), and the
manifest names them relative to its own folder, so a dataset is self-contained and a
manifest can only point at files inside the folder it sits in: one whose paths lead
elsewhere (`/tmp/evil/templates`, `../../x`, a symlink out) is refused, like a spec's.

`RuleSetup` is what every place that loads the rule engine for a dataset gets: the rule
spec file, the parameter overrides applied on top of it and the engine's seed (the seed
of `coin`). Labels, the GRPO safety reward, the offline rule row and the closed-loop rule
agents all load the engine from the same set-up, so they judge by the same rules.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from toolkit.files import is_inside, write_json
from toolkit.spec.source import SpecError, dotted

MANIFEST = "manifest.json"
RUN_MANIFEST = "dataset_manifest.json"   # a training run's copy of its dataset's manifest
INPUTS = "inputs"
FORMAT = 1
MAX_BYTES = 16 * 2**20   # a manifest is a few kB; anything near this is not one

Finite = Annotated[float, Field(allow_inf_nan=False)]
Split = Literal["train", "validation", "test"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RuleSetup(_Strict):
    """The rules as a dataset used them: spec file, parameter overrides (finite), engine seed."""

    path: Path
    parameters: dict[str, Finite] = Field(default_factory=dict)
    seed: int = 0

    def with_parameters(self, **parameters: float) -> "RuleSetup":
        return self.model_copy(update={"parameters": {**self.parameters, **parameters}})


class Hashes(_Strict):
    content: str = Field(description="sha256 of every row, all splits")
    files: dict[str, str] = Field(description="sha256 of every input file (and the scenario digest)")


class SplitCoverage(_Strict):
    """One split's coverage of the feasible decision cells and rules (toolkit.dataset.coverage)."""

    cells: int = Field(ge=0, description="feasible cells with at least one row, synthetic rows included")
    rules: int = Field(ge=0, description="feasible rules with at least one row")
    synthetic_rows: int = Field(ge=0)
    cells_recorded: int = Field(ge=0, description="feasible cells reached by recorded (not synthetic) rows")
    rules_below_min: dict[str, int] = Field(description="feasible rules with fewer than min_rule_samples rows")
    unreached_cells: list[str] = Field(default_factory=list, max_length=100_000,
                                       description="ids of the feasible cells no row reaches (augmentation included)")


class Coverage(_Strict):
    """Coverage against the static analysis (`toolkit rules table`), written by build-dataset."""

    feasible_cells: int = Field(ge=0)
    feasible_rules: int = Field(ge=0)
    min_rule_samples: int = Field(ge=0)
    splits: dict[Split, SplitCoverage]


class DatasetManifest(_Strict):
    """What a dataset folder holds and how it was made."""

    format: Literal[1] = FORMAT
    name: str
    command: str = Field(description="the command that wrote it")
    seed: int
    episodes: int = Field(ge=0)
    episode_splits: dict[str, Split]
    simulation: dict[str, Any] = Field(description="what the shards depend on (the build's lock)")
    spec: dict[str, Any] = Field(description="the dataset spec as used; its absolute paths are provenance only")
    rules: RuleSetup = Field(description="path relative to the manifest's folder")
    rule_parameters: dict[str, Finite] = Field(description="every parameter's value, overrides applied")
    descriptors: str = Field(description="relative to the manifest's folder")
    descriptor_overrides: dict[str, Any] = Field(default_factory=dict)
    templates: str = Field(description="relative to the manifest's folder")
    actions: list[dict[str, Any]] = Field(default_factory=list,
                                          description="the rule spec's declared actions, in prompt order")
    counts: dict[Split, int]
    statistics: dict[str, Any]
    determinability: dict[str, Any]
    prompt_check: dict[str, Any] | None = Field(None, description="the verdict of `toolkit prompts check`")
    hashes: Hashes
    versions: dict[str, str | None]
    relabelled_from: str | None = Field(None, description="content hash of the dataset it was relabelled from")
    coverage: Coverage | None = Field(None, description="build-dataset's coverage section; none after a relabel")


class LoadedManifest:
    """A validated manifest with its input paths resolved, each checked to lie inside its folder."""

    def __init__(self, manifest: DatasetManifest, file: Path):
        self.manifest, self.file, self.folder = manifest, file, file.parent
        self.rules = manifest.rules.model_copy(update={"path": self._inside("rules.path", manifest.rules.path)})
        self.descriptors = self._inside("descriptors", manifest.descriptors)
        self.templates = self._inside("templates", manifest.templates)

    def _inside(self, field: str, relative: str | os.PathLike) -> Path:
        path = self.folder / relative
        if Path(relative).is_absolute() or not is_inside(path, self.folder):
            raise SpecError(f"{str(relative)!r} lies outside the dataset folder {self.folder}; a manifest may "
                            f"only name its own copies (under {INPUTS}/)", self.file, None, field)
        if not path.exists():
            raise SpecError(f"{str(relative)!r} does not exist in {self.folder}", self.file, None, field)
        return path.resolve()


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number")


def read_manifest(source: str | os.PathLike) -> LoadedManifest:
    """The manifest of a dataset folder (or a manifest file), validated; a one-line SpecError otherwise."""
    source = Path(source)
    file = source / MANIFEST if source.is_dir() else source
    if not file.is_file():
        raise SpecError(f"no {MANIFEST}: not a toolkit dataset (build one with `toolkit build-dataset`)",
                        source)
    if file.stat().st_size > MAX_BYTES:
        raise SpecError(f"larger than {MAX_BYTES // 2**20} MiB: not a dataset manifest", file)
    try:
        data = json.loads(file.read_bytes().decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise SpecError(f"not valid JSON ({str(exc).splitlines()[0][:200]})", file) from None
    if not isinstance(data, dict):
        raise SpecError(f"expected a JSON object, got {type(data).__name__}", file)
    if data.get("format") != FORMAT:
        raise SpecError(f"format {data.get('format')!r} is not this toolkit's manifest format {FORMAT} "
                        "(written by another version?): rebuild the dataset", file, None, "format")
    try:
        manifest = DatasetManifest.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise SpecError(err["msg"], file, None, dotted(tuple(err["loc"]))) from None
    return LoadedManifest(manifest, file)


def write_manifest(folder: str | os.PathLike, manifest: DatasetManifest) -> Path:
    file = Path(folder) / MANIFEST
    data = manifest.model_dump(mode="json")
    _check_finite(data, file)
    write_json(file, data)
    return file


def _check_finite(value: Any, file: Path, loc: tuple = ()) -> None:
    """No NaN or infinity anywhere: JSON has no such numbers, and a reader would refuse them."""
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(f"non-finite number {value!r}", file, None, dotted(loc))
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, file, loc + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_finite(v, file, loc + (i,))




MAX_COUNT = 10**9   # samples one deduplicated row may stand for


def row_weights(rows, split: str, folder: str | os.PathLike) -> list[int] | None:
    """The `count` column of a dataset split (the samples each row of a `dedup: prompt` split
    stands for), checked: whole numbers in 1..MAX_COUNT; None when the split has no such column."""
    if "count" not in rows.column_names:
        return None
    counts = list(rows["count"])
    for i, c in enumerate(counts):
        if isinstance(c, bool) or not isinstance(c, numbers.Integral) or not 1 <= c <= MAX_COUNT:
            raise SpecError(f"expected a whole number of samples in 1..{MAX_COUNT:,}, got {c!r}", folder, None,
                            f"{split}[{i}].count")
    return [int(c) for c in counts]


def rule_setup(path: str | os.PathLike, parameters: dict[str, Any], seed: int) -> RuleSetup:
    """A RuleSetup from untrusted values (`--set`, a spec): a non-finite or non-numeric parameter
    is a one-line SpecError naming it."""
    for name, value in parameters.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SpecError(f"a rule parameter must be a finite number (got {value!r})", path, None, name)
    return RuleSetup(path=Path(path), parameters=parameters, seed=seed)


__all__ = ["Coverage", "DatasetManifest", "Hashes", "INPUTS", "LoadedManifest", "MANIFEST", "MAX_COUNT", "RUN_MANIFEST",
           "row_weights",
           "RuleSetup", "SplitCoverage", "read_manifest", "rule_setup", "write_manifest"]
