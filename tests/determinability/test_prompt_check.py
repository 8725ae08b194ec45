"""`toolkit prompts check` (issue 16): the static proof that the prompt determines the label.

Every counterexample here is checked outside the check: both observations are rendered by the
renderer and decided by the engine, so a pair is only accepted when it really shares its prompt
and really differs in its label.
"""

import shutil
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.dataset.build import Plan, prompt_verdict
from toolkit.prompts import load_renderer
from toolkit.prompts.check import check, quantity_of, trace
from toolkit.spec.observation import Observation
from toolkit.spec.source import SpecError

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "experiments" / "datasets" / "default.yaml"
MOVED = {"descriptor_overrides.intruder_distance.edges[1]": 300}
USER = (ROOT / "templates" / "user.j2").read_text()


@pytest.fixture(scope="module")
def plan():
    return Plan(SPEC)


def renderer_with(plan, tmp_path, old: str, new: str):
    """The shipped templates with one edit to user.j2."""
    assert USER.count(old) == 1
    folder = tmp_path / "templates"
    shutil.copytree(ROOT / "templates", folder)
    (folder / "user.j2").write_text(USER.replace(old, new))
    return load_renderer(plan.loaded.descriptors, folder, plan.engine.parameters)


def assert_real_counterexample(plan, renderer, report):
    assert report.status == "counterexample" and report.exit_code == 1
    cx = report.counterexample
    a, b = (Observation.model_validate(o) for o in cx.observations)
    assert renderer.user_prompt(a) == renderer.user_prompt(b) == cx.prompt
    actions = plan.engine.decide(a).action, plan.engine.decide(b).action
    assert actions[0] != actions[1] and actions == cx.actions
    return cx


def test_shipped_spec_is_proven_within_ten_seconds(plan):
    t0 = time.perf_counter()
    report = check(plan.engine, plan.renderer)
    assert time.perf_counter() - t0 < 10
    assert report.status == "proven" and report.exit_code == 0
    assert report.coin.rules == ["near_collision_tie_go", "near_collision_tie_yield"]
    assert 0 < report.coin.coin < report.coin.sampled  # the designed ambiguity: reported, and rare
    assert report.verdict()["status"] == "proven"


def test_what_the_prompt_shows_is_traced_from_the_template(plan):
    shown = trace(plan.renderer)
    assert shown.count
    assert set(shown.raw) == {(None, "next_wpt_type"), (0, "ahead"), (0, "same_route"), (1, "ahead"),
                              (1, "same_route")}
    assert ("waypoint_distance", None) in shown.described and ("intruder_distance", 1) in shown.described
    assert ("accel_headroom", None) in shown.described and ("time_to_collision", 0) in shown.described


def test_an_edge_off_its_threshold_gives_a_real_counterexample_and_names_the_edge():
    plan = Plan(SPEC, MOVED)
    report = check(plan.engine, plan.renderer)
    cx = assert_real_counterexample(plan, plan.renderer, report)
    assert all(len(o["intruders"]) <= 1 for o in cx.observations)  # short: the fewest intruders it needs
    assert cx.suggestions == ["feature `threat` compares `i.distance_m` with `safe_distance_m`; descriptor "
                              "`intruder_distance` (quantity `intruder.distance_m`) has no edge at "
                              "safe_distance_m = 400 (its edges: collision_distance_m = 150, 300, "
                              "2 * safe_distance_m = 800)"]


def test_the_same_speed_point_is_needed_by_the_tie_break():
    plan = Plan(SPEC, {"descriptor_overrides.intruder_relative_speed.points": {}})
    cx = assert_real_counterexample(plan, plan.renderer, check(plan.engine, plan.renderer))
    assert cx.suggestions == ["rule `near_collision_tie_go` compares `speed_advantage` with `0`; descriptor "
                              "`intruder_relative_speed` (quantity `intruder.speed_mps - ownship.speed_mps`) has no "
                              "point at 0 (its edges: -10, -3, 0, 3, 10)"]


def test_a_template_that_drops_a_field_a_rule_reads_is_caught(plan, tmp_path):
    renderer = renderer_with(plan, tmp_path, ", on {{ 'the same route' if i.same_route else "
                             "'a different route converging on the same waypoint' }}", "")
    report = check(plan.engine, renderer)
    cx = assert_real_counterexample(plan, renderer, report)
    assert any("same_route" in s and "does not show" in s for s in cx.suggestions), cx.suggestions


def test_a_template_that_renders_the_raw_number_is_proven(plan, tmp_path):
    renderer = renderer_with(plan, tmp_path, "{{ i.distance_m | describe('intruder_distance') }}",
                             "{{ i.distance_m }} m")
    shown = trace(renderer)
    assert (0, "distance_m") in shown.raw and ("intruder_distance", 0) not in shown.described
    assert check(plan.engine, renderer).status == "proven"


def test_a_number_the_template_only_compares_shows_nothing(plan, tmp_path):
    """An `if` on a number is not taken for the number (the proof never assumes more is shown);
    the pair found where it matters is refused as one the check cannot follow."""
    renderer = renderer_with(plan, tmp_path, "{{ i.distance_m | describe('intruder_distance') }}",
                             "{{ 'close' if i.distance_m < 400 else 'far' }}")
    shown = trace(renderer)
    assert not any(name == "distance_m" for _, name in shown.raw)
    assert (0, "distance_m") in shown.opaque
    with pytest.raises(SpecError, match=r"user.j2: the user template uses intruders\[0\].distance_m"):
        check(plan.engine, renderer)


def test_describe_of_another_value_than_the_quantity_is_refused(plan, tmp_path):
    renderer = renderer_with(plan, tmp_path, "(i.speed_mps - ownship.speed_mps) | describe",
                             "(ownship.speed_mps - i.speed_mps) | describe")
    with pytest.raises(SpecError, match=r"user.j2: describe\('intruder_relative_speed'\) of intruders\[0\] is "
                                        r"passed .*quantity `intruder.speed_mps - ownship.speed_mps`"):
        trace(renderer)


def test_a_build_refuses_an_undetermined_spec_unless_allowed(capsys):
    plan = Plan(SPEC, MOVED)
    with pytest.raises(SpecError, match="not proven to determine the labels .*--allow-undetermined"):
        prompt_verdict(plan)
    verdict = prompt_verdict(plan, allow_undetermined=True)
    assert verdict["status"] == "counterexample" and verdict["suggestions"]
    assert "warning:" in capsys.readouterr().err


@pytest.mark.parametrize("args, code", [([], 0), (["--set", "descriptor_overrides.intruder_distance.edges[1]=300"], 1),
                                        (["--timeout", "0.001"], 3)])
def test_cli_exit_codes(args, code):
    result = CliRunner().invoke(app, ["prompts", "check", str(SPEC), *args])
    assert result.exit_code == code, result.output
    assert {0: "proven:", 1: "counterexample:", 3: "unknown:"}[code] in result.output


def test_an_edge_is_any_arithmetic_over_parameters_and_moves_with_them(tmp_path):
    """The issue's case: an edge that is a product of two parameters, which the old regex refused;
    overriding a parameter moves it."""
    from toolkit.spec.descriptors import load_descriptors

    path = tmp_path / "d.yaml"
    path.write_text("descriptors:\n  ttc:\n    quantity: intruder.time_to_collision_s\n    unit: s\n"
                    "    closed: right\n    edges: [ttc_horizon_decisions * decision_interval_s, 100]\n"
                    "    labels: [soon, later, much later]\n    points: {horizon_s / 2: halfway}\n"
                    "    missing: never\n")
    params = {"ttc_horizon_decisions": 6, "decision_interval_s": 2.5, "horizon_s": 30}
    d = load_descriptors(path, params)["ttc"]
    assert d.edges == (15.0, 100.0) and d.points == ((15.0, "halfway"),)
    assert load_descriptors(path, {**params, "ttc_horizon_decisions": 8})["ttc"].edges == (20.0, 100.0)
    obs = Observation.model_validate({**Plan(SPEC).engine.compiled.examples[0][1].model_dump()})
    assert quantity_of(d, obs, 0) == 116.05 and quantity_of(d, obs, 1) is None  # the engine's missing value
