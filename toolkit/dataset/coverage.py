"""The coverage section of a dataset's manifest and card: which decision cells and rules each
split teaches, against the feasible ones of the static analysis (`toolkit rules table`)."""

from __future__ import annotations

from collections import Counter
from typing import Any

CARD_CELLS = 24   # unreached cell ids the card names per split; the manifest lists them all


def coverage(by_split: dict[str, list[dict]], cells: list, min_rule_samples: int) -> dict[str, Any]:
    """Per split: cells and rules with at least one row (synthetic rows included, and counted
    apart), of the analysis's feasible ones, and the feasible rules with fewer than
    `min_rule_samples` rows."""
    from toolkit.rules.cells import cell_id

    feasible_cells = {cell_id(c.truth) for c in cells if c.rule_id is not None}
    feasible_rules = sorted({c.rule_id for c in cells if c.rule_id is not None})
    out: dict[str, Any] = {"feasible_cells": len(feasible_cells), "feasible_rules": len(feasible_rules),
                           "min_rule_samples": min_rule_samples, "splits": {}}
    for split, rows in by_split.items():
        if not rows:
            continue
        per_rule = Counter(r["rule_id"] for r in rows)
        reached = {r["cell"] for r in rows}
        out["splits"][split] = {
            "cells": len(reached & feasible_cells), "rules": len(set(per_rule) & set(feasible_rules)),
            "synthetic_rows": sum(bool(r.get("synthetic")) for r in rows),
            "cells_recorded": len({r["cell"] for r in rows if not r.get("synthetic")} & feasible_cells),
            "rules_below_min": {rid: per_rule.get(rid, 0) for rid in feasible_rules
                                if per_rule.get(rid, 0) < min_rule_samples},
            "unreached_cells": sorted(feasible_cells - reached)}
    return out


def card_section(cov: dict[str, Any], table) -> str:
    """Markdown of a coverage dict; `table` renders (header, rows)."""
    splits = list(cov["splits"])
    text = [f"Feasible (static analysis, `toolkit rules table`): {cov['feasible_cells']} cells deciding "
            f"{cov['feasible_rules']} rules. A cell is the truth vector of the spec's atomic predicates; "
            "each row's `cell` column holds its id.\n",
            table(["split", "cells covered", "of which recorded", "rules covered", "synthetic rows"],
                  [[s, f"{cov['splits'][s]['cells']}/{cov['feasible_cells']}", cov["splits"][s]["cells_recorded"],
                    f"{cov['splits'][s]['rules']}/{cov['feasible_rules']}", cov["splits"][s]["synthetic_rows"]]
                   for s in splits])]
    for s in splits:   # said, not hidden: augmentation may miss a cell its perturbations never land in
        missed = cov["splits"][s].get("unreached_cells", [])
        if missed:
            shown = ", ".join(missed[:CARD_CELLS])
            more = (f", and {len(missed) - CARD_CELLS} more (all in manifest.json, "
                    f"`coverage.splits.{s}.unreached_cells`)" if len(missed) > CARD_CELLS else "")
            text.append(f"{s}: {len(missed)} feasible cells have no row: {shown}{more}.\n")
    low = sorted({r for s in splits for r in cov["splits"][s]["rules_below_min"]})
    if cov["min_rule_samples"]:
        if low:
            text += [f"Rules with fewer than {cov['min_rule_samples']} samples in a split (rows per split):\n",
                     table(["rule", *splits], [[r, *[cov["splits"][s]["rules_below_min"].get(r, "ok") for s in splits]]
                                               for r in low])]
        else:
            text.append(f"Every feasible rule has at least {cov['min_rule_samples']} samples in every split.\n")
    return "\n".join(text)


__all__ = ["CARD_CELLS", "card_section", "coverage"]
