"""`toolkit rules impact OLD NEW --dataset DIR`: which stored labels a rule change moves.

The dataset's stored observations are decided under both specs (no simulation), with the
dataset's seed and rule-parameter overrides, and rendered under NEW with the dataset's
descriptors and templates to give NEW's determinability ceiling. What a rule author sees
before rebuilding: the confusion matrix of label changes, the rule pairs involved, example rows.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit.dataset.assemble import determinability, label_and_render
from toolkit.dataset.relabel import RAW, _parameters
from toolkit.prompts import load_renderer
from toolkit.rules import load_rules
from toolkit.spec.manifest import read_manifest, rule_setup
from toolkit.spec.observation import Observation
from toolkit.spec.source import SpecError

EXAMPLES = 5  # changed rows shown


@dataclass
class Impact:
    rows: int
    changed: int
    confusion: dict[str, dict[str, int]]            # old action -> new action -> rows
    rules: list[tuple[str, str, int]]               # (old rule, new rule, rows) of the changed rows, most first
    examples: list[dict[str, Any]] = field(default_factory=list)
    ceiling: dict[str, float | None] = field(default_factory=dict)  # per split, under NEW


def impact(old: str | Path, new: str | Path, dataset: str | Path, new_overrides: dict[str, Any] | None = None) -> Impact:
    from datasets import load_from_disk

    dataset = Path(dataset)
    manifest = read_manifest(dataset)
    setup = manifest.rules
    engines = [load_rules(rule_setup(p, {**{k: v for k, v in setup.parameters.items() if k in _parameters(Path(p))},
                                         **extra}, setup.seed))
               for p, extra in ((old, {}), (new, new_overrides or {}))]
    renderer = load_renderer(descriptors=manifest.descriptors, templates=manifest.templates,
                             parameters=engines[1].parameters,
                             overrides=manifest.manifest.descriptor_overrides or None,
                             actions=engines[1].compiled.actions)
    dd = load_from_disk(str(dataset))
    confusion: dict[str, Counter] = {}
    pairs: Counter = Counter()
    examples, ceiling, rows, changed = [], {}, 0, 0
    for split in dd:
        raw = []
        for n, r in enumerate(dd[split].select_columns(list(RAW))):
            try:
                obs = json.loads(r["observation"])
                Observation.model_validate(obs)
            except ValueError as exc:
                raise SpecError(f"row {n} of split {split!r}: the observation does not validate "
                                f"({str(exc).splitlines()[0]})", dataset) from None
            raw.append({**{k: r[k] for k in RAW}, "observation": obs})
        before = engines[0].decide_batch([r["observation"] for r in raw])
        labelled = label_and_render(raw, engines[1], renderer)
        ceiling[split] = determinability(labelled)["ceiling"]
        for r, b, a in zip(raw, before, labelled):
            rows += 1
            confusion.setdefault(b.action, Counter())[a["action"]] += 1
            if b.action != a["action"]:
                changed += 1
                pairs[(b.rule_id, a["rule_id"])] += 1
                if len(examples) < EXAMPLES:
                    examples.append({"split": split, "episode": r["episode"], "step": r["step"],
                                     "agent_id": r["agent_id"], "old": f"{b.action} ({b.rule_id})",
                                     "new": f"{a['action']} ({a['rule_id']})"})
    return Impact(rows, changed, {k: dict(v) for k, v in confusion.items()},
                  [(a, b, n) for (a, b), n in sorted(pairs.items(), key=lambda kv: (-kv[1], kv[0]))],
                  examples, ceiling)


def render(result: Impact, fmt: str) -> str:
    if fmt == "json":
        return json.dumps({"rows": result.rows, "changed": result.changed, "confusion": result.confusion,
                           "rules": [{"old_rule": a, "new_rule": b, "rows": n} for a, b, n in result.rules],
                           "examples": result.examples, "ceiling": result.ceiling}, indent=2) + "\n"
    actions = list(dict.fromkeys([*result.confusion, *(b for v in result.confusion.values() for b in v)]))
    share = result.changed / result.rows if result.rows else 0.0
    lines = [f"{result.changed} of {result.rows} labels change ({share:.2%})", "",
             "| old \\ new | " + " | ".join(actions) + " |", "|---|" + "---|" * len(actions)]
    lines += [f"| {a} | " + " | ".join(str(result.confusion.get(a, {}).get(b, 0)) for b in actions) + " |"
              for a in actions]
    if result.rules:
        lines += ["", "| old rule | new rule | rows |", "|---|---|---|"]
        lines += [f"| {a} | {b} | {n} |" for a, b, n in result.rules]
    if result.examples:
        lines += ["", "| split | episode | step | agent | old | new |", "|---|---|---|---|---|---|"]
        lines += [f"| {e['split']} | {e['episode']} | {e['step']} | {e['agent_id']} | {e['old']} | {e['new']} |"
                  for e in result.examples]
    lines += ["", "determinability ceiling under NEW: " +
              ", ".join(f"{s} {'n/a' if c is None else f'{c:.4f}'}" for s, c in result.ceiling.items())]
    return "\n".join(lines) + "\n"


__all__ = ["impact", "render", "Impact"]
