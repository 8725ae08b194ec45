"""Prompts, descriptors, rewards and metrics read the declared actions; mismatches are refused
before anything runs, naming both files."""

from __future__ import annotations

import json
import re
import shutil

import pytest
from typer.testing import CliRunner

from tests.actions.conftest import ROOT
from toolkit.cli import app
from toolkit.prompts import load_renderer
from toolkit.spec.rules import load_rulespec
from toolkit.spec.source import SpecError

runner = CliRunner()
DESCRIPTORS, TEMPLATES = ROOT / "rulespecs" / "descriptors.yaml", ROOT / "templates"


def _renderer(spec, templates=TEMPLATES, descriptors=DESCRIPTORS):
    compiled = load_rulespec(spec)
    return load_renderer(descriptors, templates, compiled.parameters, actions=compiled.actions)


def test_prompts_list_the_declared_actions_and_descriptions(specs):
    r = _renderer(specs["five"])
    assert "Actions:\n- Accelerate_hard: increase the speed by two steps.\n- Accelerate: increase the speed.\n" \
           "- Hold: keep the current speed.\n- Decelerate: reduce the speed.\n" \
           "- Decelerate_hard: reduce the speed by two steps.\n" in r.system
    tail = "one of Accelerate_hard, Accelerate, Hold, Decelerate, Decelerate_hard"
    assert tail in r.system
    compiled = load_rulespec(specs["five"])
    _, obs = compiled.examples[0]
    assert r.user_prompt(obs).endswith(tail + ".")
    assert r.response("decelerate_hard") == "The recommended action is: Decelerate_hard."
    with pytest.raises(ValueError, match="unknown action 'climb'"):
        r.response("climb")
    renamed = _renderer(specs["renamed"], specs["dir"] / "templates_renamed", specs["dir"] / "descriptors_renamed.yaml")
    assert "- Speed_up: go faster by one step.\n- Keep: stay at the present speed.\n" in renamed.system


def test_templates_get_plain_read_only_actions(specs, tmp_path):
    shutil.copytree(TEMPLATES, tmp_path / "t")
    system = tmp_path / "t" / "system.j2"
    for change in ("{{ actions[0].update({'name': 'x'}) }}", "{{ actions.append(actions[0]) }}"):
        system.write_text((TEMPLATES / "system.j2").read_text() + change)
        with pytest.raises(SpecError, match="has no attribute '(update|append)'"):
            _renderer(specs["five"], tmp_path / "t")


def test_the_headroom_words_follow_next_speed(specs):
    """The user prompt's headroom lines come from next_speed.<action>: at the speed where one
    more acceleration reaches the maximum exactly, the word flips."""
    compiled = load_rulespec(specs["five"])
    r = _renderer(specs["five"])
    _, obs = compiled.examples[0]
    own = obs.ownship
    at = own.max_speed_mps - own.accel_mps2 * compiled.parameters["decision_interval_s"]
    words = []
    for v in (at, at + 0.01):
        o = obs.model_copy(update={"ownship": own.model_copy(update={"speed_mps": v})})
        words.append(re.search(r"One more acceleration (.*) its maximum speed", r.user_prompt(o))[1])
    assert words == ["would keep it at or below", "would take it above"]


def test_templates_and_descriptors_that_name_other_actions_are_refused(specs):
    """The shipped user.j2 and descriptors name `accelerate`: with the renamed spec each is
    refused at load (before any simulation), naming the template or descriptor file and the spec."""
    spec = specs["renamed"]
    with pytest.raises(SpecError) as exc:
        _renderer(spec, descriptors=specs["dir"] / "descriptors_renamed.yaml")
    msg = str(exc.value)
    assert msg.startswith(f"{TEMPLATES / 'user.j2'}:") and "has no attribute 'accelerate'" in msg
    assert f"the templates cannot render the actions of {spec}: speed_up, keep, slow_down" in msg
    with pytest.raises(SpecError) as exc:
        _renderer(spec, templates=specs["dir"] / "templates_renamed")
    msg = str(exc.value)
    line = 1 + DESCRIPTORS.read_text().splitlines().index("    quantity: ownship.max_speed_mps - next_speed('accelerate')")
    assert msg.startswith(f"{DESCRIPTORS}:{line}: descriptors.accel_headroom.quantity: next_speed('accelerate'): "
                          f"{spec} declares no such action (speed_up, keep, slow_down)")


def test_a_system_prompt_with_a_dict_of_names_is_refused(specs, tmp_path):
    """The old system.j2 looked descriptions up in a dict of three names: a new action breaks it."""
    shutil.copytree(TEMPLATES, tmp_path / "t")
    system = tmp_path / "t" / "system.j2"
    system.write_text(system.read_text().replace(
        "{{ action.description }}", "{{ {'accelerate': 'a', 'hold': 'h', 'decelerate': 'd'}[action.name] }}"))
    _renderer(ROOT / "rulespecs" / "deconfliction.yaml", tmp_path / "t")   # fine for the three
    with pytest.raises(SpecError, match=rf"{system}:\d+: .*accelerate_hard.*the templates cannot render the actions of "
                                        rf"{specs['five']}"):
        _renderer(specs["five"], tmp_path / "t")


def test_a_response_that_renders_two_actions_alike_is_refused(specs, tmp_path):
    shutil.copytree(TEMPLATES, tmp_path / "t")
    (tmp_path / "t" / "response.j2").write_text("The recommended action is: {{ action[:5] }}.")
    with pytest.raises(SpecError, match=r"actions .accelerate_hard. and .accelerate. of .* render the same response"):
        _renderer(specs["five"], tmp_path / "t")


# -- rewards -----------------------------------------------------------------------------------
@pytest.mark.parametrize("which, sampled, target", [
    ("renamed", "The recommended action is: Speed_up.", "The recommended action is: Keep."),
    ("five", "The recommended action is: Decelerate_hard.", "The recommended action is: Decelerate_hard."),
])
def test_reward_parses_the_declared_actions(specs, which, sampled, target):
    r = runner.invoke(app, ["reward", str(specs["dir"] / f"rewards_{which}.yaml"), "-c", sampled, "-t", target,
                            "--json"])
    assert r.exit_code == 0, r.output
    got = json.loads(r.output)
    assert got["parsed_action"] == sampled.split(": ")[1][:-1].lower()
    assert got["components"]["action"]["value"] == (0.5 if sampled == target else -0.5)


def test_a_parser_that_cannot_read_an_action_is_refused(specs, tmp_path):
    spec = specs["dir"] / "rewards_five.yaml"
    text = spec.read_text().replace("  pattern: '\\b(?P<action>{actions})\\b'",
                                    "  pattern: '\\b(?P<action>{actions})\\b'\n  vocabulary: [accelerate, hold, decelerate]")
    assert text != spec.read_text()
    bad = specs["dir"] / "rewards_five_partial.yaml"
    bad.write_text(text)
    r = runner.invoke(app, ["reward", str(bad), "-c", "x", "-t", "The recommended action is: Hold."])
    assert r.exit_code == 2
    assert f"error: {bad}:" in r.output and "parser.vocabulary: the parser cannot read accelerate_hard, " \
        "decelerate_hard, actions of the rule spec" in r.output and str(specs["five"]) in r.output


def test_the_scorer_checks_every_declared_response_parses_back(specs):
    from toolkit.rewards import load_parser

    r = _renderer(specs["five"])
    assert list(r.check_responses(load_parser(specs["dir"] / "rewards_five.yaml"))) == \
        ["accelerate_hard", "accelerate", "hold", "decelerate", "decelerate_hard"]
    shipped = ROOT / "rulespecs" / "rewards.yaml"
    with pytest.raises(ValueError) as exc:       # the shipped reward spec reads the shipped three only
        r.check_responses(load_parser(shipped))
    msg = str(exc.value)
    assert "'accelerate_hard'" in msg and str(specs["five"]) in msg and str(shipped) in msg and "response.j2" in msg


def test_per_class_metrics_over_the_declared_actions():
    from toolkit.evaluate.metrics import classification, table2

    actions = ("speed_up", "keep", "slow_down", "climb")
    m = classification(["keep", "climb", None, "climb"], ["keep", "keep", "climb", "climb"], actions)
    assert m["actions"] == list(actions) and set(m["per_class"]) == set(actions)
    assert m["per_class"]["climb"] == {"precision": 0.5, "recall": 0.5, "f1": 0.5, "support": 2, "predicted": 2}
    assert m["confusion"]["climb"] == {"speed_up": 0, "keep": 0, "slow_down": 0, "climb": 1, "invalid": 1}
    assert m["macro_over"] == ["keep", "climb"]
    tables = table2([{"label": "M", "decoder": "score", "metrics": m, "latency_per_sample_s": 0.01}], "cap")
    assert "| label \\ answer | speed_up | keep | slow_down | climb | invalid |" in tables["md"]
    assert "confusion_climb_invalid" in tables["csv"].splitlines()[0]
    with pytest.raises(ValueError, match="'hold' is not one of the actions"):
        classification(["hold"], ["keep"], actions)
