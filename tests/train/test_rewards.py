"""The reward spec: hand-worked values of the paper's formula, the parser, TRL's calling
convention, the rule-consistency kind, and file/line errors for bad specs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.rewards import compile_rewards
from toolkit.spec.observation import Observation
from toolkit.spec.source import SpecError

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "rulespecs" / "rewards.yaml"
RULES = ROOT / "rulespecs" / "deconfliction.yaml"
T = "The recommended action is: Hold."          # 32 characters


@pytest.fixture(scope="module")
def rewards():
    return compile_rewards(SPEC)


def write_spec(tmp_path: Path, text: str) -> Path:
    (tmp_path / "deconfliction.yaml").write_text(RULES.read_text())
    p = tmp_path / "rewards.yaml"
    p.write_text(text)
    return p


def line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if needle in line)


def scored(rewards, completion, **row):
    r = rewards.score([{"role": "assistant", "content": completion}], target=T, action="hold", **row)
    return {k: v["value"] for k, v in r["components"].items()}, r["total"]


# Levenshtein distances worked by hand against T (gamma = 2 in the shipped spec):
#   exact                      d = 0,  max = 32: (1 - 0/32)^2 = 1
#   "... Accelerate." (38)     d = 9 ("Ho"->"Acce": 2 subs + 2 ins; keep "l"; "d"->"erate": 1 sub + 4 ins)
#                                      (1 - 9/38)^2 = (29/38)^2
#   "... is: .Hold" reordered  d = 2 (insert "." before H, delete the final "."): (30/32)^2
#   "... is:" truncated (26)   d = 6 (delete " Hold."): (26/32)^2
#   ""                         d = 32: 0
#   "... Hold. Accelerate."    d = 12 (insert " Accelerate."), max = 44: (32/44)^2
#   "the ... is: hold." lower  d = 2 (T->t, H->h): (30/32)^2
CASES = [
    ("exact", T, 1.0, 0.5),
    ("wrong action", "The recommended action is: Accelerate.", (29 / 38) ** 2, -0.5),
    ("reordered", "The recommended action is: .Hold", (30 / 32) ** 2, 0.5),
    ("truncated", "The recommended action is:", (26 / 32) ** 2, -0.5),
    ("empty", "", 0.0, -0.5),
    ("two actions", "The recommended action is: Hold. Accelerate.", (32 / 44) ** 2, -0.5),
    ("lower case", "the recommended action is: hold.", (30 / 32) ** 2, 0.5),
]


@pytest.mark.parametrize("name, completion, fmt, act", CASES, ids=[c[0] for c in CASES])
def test_hand_worked(rewards, name, completion, fmt, act):
    values, total = scored(rewards, completion)
    assert values["format"] == pytest.approx(fmt, abs=1e-12)
    assert values["action"] == pytest.approx(act, abs=1e-12)
    assert values["safety"] is None                     # no observation given
    assert total == pytest.approx(1.0 * fmt + 1.0 * act + 0.0, abs=1e-12)


def test_empty_against_empty_is_identical(rewards):
    f = rewards.funcs[rewards.names.index("format")]
    assert f(prompts=[""], completions=[""], target=[""]) == [1.0]


def test_parser(rewards):
    p = rewards.parser
    assert p("The recommended action is: DECELERATE.") == "decelerate"
    assert p("Hold. I repeat: hold.") == "hold"                 # the same action twice is fine
    assert p("Accelerate, no, decelerate") is None              # two different actions: unparseable
    assert p("holding pattern, accelerated") is None            # whole words only
    assert p("") is None
    assert p.vocabulary == ["accelerate", "hold", "decelerate"]  # the rule spec's `actions`
    assert p.responses(T) == {"accelerate": "The recommended action is: Accelerate.", "hold": T,
                              "decelerate": "The recommended action is: Decelerate."}


def test_trl_calling_convention(rewards):
    """GRPOTrainer passes prompts, completions, completion_ids and every other column as lists,
    plus trainer_state and log_metric; conversational and plain completions both work."""
    assert rewards.names == ["format", "action", "safety"]
    assert [f.__name__ for f in rewards.funcs] == rewards.names
    assert rewards.weights == [1.0, 1.0, 0.0]
    kwargs = dict(prompts=[[{"role": "user", "content": "x"}]] * 3, completion_ids=[[1], [2], [3]],
                  target=[T] * 3, action=["hold"] * 3, observation=[None] * 3, episode=[0, 0, 0],
                  trainer_state=object(), log_metric=lambda *a, **k: None)
    conv = [[{"role": "assistant", "content": c}] for c in (T, "", "The recommended action is: Decelerate.")]
    plain = [T, "", "The recommended action is: Decelerate."]
    for completions in (conv, plain):
        out = {f.__name__: f(completions=completions, **kwargs) for f in rewards.funcs}
        assert out["action"] == [0.5, -0.5, -0.5]
        assert out["format"][:2] == [1.0, 0.0]
        assert out["safety"] == [None, None, None]


def test_missing_column_is_a_clear_error(rewards):
    with pytest.raises(ValueError, match="needs the dataset column 'target'"):
        rewards.funcs[0](prompts=["p"], completions=["c"], action=["hold"])


def _obs(given: dict) -> str:
    spec = yaml.safe_load(RULES.read_text())["examples"]["defaults"]
    own = {**spec["ownship"], **given.get("ownship", {})}
    intr = [{**spec["intruder"], **i} for i in given.get("intruders", [])]
    return Observation.model_validate({"ownship": own, "intruders": intr}).model_dump_json()


def test_rule_consistency(rewards):
    safety = rewards.funcs[rewards.names.index("safety")]
    # near, a slower drone of another route at 120 m (the tie-break pair: near_collision_faster,
    # accelerate, fires) and one ahead on the same route at 300 m: near_threat_ahead_same_route
    # (decelerate) comes first in Appendix A's order and decides
    both = _obs({"ownship": {"dist_to_next_wpt_m": 300, "speed_mps": 30},
                 "intruders": [{"distance_m": 120, "speed_mps": 25, "same_route": False, "route_id": "R2"},
                               {"id": "C01", "distance_m": 300}]})
    # near, clear, at 44 m/s: near_clear says accelerate, the speed-limit override makes it hold
    limit = _obs({"ownship": {"dist_to_next_wpt_m": 100, "speed_mps": 44}})
    comps = ["The recommended action is: Accelerate.", "The recommended action is: Decelerate.",
             "The recommended action is: Hold.", "Accelerate or hold"]
    assert safety(completions=comps, observation=[both] * 4) == [0.0, 0.5, -0.5, -0.5]
    #   decelerate: the rule's action; accelerate: another firing rule's (admissible); hold: no rule
    assert safety(completions=comps, observation=[limit] * 4) == [-0.5, -0.5, 0.5, -0.5]
    #   accelerate: the override forbids it; decelerate: no firing rule; hold: the final action


def test_new_component_from_existing_kinds(tmp_path):
    text = SPEC.read_text() + ("  - name: format_strict\n    kind: format\n    weight: 0.5\n"
                               "    params: {gamma: 4}\n")
    r = compile_rewards(write_spec(tmp_path, text))
    assert r.names[-1] == "format_strict" and r.weights[-1] == 0.5
    values = r.score("The recommended action is: Accelerate.", target=T, action="hold")["components"]
    assert values["format_strict"]["value"] == pytest.approx((29 / 38) ** 4)


@pytest.mark.parametrize("old, new, needle, message", [
    ("weight: 1.0                     # lambda_a", "weight: high", "weight: high",
     "components[1].weight: must be a number (got 'high')"),
    ("weight: 1.0                     # lambda_f", "weight: true", "weight: true",
     "components[0].weight: must be a number"),
    ("params: {gamma: 2.0}", "params: {gamma: 0.5}", "gamma: 0.5", "components[0].params.gamma: "),
    ("params: {offset: 0.5}", "params: {ofset: 0.5}", "ofset", "components[1].params.ofset: unknown field"),
    ("kind: action", "kind: acton", "kind: acton", "components[1].kind: unknown kind 'acton'"),
    ("pattern: '\\b(?P<action>{actions})\\b'", "pattern: '(unclosed {actions}'", "pattern:",
     "parser.pattern: not a valid regex"),
])
def test_bad_spec_names_file_line_field(tmp_path, old, new, needle, message):
    text = SPEC.read_text()
    assert old in text
    text = text.replace(old, new, 1)
    p = write_spec(tmp_path, text)
    with pytest.raises(SpecError) as exc:
        compile_rewards(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}:{line_of(text, needle)}: "), msg
    assert message in msg


def test_cli_reward():
    runner = CliRunner()
    res = runner.invoke(app, ["reward", str(SPEC), "--completion", "The recommended action is: Accelerate.",
                              "--target", T])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0].split()[:3] == ["format", "format", f"{(29 / 38) ** 2:.4f}"]
    assert lines[1].split()[:3] == ["action", "action", "-0.5000"]
    assert lines[3].split() == ["total", f"{(29 / 38) ** 2 - 0.5:.4f}"]
    obs = _obs({"ownship": {"dist_to_next_wpt_m": 100, "speed_mps": 44}})
    res = runner.invoke(app, ["reward", str(SPEC), "-c", T, "-t", T, "--observation", obs, "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["components"]["safety"]["value"] == 0.5 and out["total"] == 1.5
    res = runner.invoke(app, ["reward", str(SPEC), "-c", T, "-t", T, "--set", "action.weight=oops"])
    assert res.exit_code == 2 and "weight: must be a number" in res.output
