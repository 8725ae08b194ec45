"""What `toolkit evaluate` may be asked to evaluate, resolved and checked before anything runs.

One command-line item names one model (one row of Table 2, one column group of Table 3):

    rules                             the rule engine itself (the sanity row)
    experiments/sft_tiny_cpu.yaml     a trained experiment: its run's adapter on its base model
    runs/sft_tiny_cpu                 a run folder (run.json + adapter/), the same thing
    runs/sft_tiny_cpu/adapter         a LoRA adapter folder: on the base its adapter_config.json names
    runs/sft_tiny_cpu/base_model      a model folder (config.json): the base model alone
    Qwen/Qwen2.5-Math-7B              a hub id (must be loadable: cached, or a hub within reach)
    BASE+ADAPTER                      an adapter on an explicitly given base (checked to match)
    LABEL=ANY_OF_THE_ABOVE            the row's label (default: SFT/GRPO for runs, Base for bases)

Prompts must be rendered exactly as in training, so each model carries the dataset manifest it
was trained on (a run's dataset_manifest.json); a base model has none and uses the evaluated
dataset's (offline) or the shipped defaults (closed loop, unless --dataset is given).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit.files import is_inside
from toolkit.shipped import root as shipped_root
from toolkit.spec.manifest import RUN_MANIFEST, LoadedManifest, RuleSetup, read_manifest

ROOT = shipped_root()
DEFAULT_RULES = ROOT / "rulespecs" / "deconfliction.yaml"
DEFAULT_DESCRIPTORS = ROOT / "rulespecs" / "descriptors.yaml"
DEFAULT_TEMPLATES = ROOT / "templates"
DEFAULT_REWARDS = ROOT / "rulespecs" / "rewards.yaml"
HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")


class EvaluationError(ValueError):
    """Bad input to an evaluation, found before anything runs (one `error:` line in the CLI)."""


class ModelError(EvaluationError):
    """A model item that cannot be evaluated."""


@dataclass
class ModelRef:
    """One model to evaluate, everything resolved: no weights loaded yet."""

    label: str
    kind: str                          # "rules" | "llm"
    item: str                          # as given on the command line / in the spec
    base: str | None = None            # from_pretrained argument of the base model
    adapter: Path | None = None        # LoRA adapter folder
    manifest: LoadedManifest | None = None   # dataset manifest the model was trained on
    rules: Path | None = None          # rule spec (kind rules); None: the dataset's own rules
    rewards: Path = DEFAULT_REWARDS    # reward spec whose parser reads generations
    notes: list[str] = field(default_factory=list)
    base_key_matches: bool = False     # a run's own tiny base, the very build it trained (run.json base_key)

    def describe(self) -> str:
        if self.kind == "rules":
            return f"{self.label}: rule engine {self.rules or '(the dataset rules)'}"
        return f"{self.label}: {self.base}" + (f" + LoRA {self.adapter}" if self.adapter else "")


def _read_json(path: Path) -> dict | None:
    """A JSON object from a run or model folder (hostile input: at most 1 MiB, an object), or None
    when the file is absent; anything else is a one-line ModelError naming the file."""
    if not path.is_file():
        return None
    try:
        if path.stat().st_size > 1 << 20:
            raise ValueError("larger than 1 MiB")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, OSError, RecursionError) as exc:
        raise ModelError(f"{path}: not a readable JSON file ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict):
        raise ModelError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def _looks_like_path(text: str) -> bool:
    if text.startswith((".", "/", "~")) or text.endswith((".yaml", ".yml")) or text.count("/") > 1:
        return True
    head = text.split("/", 1)[0]
    return "/" in text and Path(head).exists()   # runs/nope: `runs` is here, so it is a path


def _split_item(item: str) -> tuple[str | None, str, str | None]:
    label, sep, rest = item.partition("=")
    if not sep or "/" in label or not label:
        label, rest = None, item
    base, plus, adapter = rest.partition("+")
    return label, base, (adapter if plus else None)


def _experiment_run(path: Path) -> tuple[Path, str]:
    """A trained experiment's run folder and stage."""
    from toolkit.spec.experiment import load_experiment

    loaded = load_experiment(path)
    return loaded.output_dir, loaded.exp.stage


def _from_run(run: Path, ref: ModelRef, stage: str | None) -> None:
    info = _read_json(run / "run.json")
    if info is None:
        raise ModelError(f"{ref.item}: {run} holds no run.json: not a finished training run "
                         f"(train it first with `toolkit train ...`)")
    for key in ("adapter", "base_model"):
        if not isinstance(info.get(key, "adapter"), str) or not info.get(key, "adapter"):
            raise ModelError(f"{run / 'run.json'}: {key}: expected a non-empty string, got {info.get(key)!r}")
    adapter = run / info.get("adapter", "adapter")
    if not is_inside(adapter, run):
        raise ModelError(f"{run / 'run.json'}: adapter: {info['adapter']!r} lies outside the run folder")
    if not (adapter / "adapter_config.json").is_file():
        raise ModelError(f"{ref.item}: the run {run} has no saved adapter at {adapter} (training did not finish?)")
    base = info["base_model"]
    if not Path(base).is_absolute():   # a base built into the run is named relative to it, and stays in it
        if ".." in Path(base).parts or ((run / base).exists() and not is_inside(run / base, run)):
            raise ModelError(f"{run / 'run.json'}: base_model: {base!r} lies outside the run folder")
        if (run / base).is_dir():
            base = str(run / base)
            key = (_read_json(Path(base) / "tiny_build.json") or {}).get("key")
            ref.base_key_matches = key is not None and key == info.get("base_key")
    ref.base, ref.adapter = base, adapter
    ref.manifest = _run_manifest(run)
    rewards = _run_rewards(run)   # the run's rewards.yaml copy names its rule spec relatively: use the original
    if rewards is not None:
        ref.rewards = rewards
    ref.label = ref.label or (stage or info.get("stage") or run.name).upper()


def _run_rewards(run: Path) -> Path | None:
    f = run / "experiment.yaml"
    if not f.is_file():
        return None
    from toolkit.spec.source import SpecError, read_yaml
    try:
        data = read_yaml(f).data
    except SpecError:
        return None
    path = data.get("rewards") if isinstance(data, dict) else None
    return Path(path) if path and Path(path).is_file() else None


def _same_base(a: str, b: str) -> bool:
    """Is base `a` the same model as base `b`? The same string, folder, or identical local builds."""
    if a == b:
        return True
    pa, pb = Path(os.path.expanduser(a)), Path(os.path.expanduser(b))
    if pa.is_dir() and pb.is_dir():
        if pa.resolve() == pb.resolve():
            return True
        ca, cb = _read_json(pa / "config.json"), _read_json(pb / "config.json")
        ta, tb = _read_json(pa / "tiny_build.json"), _read_json(pb / "tiny_build.json")
        if ta and tb:   # tiny builds: same spec and training text -> same files
            return ta.get("key") == tb.get("key")
        wa, wb = pa / "model.safetensors", pb / "model.safetensors"
        if ca == cb and wa.is_file() and wb.is_file():
            from toolkit.files import sha256_file
            return sha256_file(wa) == sha256_file(wb)
        return False
    return False


def check_adapter_base(adapter: Path, base: str) -> None:
    cfg = _read_json(Path(adapter) / "adapter_config.json")
    if cfg is None:
        raise ModelError(f"{adapter} is not a LoRA adapter folder (no adapter_config.json)")
    trained_on = cfg.get("base_model_name_or_path")
    if trained_on and not _same_base(str(trained_on), str(base)):
        raise ModelError(f"the adapter {adapter} was trained on the base model {trained_on!r}, not on {base!r} "
                         f"(adapter_config.json base_model_name_or_path); give its own base")


def _check_base(ref: ModelRef) -> None:
    base = str(ref.base)
    p = Path(os.path.expanduser(base))
    if p.exists():
        if not (p / "config.json").is_file():
            raise ModelError(f"{ref.item}: {base} is not a model folder (no config.json)")
        ref.base = str(p.resolve())
        return
    if _looks_like_path(base) or not HUB_ID.match(base):
        raise ModelError(f"{ref.item}: model path {base} does not exist")
    try:   # a hub id: its config must be reachable (cache or hub) before anything runs
        from transformers import AutoConfig
        AutoConfig.from_pretrained(base)
    except Exception as exc:  # noqa: BLE001 - any failure means we cannot run it
        raise ModelError(f"{ref.item}: {base!r} is neither a local folder nor a loadable hub model "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]})") from None


def resolve_model(item: str, base_dir: Path | None = None) -> ModelRef:
    """One command-line / spec item -> ModelRef, with every path and the adapter's base checked."""
    label, first, adapter = _split_item(item.strip())
    ref = ModelRef(label=label or "", kind="llm", item=item)

    def path(text: str) -> Path:
        p = Path(os.path.expanduser(text))
        return p if p.is_absolute() or base_dir is None else (base_dir / p)

    if first in ("rules", "rule-engine") or (first.endswith((".yaml", ".yml")) and _is_rulespec(path(first))):
        if adapter:
            raise ModelError(f"{item}: the rule engine takes no adapter")
        ref.kind, ref.label = "rules", ref.label or "Rules"
        ref.rules = None if first in ("rules", "rule-engine") else path(first).resolve()
        return ref
    p = path(first)
    if first.endswith((".yaml", ".yml")):
        if not p.is_file():
            raise ModelError(f"{item}: experiment file {p} does not exist")
        run, stage = _experiment_run(p)
        if not run.is_dir():
            raise ModelError(f"{item}: the experiment's output_dir {run} does not exist: train it first "
                             f"(`toolkit train {stage} {first}`)")
        _from_run(run, ref, stage)
    elif p.is_dir() and (p / "run.json").is_file():
        _from_run(p, ref, None)
    elif p.is_dir() and (p / "adapter_config.json").is_file():
        cfg = _read_json(p / "adapter_config.json") or {}
        ref.adapter, ref.base = p, cfg.get("base_model_name_or_path")
        if not ref.base:
            raise ModelError(f"{item}: {p}/adapter_config.json names no base_model_name_or_path; give BASE+ADAPTER")
        ref.manifest = _run_manifest(p.parent)
        ref.label = ref.label or p.parent.name.upper()
    elif p.exists() or _looks_like_path(first):
        if not p.exists():
            raise ModelError(f"{item}: model path {first} does not exist")
        ref.base, ref.label = str(p), ref.label or "Base"
    else:
        ref.base, ref.label = first, ref.label or "Base"
    if adapter:   # BASE+ADAPTER: an explicit base for an adapter (or a run's adapter)
        if ref.adapter is not None:
            raise ModelError(f"{item}: {first} is already an adapter or a run; give BASE+ADAPTER")
        ap = path(adapter)
        if ap.is_dir() and (ap / "run.json").is_file():
            info = _read_json(ap / "run.json") or {}
            ap = ap / (info.get("adapter") or "adapter")
        if not (ap / "adapter_config.json").is_file():
            raise ModelError(f"{item}: adapter path {adapter} does not exist or holds no adapter_config.json")
        ref.adapter = ap
        ref.manifest = _run_manifest(ap.parent)
        ref.label = label or ap.parent.name.upper()
    _check_base(ref)
    if ref.adapter is not None:
        if not ref.base_key_matches:   # a run moved whole: its adapter names the base's old path
            check_adapter_base(ref.adapter, ref.base)
    return ref


def _is_rulespec(p: Path) -> bool:
    if not p.is_file():
        return False
    from toolkit.spec.source import SpecError, read_yaml
    try:
        data = read_yaml(p).data  # bounded: a hostile file is not a rule spec, and costs no memory
    except SpecError:
        return False
    return isinstance(data, dict) and "rules" in data and "stage" not in data and "models" not in data


def resolve_models(items: list[str], base_dir: Path | None = None) -> list[ModelRef]:
    if not items:
        raise ModelError("name at least one model (rules, an experiment, a run, an adapter or a model)")
    refs = [resolve_model(i, base_dir) for i in items]
    seen: dict[str, int] = {}
    for r in refs:   # labels name rows and files: make them unique
        seen[r.label] = seen.get(r.label, 0) + 1
        if seen[r.label] > 1:
            r.label = f"{r.label}-{seen[r.label]}"
    return refs


# -- the prompt side of a model: renderer, parser, rule parameters -----------------------
@dataclass
class PromptSetup:
    descriptors: Path
    templates: Path
    rule_parameters: dict[str, Any]     # every parameter's value (what the descriptors' edges read)
    descriptor_overrides: dict[str, Any]
    rules: RuleSetup                    # the rules that labelled the dataset
    source: str

    def renderer(self):
        from toolkit.prompts import load_renderer
        from toolkit.spec.rules import load_rulespec
        return load_renderer(descriptors=self.descriptors, templates=self.templates,
                             parameters=self.rule_parameters, overrides=self.descriptor_overrides or None,
                             actions=load_rulespec(self.rules.path).actions)

    def template_hashes(self) -> dict[str, str]:
        return self.renderer().hashes()


def prompt_setup(manifest: LoadedManifest | None) -> PromptSetup:
    """Descriptors, templates and rules as trained: from a dataset manifest (its own copies of
    the files, checked to lie inside its folder), or the shipped defaults."""
    if manifest is None:
        from toolkit.rules import load_rules
        rules = RuleSetup(path=DEFAULT_RULES)
        return PromptSetup(DEFAULT_DESCRIPTORS, DEFAULT_TEMPLATES, dict(load_rules(rules).parameters), {}, rules,
                           "shipped defaults (rulespecs/, templates/)")
    m = manifest.manifest
    return PromptSetup(manifest.descriptors, manifest.templates, dict(m.rule_parameters),
                       dict(m.descriptor_overrides), manifest.rules, str(manifest.file))


def _run_manifest(run: Path) -> LoadedManifest | None:
    """A training run's copy of its dataset's manifest (None for a folder without one)."""
    f = run / RUN_MANIFEST
    return read_manifest(f) if f.is_file() else None


__all__ = ["EvaluationError", "ModelError", "ModelRef", "PromptSetup", "check_adapter_base", "prompt_setup",
           "resolve_model", "resolve_models"]
