"""Bad rule specs fail at load time with one line naming file, line and field."""

import re
from pathlib import Path

import pytest
import yaml

from toolkit.rules import load_engine
from toolkit.spec.source import SpecError

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = (ROOT / "rulespecs" / "deconfliction.yaml").read_text()
RULES = yaml.safe_load(DEFAULT)["rules"]
RULE_IDS = [r["id"] for r in RULES]


def rule_with(when: str) -> int:
    """The position of the shipped rule with this condition (the spec's order is its own)."""
    return next(k for k, r in enumerate(RULES) if r["when"] == when)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "spec.yaml"
    p.write_text(text)
    return p


def error_of(path: Path, **kw) -> str:
    with pytest.raises(SpecError) as exc:
        load_engine(path, **kw)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if needle in line)


def test_malformed_yaml(tmp_path):
    p = write(tmp_path, "name: x\nrules: [\n  - id: a\n")
    assert re.match(rf"{re.escape(str(p))}:\d+: malformed YAML", error_of(p))


def test_unknown_field(tmp_path):
    text = DEFAULT.replace("hit_policy: FIRST", "hit_policy: FIRST\nhit_polcy: UNIQUE")
    p = write(tmp_path, text)
    assert error_of(p) == f"{p}:{line_of(text, 'hit_polcy')}: hit_polcy: unknown field"


def test_undefined_name_in_condition(tmp_path):
    text = DEFAULT.replace("when: near and threat_ahead_same_route", "when: near and threat_ahead_same_rout")
    p = write(tmp_path, text)
    msg = error_of(p)
    k = rule_with("near and threat_ahead_same_route")
    assert msg.startswith(f"{p}:{line_of(text, 'when: near and threat_ahead_same_rout')}: rules[{k}].when: undefined name")
    assert "'threat_ahead_same_rout'" in msg


@pytest.mark.parametrize("cond, why", [
    ("ownship.__class__ == 'x'", "ownship has no field '__class__'"),
    ("__import__('os').system('true')", "unknown function"),
    ("ownship.speed_mps.real > 0", "attributes are allowed only on ownship and intruders"),
    ("[x for x in intruders]", "ListComp is not part of the condition language"),
    ("ownship.speed_mps", "expected a bool expression, got a number"),
])
def test_unsafe_or_untyped_condition_rejected(tmp_path, cond, why):
    text = DEFAULT.replace("when: not near and threat_ahead\n", f"when: \"{cond}\"\n")
    p = write(tmp_path, text)
    msg = error_of(p)
    needle = 'when: "' + cond
    k = rule_with("not near and threat_ahead")
    assert msg.startswith(f"{p}:{line_of(text, needle)}: rules[{k}].when: ") and why in msg


def test_non_numeric_parameter(tmp_path):
    text = DEFAULT.replace("value: 150", "value: one-fifty")
    p = write(tmp_path, text)
    assert error_of(p) == (f"{p}:{line_of(text, 'one-fifty')}: parameters.collision_distance_m.value: "
                           "Value error, must be a number (got 'one-fifty')")


def test_non_numeric_override_from_cli(default_spec):
    msg = error_of(default_spec, overrides={"safe_distance_m": "far"})
    assert "parameters.safe_distance_m.value" in msg and "must be a number" in msg


def test_override_of_unknown_parameter(default_spec):
    assert "--set saf_distance_m: no such field" in error_of(default_spec, overrides={"saf_distance_m": 1})


def test_duplicate_rule_id(tmp_path):
    text = DEFAULT.replace("- id: near_collision_slower", "- id: near_collision_faster")
    p = write(tmp_path, text)
    n = [k for k, line in enumerate(text.splitlines(), 1) if "id: near_collision_faster" in line][1]
    k = RULE_IDS.index("near_collision_slower")  # the second of the two ids now equal
    assert k > RULE_IDS.index("near_collision_faster")
    assert error_of(p) == f"{p}:{n}: rules[{k}].id: duplicate rule id 'near_collision_faster'"


def test_action_not_in_action_set(tmp_path):
    text = DEFAULT.replace("    then: hold\n    description: an action", "    then: hover\n    description: an action")
    p = write(tmp_path, text)
    assert error_of(p) == (f"{p}:{line_of(text, 'then: hover')}: overrides[0].then: action 'hover' is not in "
                           "the action set ['accelerate', 'hold', 'decelerate']")


def test_example_with_bad_observation(tmp_path):
    text = DEFAULT.replace("given: {ownship: {speed_mps: 20}}", "given: {ownship: {speed_mps: fast}}")
    p = write(tmp_path, text)
    msg = error_of(p)
    assert msg.startswith(f"{p}:{line_of(text, 'speed_mps: fast')}: examples.cases[1].given: ownship.speed_mps")


def test_duplicate_yaml_key(tmp_path):
    p = write(tmp_path, "name: a\nname: b\nrules: []\n")
    assert error_of(p) == f"{p}:2: name: duplicate key 'name'"


def test_overlap_under_unique_is_found(tmp_path):
    spec = yaml.safe_load(DEFAULT)
    spec["hit_policy"] = "UNIQUE"
    p = write(tmp_path, yaml.safe_dump(spec, sort_keys=False))
    from toolkit.rules.analysis import check
    findings = check(load_engine(p)).findings
    overlaps = [f for f in findings if f.kind == "overlap"]
    assert overlaps and all(f.witness for f in overlaps)
    engine = load_engine(p)
    from toolkit.spec.observation import Observation
    from toolkit.rules import EngineError
    with pytest.raises(EngineError, match="UNIQUE"):
        engine.decide(Observation.model_validate(overlaps[0].witness))
