"""An evaluation spec (experiments/eval_*.yaml): which models, which data, which scenarios.

    name: eval_tiny_cpu
    models:                       # rows of Table 2 / column groups of Table 3, in order
      - {label: Base, model: ../runs/sft_tiny_cpu/base_model}
      - {label: SFT, model: sft_tiny_cpu.yaml}         # an experiment: its trained run
      - rules                                          # the rule engine (sanity row / reference)
    dataset: ../out/default       # offline: the split to score; closed loop: prompt setup of bases
    split: test
    decoder: score                # score (constrained) | generate (the paper's, 10 new tokens)
    scenarios: [A, B, C]          # declared names (experiments/scenarios) or scenario files
    episodes: 10
    llm_agents: 10
    output_dir: ../runs/eval_tiny_cpu

Paths are relative to the spec file; `toolkit evaluate offline|closed-loop SPEC` runs it and any
command-line option overrides the spec's value.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from toolkit.spec.source import OverrideMap, Source, SpecError, read_yaml, set_overrides, validate

MAX_EPISODES = 10_000
MAX_AGENTS = 1_000
MAX_SAMPLES = 10_000_000


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ModelEntry(_Strict):
    model: str = Field(description="rules | experiment yaml | run folder | adapter folder | model folder | hub id "
                                   "| BASE+ADAPTER")
    label: str | None = Field(None, description="the row's name (default: SFT/GRPO for runs, Base for bases)")


class EvaluationSpec(_Strict):
    name: str
    description: str = ""
    models: list[str | ModelEntry] = Field(min_length=1)
    dataset: str | None = None
    split: str = "test"
    decoder: Literal["score", "generate"] = "score"
    limit: int | None = Field(None, gt=0, le=MAX_SAMPLES,
                              description="offline: a seeded stratified sample of N rows of the split (a deduplicated row weighs its count)")
    batch_size: int = Field(32, gt=0, le=4096)
    scenarios: list[str] = Field(default_factory=lambda: ["A", "B", "C"], min_length=1)
    scenario_overrides: OverrideMap = Field(default_factory=dict, description="--set keys of the scenario, "
                                                                             "e.g. {traffic.per_route: 3}")
    episodes: int = Field(10, ge=1, le=MAX_EPISODES)
    llm_agents: Annotated[int, Field(ge=1, le=MAX_AGENTS)] | Literal["all"] = Field(
        10, description="Section 6: 10 LLM agents per episode, the rest rule-based; all: every agent flies the "
                        "model (fleet A/B)")
    rules: str | None = Field(None, description="rule spec of the rule-based agents (default: the shipped one)")
    seed: int = Field(0, ge=0, lt=2**63)
    workers: int = Field(0, ge=0, le=1024, description="episode processes; 0 = one per core")
    threads: int | None = Field(None, gt=0, le=1024, description="torch threads per process")
    snapshots: bool = True
    output_dir: str


class LoadedEvaluation:
    def __init__(self, spec: EvaluationSpec, source: Source):
        self.spec, self.source, self.file = spec, source, Path(source.file)
        self.base = self.file.parent

    def path(self, p: str | os.PathLike | None) -> Path | None:
        if p is None:
            return None
        p = Path(os.path.expanduser(str(p)))
        return p if p.is_absolute() else (self.base / p).resolve()

    def model_items(self) -> list[str]:
        out = []
        for m in self.spec.models:
            if isinstance(m, str):
                out.append(m)
            else:
                out.append(f"{m.label}={m.model}" if m.label else m.model)
        return out

    def error(self, loc, message: str):
        return self.source.error(tuple(loc), message)


def is_evaluation_spec(path: str | os.PathLike) -> bool:
    """A YAML file with a top-level `models` list (experiments and rule specs have none)."""
    p = Path(path)
    if not p.is_file() or p.suffix not in (".yaml", ".yml"):
        return False
    try:
        data = read_yaml(p).data
    except SpecError:
        return False
    return isinstance(data, dict) and isinstance(data.get("models"), list)


def load_evaluation(path: str | os.PathLike, overrides: dict[str, Any] | None = None) -> LoadedEvaluation:
    source = read_yaml(path)
    set_overrides(source, overrides, EvaluationSpec)
    return LoadedEvaluation(validate(EvaluationSpec, source), source)


__all__ = ["EvaluationSpec", "LoadedEvaluation", "ModelEntry", "is_evaluation_spec", "load_evaluation"]
