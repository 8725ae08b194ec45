"""The `actions:` mapping: forms, validation, next_speed, and the rule commands on other vocabularies."""

from __future__ import annotations

import csv
import io
import json
import math
import re

import pytest
from typer.testing import CliRunner

from tests.actions.conftest import RULES
from toolkit.cli import app
from toolkit.rules import load_engine
from toolkit.spec.actions import default_action_set
from toolkit.spec.observation import Observation
from toolkit.spec.rules import load_rulespec
from toolkit.spec.source import SpecError

runner = CliRunner()
SHIPPED_ACTIONS = "actions: [accelerate, hold, decelerate]\n"


def _spec(tmp_path, text: str, name: str = "s.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _with_actions(block: str) -> str:
    return re.sub(r"(?m)^actions:\n(?:  .*\n)+", block, RULES.read_text(), count=1)


# -- forms ------------------------------------------------------------------------------------
def test_the_list_form_means_the_documented_defaults(tmp_path):
    shipped = load_rulespec(RULES).actions
    listed = load_rulespec(_spec(tmp_path, _with_actions(SHIPPED_ACTIONS))).actions
    assert shipped == listed == default_action_set()
    assert shipped.names == ("accelerate", "hold", "decelerate")
    assert [(a.speed_steps, a.description) for a in shipped] == \
        [(1.0, "increase the speed"), (0.0, "keep the current speed"), (-1.0, "reduce the speed")]
    assert shipped.neutral == "hold"
    sub = load_rulespec(_spec(tmp_path, _with_actions("actions: [decelerate, accelerate, hold]\n"), "o.yaml"))
    assert sub.actions.names == ("decelerate", "accelerate", "hold")   # order = prompt order


def test_an_omitted_vocabulary_is_the_default_one(tmp_path):
    text = re.sub(r"(?m)^actions:\n(?:  .*\n)+", "", RULES.read_text(), count=1)
    assert load_rulespec(_spec(tmp_path, text)).actions == default_action_set()


@pytest.mark.parametrize("block, field, message", [
    ("actions: [accelerate, climb]\n", "actions[1]", "'climb' has no default meaning"),
    ("actions: [hold, hold]\n", "actions[1]", "duplicate action 'hold'"),
    ("actions: []\n", "actions", "declare at least one action"),
    ("actions: 3\n", "actions", "expected a list of action names or a mapping"),
    ("actions:\n  Accelerate: {description: faster, speed_steps: 1}\n", "actions.Accelerate", "lower-case identifier"),
    ("actions:\n  go-fast: {description: faster, speed_steps: 1}\n", "actions.go-fast", "lower-case identifier"),
    ("actions:\n  go: {description: faster, speed_steps: 1, speed_change_mps: 2}\n", "actions.go",
     "exactly one of speed_steps and speed_change_mps"),
    ("actions:\n  go: {description: faster}\n", "actions.go", "exactly one of speed_steps and speed_change_mps"),
    ("actions:\n  go: {description: faster, speed_steps: .inf}\n", "actions.go.speed_steps", "finite number"),
    ("actions:\n  go: {description: faster, speed_steps: .nan}\n", "actions.go.speed_steps", "finite number"),
    ("actions:\n  go: {description: faster, speed_steps: 11}\n", "actions.go.speed_steps", "within [-10, 10]"),
    ("actions:\n  go: {description: faster, speed_change_mps: true}\n", "actions.go.speed_change_mps", "finite number"),
    ("actions:\n  go: {description: up, speed_steps: 0, altitude_change_m: 501}\n", "actions.go.altitude_change_m",
     "within [-500, 500]"),
    ("actions:\n  go: {description: '', speed_steps: 1}\n", "actions.go.description", "at least 1 character"),
    ("actions:\n  go: {description: faster, speed_steps: 1, speed: 3}\n", "actions.go.speed", "unknown field"),
])
def test_bad_vocabularies_name_the_file_line_and_field(tmp_path, block, field, message):
    path = _spec(tmp_path, _with_actions(block))
    with pytest.raises(SpecError) as exc:
        load_rulespec(path)
    line = 1 + path.read_text().splitlines().index(block.splitlines()[-1])   # the entry's line
    assert str(exc.value).startswith(f"{path}:{line}: {field}: "), str(exc.value)
    assert message in str(exc.value)


def test_rules_and_examples_must_use_declared_actions(tmp_path):
    text = _with_actions("actions: [accelerate, hold]\n")   # the shipped rules also decelerate
    with pytest.raises(SpecError, match=r"rules\[\d+\]\.then: action 'decelerate' is not in the action set"):
        load_rulespec(_spec(tmp_path, text))


@pytest.mark.parametrize("old, new, message", [
    ("next_speed(action) > max(", "next_speed(action) > max(0, ", None),          # valid: a control
    ("next_speed(action) > max(", "next_speed('accelerat') > max(",
     "next_speed('accelerat')"),
    ("next_speed(action) > max(", "next_speed(ownship.speed_mps) > max(",
     "next_speed takes an action name in quotes, or `action` in an override"),
    ("next_speed(action) > max(", "action == 'acelerate' or next_speed(action) > max(",
     "'acelerate' is not a value of action (one of accelerate, hold, decelerate); did you mean 'accelerate'?"),
    ("when: near and collision_pair and speed_advantage > 0",
     "when: near and collision_pair and next_speed(action) > 0", "next_speed takes an action name in quotes"),
    ("when: near and collision_pair and speed_advantage > 0",
     "when: near and collision_pair and ownship.last_action == 'faster'",
     "'faster' is not a value of ownship.last_action (one of accelerate, hold, decelerate)"),
])
def test_next_speed_and_action_strings_are_checked(tmp_path, old, new, message):
    text = RULES.read_text()
    assert old in text
    path = _spec(tmp_path, text.replace(old, new, 1))
    if message is None:
        load_rulespec(path)
        return
    with pytest.raises(SpecError) as exc:
        load_rulespec(path)
    assert message in str(exc.value) and str(exc.value).startswith(f"{path}:")


def test_next_speed_needs_the_decision_interval(tmp_path):
    text = RULES.read_text()
    text = re.sub(r"(?m)^  decision_interval_s:\n(?:    .*\n)+", "", text, count=1)
    with pytest.raises(SpecError, match=r"next_speed\('accelerate'\) needs the rule parameter 'decision_interval_s'"):
        load_rulespec(_spec(tmp_path, text))


def test_last_action_is_one_of_the_specs_actions(tmp_path):
    text = RULES.read_text().replace("sensing_range_m: 1000, last_action: hold", "sensing_range_m: 1000, "
                                     "last_action: coast", 1)
    with pytest.raises(SpecError, match=r"examples\.cases\[\d+\]\.given: ownship\.last_action: 'coast' is not an "
                                        r"action of .*\(accelerate, hold, decelerate\)"):
        load_rulespec(_spec(tmp_path, text))


# -- the effect as a spec quantity ----------------------------------------------------------------
def _obs(speed: float, **own) -> Observation:
    """Near the waypoint, a slower drone of another route inside the collision distance: the
    collision tie-break (the five-action spec: accelerate_hard) decides."""
    d = load_rulespec(RULES).spec.examples.defaults
    return Observation.model_validate({
        "ownship": {**d["ownship"], "speed_mps": speed, "dist_to_next_wpt_m": 300.0, **own},
        "intruders": [{**d["intruder"], "distance_m": 120.0, "speed_mps": 1.0, "same_route": False, "route_id": "R2"}]})


def test_the_speed_limit_reads_the_declared_steps(specs):
    """Five actions, the shipped override: accelerate_hard (2 steps) is refused exactly where
    v + 2 a T passes the maximum, for the native and the durable engine, one row and a batch."""
    native = load_engine(specs["five"])
    durable = load_engine(specs["five"], engine="durable")
    probe = _obs(20.0).ownship
    a, T, vmax = probe.accel_mps2, native.parameters["decision_interval_s"], probe.max_speed_mps
    edge = vmax - 2 * a * T            # the fastest speed two steps may start from
    below, above = _obs(math.nextafter(edge, 0)), _obs(math.nextafter(edge, 99))
    assert below.ownship.speed_mps + 2 * a * T <= vmax < above.ownship.speed_mps + 2 * a * T
    for engine in (native, durable):
        got = [engine.decide(o) for o in (below, above)]
        assert [(d.selected, d.action, d.override_id) for d in got] == \
            [("accelerate_hard", "accelerate_hard", None), ("accelerate_hard", "hold", "speed_limit")]
        assert engine.decide_batch([below, above]) == got
    durable.close()


def test_next_speed_is_one_arithmetic_for_rules_templates_and_simulator(specs):
    """The condition-language text of each action's speed gives the float the Python formula
    (used by the simulator and the templates) gives."""
    from toolkit.rules.codegen import compile_scalar, scalar_inputs
    from toolkit.spec.expr import NUM, parse

    compiled = load_rulespec(specs["five"])
    obs = _obs(23.17, accel_mps2=0.77)
    O, I = scalar_inputs(obs)
    T = compiled.parameters["decision_interval_s"]
    for action in compiled.actions:
        e = parse(f"next_speed({action.name!r})", compiled.scope, NUM)
        fn = compile_scalar({"v": e}, compiled.scope, 0)["v"]
        assert fn(O, I, compiled.parameters, {}, {}) == action.next_speed(23.17, 0.77, T) == \
            compiled.actions.next_speeds(23.17, 0.77, T)[action.name]
    assert compiled.actions["accelerate_hard"].next_speed(23.17, 0.77, T) == 23.17 + 2 * 0.77 * T


# -- the rule commands on a five-action and a renamed vocabulary ------------------------------------
@pytest.mark.parametrize("which", ["five", "renamed"])
def test_rules_check_table_test_decide(specs, tmp_path, which):
    spec = specs[which]
    names = load_rulespec(spec).actions.names
    r = runner.invoke(app, ["rules", "check", str(spec), "--timeout", "600"])
    assert r.exit_code == 0 and "ok: proved complete" in r.output, r.output
    r = runner.invoke(app, ["rules", "test", str(spec)])
    assert r.exit_code == 0 and " 0 failed" in r.output, r.output
    r = runner.invoke(app, ["rules", "table", str(spec), "--format", "csv", "--timeout", "600"])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(io.StringIO(r.output)))
    assert {row["selected"] for row in rows} == set(names) and {row["action"] for row in rows} <= set(names)
    obs = tmp_path / "obs.jsonl"
    cases = load_rulespec(spec).examples
    obs.write_text("".join(o.model_dump_json() + "\n" for _, o in cases))
    r = runner.invoke(app, ["rules", "decide", str(spec), "-i", str(obs)])
    assert r.exit_code == 0, r.output
    decided = [json.loads(line)["action"] for line in r.output.splitlines()]
    assert decided == [ex.expect for ex, _ in cases]
    r = runner.invoke(app, ["rules", "decide", str(spec), "-i", str(obs), "--engine", "durable"])
    assert [json.loads(line)["action"] for line in r.output.splitlines()] == decided
    r = runner.invoke(app, ["rules", "schema", str(spec)])
    schema = json.loads(r.output)
    assert schema["$defs"]["Ownship"]["properties"]["last_action"]["anyOf"][0]["enum"] == list(names)


def test_decide_refuses_a_last_action_of_another_vocabulary(specs, tmp_path):
    obs = tmp_path / "obs.jsonl"
    _, o = load_rulespec(RULES).examples[0]          # last_action: hold, not a renamed action
    obs.write_text(o.model_dump_json() + "\n")
    r = runner.invoke(app, ["rules", "decide", str(specs["renamed"]), "-i", str(obs)])
    assert r.exit_code == 2 and r.output.startswith(f"error: {obs}:1: ") and "'hold' is not an action of" in r.output


def test_the_five_action_spec_has_every_action_reachable(specs):
    from toolkit.rules.analysis import check

    engine = load_engine(specs["five"])
    assert check(engine, timeout=600).findings == []      # every action reachable, among the rest
    assert set(engine.actions.names) == {"accelerate_hard", "accelerate", "hold", "decelerate", "decelerate_hard"}
    # the override is the shipped one, word for word
    assert load_rulespec(specs["five"]).spec.overrides == load_rulespec(RULES).spec.overrides
