"""`toolkit relabel`: new labels and prompts from a dataset's stored raw observations.

The paper's point that prompts can change without re-running simulations: the stored
`observation` column is all a new rule spec, descriptor file or template set needs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from toolkit.dataset.assemble import label_and_render, publish
from toolkit.files import sha256_file
from toolkit.prompts import load_renderer
from toolkit.rules import load_engine
from toolkit.spec.source import SpecError

RAW = ("episode", "step", "time_s", "agent_id", "observation")


def relabel(dataset: str | Path, out: str | Path | None = None, rules: str | Path | None = None,
            descriptors: str | Path | None = None, templates: str | Path | None = None,
            rule_parameters: dict[str, Any] | None = None, descriptor_overrides: dict[str, Any] | None = None,
            parquet: bool = True) -> dict[str, Any]:
    """Re-derive labels and prompts; writes to `out` (default: the dataset folder itself)."""
    from datasets import load_from_disk

    dataset = Path(dataset)
    manifest_path = dataset / "manifest.json"
    if not manifest_path.is_file():
        raise SpecError("not a toolkit dataset (no manifest.json)", dataset)
    old = json.loads(manifest_path.read_text())
    spec = old["spec"]
    rules = Path(rules or spec["rules"])
    # the build's explicit overrides (e.g. the scenario's decision interval), not the old file's values
    params = {**old["rule_overrides"], **(rule_parameters or {})}
    engine = load_engine(rules, {k: v for k, v in params.items() if k in _parameters(rules)}, seed=old["seed"])
    renderer = load_renderer(descriptors=descriptors or spec["descriptors"], templates=templates or spec["templates"],
                             parameters=engine.parameters,
                             overrides=descriptor_overrides or old.get("descriptor_overrides") or None,
                             actions=engine.compiled.actions)
    dd = load_from_disk(str(dataset))
    by_split = {}
    for split in dd:
        raw = [{**{k: r[k] for k in RAW}, "observation": json.loads(r["observation"])}
               for r in dd[split].select_columns(list(RAW))]
        by_split[split] = label_and_render(raw, engine, renderer)
    out = Path(out or dataset)
    out.mkdir(parents=True, exist_ok=True)
    files = {**old["hashes"]["files"], "rules": sha256_file(rules), **renderer.hashes()}
    manifest = {**{k: old[k] for k in ("name", "seed", "episodes", "episode_splits", "simulation")},
                "spec": {**spec, "rules": str(rules), "descriptors": str(descriptors or spec["descriptors"]),
                         "templates": str(templates or spec["templates"])},
                "rule_parameters": engine.parameters, "rule_overrides": params,
                "actions": [dict(a) for a in engine.compiled.actions.template_data()], "descriptor_overrides": descriptor_overrides or {},
                "relabelled_from": old["hashes"]["content"], "files": files}
    return publish(out, by_split, manifest, parquet, f"toolkit relabel {dataset}")


def _parameters(rules: Path) -> set[str]:
    """The spec's parameter names, from the YAML alone (load_engine then validates it once)."""
    from toolkit.spec.source import read_yaml
    data = read_yaml(rules).data if rules.is_file() else None
    params = data.get("parameters") if isinstance(data, dict) else None
    return set(params) if isinstance(params, dict) else set()
