"""The dataset card (README.md next to the data) and the package versions of a manifest."""

from __future__ import annotations

from importlib import metadata
from typing import Any

import yaml

from toolkit.dataset.coverage import card_section

PACKAGES = ("bluesky-simulator", "durable-rules", "datasets", "pyarrow", "numpy", "jinja2", "pydantic")


def package_versions() -> dict[str, str | None]:
    """The toolkit's own version (from the package: the distribution's name is not the import
    name, and a source checkout has no installed metadata) and its main dependencies'."""
    from toolkit import __version__

    out: dict[str, str | None] = {"toolkit": __version__}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _effect(action: dict[str, Any]) -> str:
    """`speed +1 step`, `speed -2.5 m/s`, `altitude +30 m`, `none`."""
    parts = []
    if action["speed_steps"]:
        parts.append(f"speed {action['speed_steps']:+g} step{'s' if abs(action['speed_steps']) != 1 else ''} "
                     "(accel x decision interval)")
    if action["speed_change_mps"]:
        parts.append(f"speed {action['speed_change_mps']:+g} m/s")
    if action["altitude_change_m"]:
        parts.append(f"altitude {action['altitude_change_m']:+g} m")
    return ", ".join(parts) or "none"


def _prompt_check(verdict: dict[str, Any] | None) -> list[str]:
    """The static verdict of `toolkit prompts check`, beside the measured ceiling."""
    if verdict is None:
        return []
    status = {"proven": "proven: two observations that render the same prompt always get the same label",
              "counterexample": "not determinable: two observations can share a prompt and differ in label",
              "unknown": "undecided by the solver"}[verdict["status"]]
    lines = [f"Static check (`toolkit prompts check`, over every observation the schema allows): {status}."]
    coin = verdict.get("coin")
    if coin:
        share = "n/a" if coin["share"] is None else f"{100 * coin['share']:.1f}%"
        lines.append(f"Designed ambiguity: rules {', '.join(coin['rules'])} draw a coin on ids the prompt does not "
                     f"show; they decide {coin['coin_prompts']} of {coin['sampled_prompts']} sampled prompt cells "
                     f"({share}).")
    lines += [f"- {s}" for s in verdict.get("suggestions", [])]
    return ["\n".join(lines) + "\n"]


def card_text(manifest: dict[str, Any], command: str) -> str:
    stats = manifest["statistics"]
    splits = [s for s in ("train", "validation", "test") if s in stats]
    declared = manifest.get("actions") or []   # the rule spec's, in prompt order
    actions = [a["name"] for a in declared] or sorted({a for s in splits for a in stats[s]["actions"]})
    rules = sorted({r for s in splits for r in stats[s]["rules"]})
    overrides = sorted({o for s in splits for o in stats[s]["overrides"]})
    det = manifest["determinability"]
    every = manifest.get("spec", {}).get("record", {}).get("every", 1)
    recorded = "every decision step" if every == 1 else f"one decision step in {every} (`record.every`)"
    parts = [
        f"# {manifest['name']}\n",
        f"BlueSky episodes flown by the rule policy, every recorded ownship at {recorded}, labelled "
        "by the compiled rule engine and rendered with the declared descriptors and templates. Load "
        "with `datasets.load_from_disk(<this folder>)`. Built by:\n",
        f"```bash\n{' '.join(command.splitlines())}\n```\n",
        "## Splits and labels\n",
        _table(["split", "episodes", "samples", *actions],
               [[s, stats[s]["episodes"], stats[s]["samples"], *[stats[s]["actions"].get(a, 0) for a in actions]]
                for s in splits]),
        *(["## Actions\n", "Declared by the rule spec, in the order the prompts list them.\n",
            _table(["action", "description", "effect"], [[a["name"], a["description"], _effect(a)] for a in declared])]
          if declared else []),
        "## Rule firings\n",
        _table(["rule", *splits], [[r, *[stats[s]["rules"].get(r, 0) for s in splits]] for r in rules]
               + [[f"override: {o}", *[stats[s]["overrides"].get(o, 0) for s in splits]] for o in overrides]),
        *(["## Coverage\n", card_section(manifest["coverage"], _table)] if manifest.get("coverage") else []),
        "## Determinability\n",
        "Samples grouped by their rendered prompt; a prompt that carries different labels elsewhere "
        "can at best be answered with its majority label. The ceiling is the highest accuracy any "
        "model that sees only the prompt can reach.\n",
        _table(["split", "distinct prompts", "ambiguous prompts", "samples with conflicting labels", "ceiling"],
               [[s, det[s]["distinct_prompts"], det[s]["ambiguous_prompts"],
                 det[s]["samples_with_conflicting_labels"],
                 "n/a" if det[s]["ceiling"] is None else f"{det[s]['ceiling']:.4f}"] for s in splits]),
        *_prompt_check(manifest.get("prompt_check")),
        "## Hashes\n",
        _table(["input", "sha256"], [[k, v] for k, v in sorted(manifest["hashes"]["files"].items())]
               + [["rows (content)", manifest["hashes"]["content"]]]),
        "## Spec\n",
        "```yaml\n" + yaml.safe_dump(manifest["spec"], sort_keys=False) + "```\n",
        "## Versions\n",
        _table(["package", "version"], [[k, v] for k, v in manifest["versions"].items()]),
    ]
    return "\n".join(parts)
