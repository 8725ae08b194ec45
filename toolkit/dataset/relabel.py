"""`toolkit relabel`: new labels and prompts from a dataset's stored raw observations.

The paper's point that prompts can change without re-running simulations: the stored
`observation` column is all a new rule spec, descriptor file or template set needs.

What carries over from the dataset's manifest: its rule set-up (the rule parameters the build
set explicitly, such as the decision interval the episodes were flown at, where the rule spec
declares them; the seed) and, unless new descriptors are given, its descriptor overrides.
`--set` parameters apply on top and are checked like any override (an unknown name or a
non-finite value is an error). The result is a complete dataset written beside the target
and switched in with one rename; an existing `--out` must be a toolkit dataset. Rows keep
their `count` and `synthetic` columns (the build's dedup and augmentation); the manifest has no
coverage section, since that needs the new rules' decision table (`toolkit rules table`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from toolkit.dataset.assemble import Inputs, label_and_render, publish
from toolkit.dataset.build import check_sources
from toolkit.files import output_lock, sha256_file
from toolkit.prompts import load_renderer
from toolkit.rules import load_rules
from toolkit.spec.manifest import DatasetManifest, read_manifest, rule_setup
from toolkit.spec.source import SpecError

RAW = ("episode", "step", "time_s", "agent_id", "observation")
CARRIED = ("shards", "simulation.lock.json")   # a build's own files, kept when relabelling in place
CARRIED_COLUMNS = ("count", "synthetic")       # sampling columns a relabel keeps, where the dataset has them


def relabel(dataset: str | Path, out: str | Path | None = None, rules: str | Path | None = None,
            descriptors: str | Path | None = None, templates: str | Path | None = None,
            rule_parameters: dict[str, Any] | None = None, descriptor_overrides: dict[str, Any] | None = None,
            parquet: bool = True) -> DatasetManifest:
    """Re-derive labels and prompts; writes to `out` (default: the dataset folder itself)."""
    from datasets import load_from_disk

    dataset = Path(dataset)
    old = read_manifest(dataset)
    m = old.manifest
    out = Path(out or dataset)
    in_place = out.exists() and out.resolve() == dataset.resolve()
    rules_path = Path(rules).resolve() if rules else old.rules.path
    carried = {k: v for k, v in old.rules.parameters.items() if not rules or k in _parameters(rules_path)}
    setup = rule_setup(rules_path, {**carried, **(rule_parameters or {})}, m.seed)
    engine = load_rules(setup)
    if descriptor_overrides is None:
        descriptor_overrides = {} if descriptors else dict(m.descriptor_overrides)
    descriptors_path = Path(descriptors).resolve() if descriptors else old.descriptors
    renderer = load_renderer(descriptors=descriptors_path, templates=Path(templates).resolve() if templates
                             else old.templates, parameters=engine.parameters, overrides=descriptor_overrides or None,
                             actions=engine.compiled.actions)
    inputs = Inputs(setup, descriptors_path, renderer)
    _check_output(out, dataset, in_place, inputs)
    dd = load_from_disk(str(dataset))
    by_split = {}
    for split in dd:
        columns = list(RAW) + [c for c in CARRIED_COLUMNS if c in dd[split].column_names]
        raw = [{**r, "observation": json.loads(r["observation"])} for r in dd[split].select_columns(columns)]
        by_split[split] = label_and_render(raw, engine, renderer)
    files = {k: v for k, v in m.hashes.files.items() if not (k.startswith("templates/") or k == "descriptors")}
    files.update({"rules": sha256_file(setup.path), **renderer.hashes()})
    spec = {**m.spec, **{k: str(v) for k, v in (("rules", rules), ("descriptors", descriptors),
                                                 ("templates", templates)) if v}}
    fields = {"name": m.name, "command": f"toolkit relabel {dataset}", "seed": m.seed, "episodes": m.episodes,
              "episode_splits": m.episode_splits, "simulation": m.simulation, "spec": spec,
              "rule_parameters": engine.parameters, "descriptor_overrides": descriptor_overrides,
              "actions": [dict(a) for a in engine.compiled.actions.template_data()],
              "relabelled_from": m.hashes.content, "files": files}
    with output_lock(out):
        _check_output(out, dataset, in_place, inputs)
        return publish(out, by_split, fields, inputs, parquet, carry=CARRIED if in_place else ())


def _check_output(out: Path, dataset: Path, in_place: bool, inputs: Inputs) -> None:
    """An existing --out must be a toolkit dataset without a build's shards (or the dataset itself),
    and may not lie inside a source folder; nothing is written before this passes."""
    if out.exists() and not out.is_dir():
        raise SpecError(f"output folder {out} is a file", dataset)
    sources = {"rule spec": inputs.rules.path, "descriptors": inputs.descriptors, "templates": inputs.templates}
    # in place, the sources may be the dataset's own copies: they are read before the switch
    check_sources(out, {} if in_place else sources, folders={"templates": inputs.templates}, where=dataset)
    if in_place or not out.exists() or not any(out.iterdir()):
        return
    try:
        read_manifest(out)
    except SpecError:
        raise SpecError(f"output folder {out} is not empty and holds no toolkit dataset; choose another --out",
                        dataset) from None
    if any((out / name).exists() for name in CARRIED):
        raise SpecError(f"output folder {out} holds the simulation shards of a build, which relabelling into it "
                        "would discard; choose another --out", dataset)


def _parameters(rules: Path) -> set[str]:
    """The spec's parameter names, from the YAML alone (load_rules then validates it once)."""
    from toolkit.spec.source import read_yaml
    data = read_yaml(rules).data if rules.is_file() else None
    params = data.get("parameters") if isinstance(data, dict) else None
    return set(params) if isinstance(params, dict) else set()
