"""Rule specs with other vocabularies, made from the shipped one, and the files that go with them.

- FIVE: the shipped rules with two strengths each way (`accelerate_hard`: 2 speed steps,
  `decelerate_hard`: -2), picked by the collision tie-break, the same-route threat, far and
  clear below the desired speed, and far with a threat ahead; the speed-limit override is the
  shipped one, unchanged: it reads next_speed(action).
- RENAMED: the shipped spec with speed_up / keep / slow_down (other names, other descriptions),
  which the shipped user template and descriptors cannot serve (they name `accelerate`), so it
  comes with its own templates, descriptors and reward spec.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
RULES = ROOT / "rulespecs" / "deconfliction.yaml"
SCENARIOS = ROOT / "experiments" / "scenarios"

FIVE_ACTIONS = """actions:
  accelerate_hard: {description: increase the speed by two steps, speed_steps: 2}
  accelerate: {description: increase the speed, speed_steps: 1}
  hold: {description: keep the current speed, speed_steps: 0}
  decelerate: {description: reduce the speed, speed_steps: -1}
  decelerate_hard: {description: reduce the speed by two steps, speed_steps: -2}
"""
RENAMED_ACTIONS = """actions:
  speed_up: {description: go faster by one step, speed_steps: 1}
  keep: {description: stay at the present speed, speed_steps: 0}
  slow_down: {description: go slower by one step, speed_steps: -1}
"""
RENAMES = {"accelerate": "speed_up", "hold": "keep", "decelerate": "slow_down"}


def _actions_block(text: str, block: str) -> str:
    """Replace the shipped spec's `actions:` mapping (its line and the indented lines after it)."""
    new, n = re.subn(r"(?m)^actions:\n(?:  .*\n)+", block, text)
    assert n == 1
    return new


def five_spec_text() -> str:
    text = _actions_block(RULES.read_text(), FIVE_ACTIONS)
    for rule in ("near_collision_faster", "near_threat_ahead_same_route", "far_clear_slow", "far_threat_ahead"):
        text, n = re.subn(rf"(id: {rule}\n    when: .*\n    then: )(\w+)", lambda m: m[1] + m[2] + "_hard", text)
        assert n == 1
    for rule in ("far_clear_slow", "far_threat_ahead", "near_threat_ahead_same_route"):
        text, n = re.subn(rf"(      expect: )(\w+)(\n      rule: {rule}\n)", r"\1\2_hard\3", text)
        assert n == 1
    text, n = re.subn(r"(      expect: )accelerate(\n      rule: near_collision_faster)", r"\1accelerate_hard\2", text)
    assert n == 1
    # 42 m/s: one step (1.71 x 1 s) stays under the maximum of 44.88 m/s, two would pass it
    text += """    - name: two steps from 42 m/s would pass the maximum, so the strong acceleration becomes hold
      given:
        ownship: {dist_to_next_wpt_m: 300, speed_mps: 42}
        intruders: [{distance_m: 120, speed_mps: 25, same_route: false, route_id: R2}]
      expect: hold
      rule: speed_limit
"""
    return text


def renamed_spec_text() -> str:
    text = _actions_block(RULES.read_text(), RENAMED_ACTIONS)
    for old, new in RENAMES.items():
        text = re.sub(rf"(then: |expect: |last_action: ){old}\b", rf"\g<1>{new}", text)
    return text


@pytest.fixture(scope="session")
def specs(tmp_path_factory) -> dict[str, Path]:
    """five.yaml and renamed.yaml, with the files a renamed vocabulary needs next to them:
    templates_renamed/ (user.j2 reads next_speed.speed_up / slow_down), descriptors_renamed.yaml
    and rewards_renamed.yaml (its parser reads the renamed spec's actions)."""
    d = tmp_path_factory.mktemp("specs")
    (d / "five.yaml").write_text(five_spec_text())
    (d / "renamed.yaml").write_text(renamed_spec_text())
    shutil.copytree(ROOT / "templates", d / "templates_renamed")
    user = d / "templates_renamed" / "user.j2"
    user.write_text(user.read_text().replace("next_speed.accelerate", "next_speed.speed_up")
                    .replace("next_speed.decelerate", "next_speed.slow_down"))
    desc = (ROOT / "rulespecs" / "descriptors.yaml").read_text()
    (d / "descriptors_renamed.yaml").write_text(desc.replace("next_speed('accelerate')", "next_speed('speed_up')")
                                                .replace("next_speed('decelerate')", "next_speed('slow_down')"))
    rewards = (ROOT / "rulespecs" / "rewards.yaml").read_text()
    (d / "rewards_renamed.yaml").write_text(re.sub(r"(?m)^rulespec:.*$", "rulespec: renamed.yaml", rewards))
    (d / "rewards_five.yaml").write_text(re.sub(r"(?m)^rulespec:.*$", "rulespec: five.yaml", rewards))
    return {"five": d / "five.yaml", "renamed": d / "renamed.yaml", "dir": d}


def small_scenario(folder: Path, name: str = "small", per_route: int = 1, cap_s: float = 300) -> Path:
    """Scenario A's routes with fewer drones and an earlier time cap: a short episode."""
    doc = yaml.safe_load((SCENARIOS / "A.yaml").read_text())
    for key in ("agents", "airspace"):
        doc[key] = str(SCENARIOS / doc[key])
    sim = folder / f"{name}_sim.yaml"
    sim.write_text(re.sub(r"(?m)^time_cap_s: .*$", f"time_cap_s: {cap_s}", (SCENARIOS / "sim.yaml").read_text()))
    doc["sim"] = str(sim)
    doc["name"] = name
    doc["traffic"]["per_route"] = per_route
    doc["traffic"]["spawn_window_s"] = {"min": 0, "max": 120}
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path
