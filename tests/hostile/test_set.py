"""The one `--set` grammar (toolkit.spec.source) on every file kind, and `--param` on every command
that loads a rule spec: keys walked through the spec model, values read as bounded YAML."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.spec.dataset import load_dataset_spec
from toolkit.spec.descriptors import load_descriptors
from toolkit.spec.evaluation import load_evaluation
from toolkit.spec.experiment import load_experiment
from toolkit.rewards.spec import load_rewardspec
from toolkit.spec.rules import load_rulespec
from toolkit.spec.scenario import load_scenario
from toolkit.spec.source import SpecError, parse_overrides, parse_yaml, set_overrides
from toolkit.spec.source import validate as validate_source

ROOT = Path(__file__).resolve().parents[2]
RULES = ROOT / "rulespecs" / "deconfliction.yaml"
DESCRIPTORS = ROOT / "rulespecs" / "descriptors.yaml"
REWARDS = ROOT / "rulespecs" / "rewards.yaml"
DATASET = ROOT / "experiments" / "datasets" / "default.yaml"
SCENARIO = ROOT / "experiments" / "scenarios" / "A.yaml"
EXPERIMENT = ROOT / "experiments" / "sft_tiny_cpu.yaml"
runner = CliRunner()


def error(fn, *args) -> str:
    with pytest.raises(SpecError) as exc:
        fn(*args)
    return str(exc.value)


# -- values -------------------------------------------------------------------------------------
def test_values_are_yaml_scalars_and_flow_collections():
    assert parse_overrides(["a=1", "b=1.5", "c=1e-3", "d=true", "e=null", "f=x y", "g=[1, 2]", "h={k: v}", "i="]) == \
        {"a": 1, "b": 1.5, "c": 1e-3, "d": True, "e": None, "f": "x y", "g": [1, 2], "h": {"k": "v"}, "i": ""}


@pytest.mark.parametrize("item, says", [
    ("x=[", "--set x: bad value '[': malformed YAML"),
    ("x=.nan", "not a finite number"),
    ("x=-.inf", "not a finite number"),
    ("x=1e999", "not a finite number"),
    ("x=!foo 1", "is not allowed"),
    ("x=[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[", "nesting deeper than"),
    ("x", "--set expects KEY=VALUE"),
    ("=1", "--set expects KEY=VALUE"),
    ("a..b=1", "a key is NAME, then .NAME or [INDEX] parts"),
    ("a[-1]=1", "a key is NAME, then .NAME or [INDEX] parts"),
])
def test_bad_items_are_errors_naming_the_file(item, says):
    msg = error(parse_overrides, [item], "spec.yaml")
    assert msg.startswith("spec.yaml: ") and says in msg, msg


def test_a_value_is_bounded_like_a_file():
    assert "longer than" in error(parse_overrides, ["x=" + "a" * 70_000], "spec.yaml")


# -- keys, against each kind's model --------------------------------------------------------------
def test_rule_spec_default_section_is_parameters():
    spec = load_rulespec(RULES, {"safe_distance_m": 800, "parameters.collision_distance_m": 120,
                                 "rules[0].description": "changed"})
    assert spec.parameters["safe_distance_m"] == 800 and spec.parameters["collision_distance_m"] == 120
    assert spec.spec.rules[0].description == "changed"
    msg = error(load_rulespec, RULES, {"safe_distanse_m": 800})
    assert "parameters: --set safe_distanse_m: no such field (did you mean 'safe_distance_m'?); valid: " \
           "safe_distance_m, collision_distance_m, decision_interval_s" in msg
    assert msg.startswith(f"{RULES}:")
    assert "no such field (rules has 11 items)" in error(load_rulespec, RULES, {"rules[11].then": "hold"})


@pytest.mark.parametrize("value, says", [
    (".nan", "not a finite number"), ("1e10", "less than or equal to 1000000000"), ("far", "must be a number")])
def test_rule_parameter_values_are_checked_and_marked_as_set(value, says):
    msg = error(lambda: load_rulespec(RULES, parse_overrides([f"safe_distance_m={value}"], RULES)))
    assert says in msg
    if value != ".nan":  # the NaN is refused while parsing, before any field is set
        assert msg.endswith("(set by --set)") and "parameters.safe_distance_m.value" in msg


def test_experiment_default_section_is_trainer_and_omitted_fields_are_created():
    loaded = load_experiment(EXPERIMENT, {"max_steps": 5, "model.tiny.seed": 3, "trainer.new_key": "x",
                                          "evaluation.max_samples": 7})
    assert loaded.exp.trainer["max_steps"] == 5 and loaded.exp.trainer["new_key"] == "x"
    assert loaded.exp.model.tiny.seed == 3 and loaded.exp.evaluation.max_samples == 7
    assert ("evaluation", "max_samples") in loaded.source.overridden
    msg = error(load_experiment, EXPERIMENT, {"evaluation.max_sample": 7})
    assert "evaluation: --set evaluation.max_sample: no such field (did you mean 'max_samples'?)" in msg
    assert "trainer.max_steps: Input should be a valid integer" in error(load_experiment, EXPERIMENT,
                                                                         {"max_steps": "abc"})
    assert "less than or equal to 10000000" in error(load_experiment, EXPERIMENT, {"max_steps": 10**400})


def test_a_field_the_file_omits_is_set(tmp_path):
    """`evaluation` is absent from this experiment; --set creates it with the one field."""
    text = EXPERIMENT.read_text()
    head, _, tail = text.partition("evaluation:")
    rest = tail.split("\noutput_dir:", 1)[1]
    exp = tmp_path / "exp.yaml"
    exp.write_text((head + "output_dir:" + rest).replace("../", str(ROOT) + "/"))
    assert "evaluation:" not in exp.read_text()
    loaded = load_experiment(exp, {"evaluation.split": None})
    assert loaded.exp.evaluation.split is None and loaded.exp.evaluation.batch_size == 32


def test_reward_spec_names_components_and_their_params():
    spec = load_rewardspec(REWARDS, {"format.weight": 2, "format.gamma": 3, "components[1].weight": 0.5,
                                     "parser.aliases": {"maintain": "hold"}})
    weights = {c.name: c.weight for c in spec.spec.components}
    assert weights["format"] == 2 and weights["action"] == 0.5
    assert spec.spec.components[0].params["gamma"] == 3 and spec.parser("Maintain.") == "hold"
    assert "components: --set formt.weight: no such field (did you mean 'format'?); valid: format, action, " \
           "safety" in error(load_rewardspec, REWARDS, {"formt.weight": 1})
    assert "components[0].weight: Input should be less than or equal to 1000000" in \
        error(load_rewardspec, REWARDS, {"format.weight": 1e7})


def test_descriptor_default_section_and_new_fields():
    d = load_descriptors(DESCRIPTORS, {"safe_distance_m": 400, "collision_distance_m": 150, "decision_interval_s": 5},
                         {"intruder_distance.edges[1]": 300, "descriptors.intruder_distance.missing": "unknown"})
    assert d["intruder_distance"].edges[1] == 300 and d.describe("intruder_distance", None) == "unknown"


def test_dataset_open_mappings_and_override_maps():
    loaded = load_dataset_spec(DATASET, {"rule_parameters.safe_distance_m": 500, "episodes": 3,
                                         "descriptor_overrides.intruder_distance.edges[1]": 300})
    s = loaded.spec
    assert s.rule_parameters == {"safe_distance_m": 500} and s.episodes == 3
    assert s.descriptor_overrides == {"intruder_distance.edges[1]": 300}
    assert "valid: name, description, scenario, episodes" in error(load_dataset_spec, DATASET, {"episods": 3})
    assert "less than or equal to 100000" in error(load_dataset_spec, DATASET, {"episodes": 200_000_000})
    assert "record: --set record.evry: no such field (did you mean 'every'?)" in \
        error(load_dataset_spec, DATASET, {"record.evry": 2})
    assert "splits: --set splits[0]: no such field; valid: train, validation, test" in \
        error(load_dataset_spec, DATASET, {"splits[0]": 1})


def test_scenario_overrides_reach_their_file_through_its_model():
    s = load_scenario(SCENARIO, {"sim.nmac_horizontal_m": 120, "agents.X.max_speed_mps": 40,
                                 "agents.configurations.Y.accel_mps2": 1.5, "traffic.per_route": 3})
    assert s.sim.nmac_horizontal_m.value == 120 and s.configurations["X"].max_speed_mps == 40
    assert s.configurations["Y"].accel_mps2 == 1.5 and s.traffic.per_route == 3
    msg = error(load_scenario, SCENARIO, {"agents.Z.max_speed_mps": 40})
    assert "agents.yaml" in msg and "configurations: --set Z.max_speed_mps: no such field; valid: X, Y" in msg
    msg = error(load_scenario, SCENARIO, {"sim.dt": 0.5})
    assert "sim.yaml" in msg and "(did you mean 'dt_s'?)" in msg


def test_evaluation_scenario_overrides_keep_dotted_keys(tmp_path):
    spec = tmp_path / "eval.yaml"
    spec.write_text("name: e\nmodels: [rules]\noutput_dir: out\n")
    loaded = load_evaluation(spec, {"scenario_overrides.traffic.per_route": 2, "episodes": 3})
    assert loaded.spec.scenario_overrides == {"traffic.per_route": 2} and loaded.spec.episodes == 3


def test_a_set_on_a_scalar_or_list_with_a_name():
    source = parse_yaml("name: x\nrules: [{id: a, when: 'true', then: hold}]\n", "s.yaml")
    from toolkit.spec.rules import RuleSpec
    with pytest.raises(SpecError, match=r"s.yaml:1: name: --set name.x: name is str, not a mapping or list"):
        set_overrides(source, {"name.x": 1}, RuleSpec)
    set_overrides(source, {"rules[0].then": "decelerate"}, RuleSpec)
    assert validate_source(RuleSpec, source).rules[0].then == "decelerate"


# -- --param: one spelling for rule parameters -----------------------------------------------------
def _run(args: list[str]):
    result = runner.invoke(app, args)
    return result.exit_code, result.output


def test_param_on_rules_commands_equals_set():
    by_set = _run(["rules", "test", str(RULES), "--set", "safe_distance_m=800"])
    by_param = _run(["rules", "test", str(RULES), "--param", "safe_distance_m=800"])
    assert by_set == by_param and by_set[0] == 1  # the examples assume 400 m
    code, out = _run(["rules", "test", str(RULES), "--param", "safe_distanse_m=800"])
    assert code == 2 and "did you mean 'safe_distance_m'?" in out and out.startswith(f"error: {RULES}:")
    code, out = _run(["rules", "test", str(RULES), "--param", "parameters.safe_distance_m=800"])
    assert code == 2 and "--param parameters.safe_distance_m: a rule parameter is a plain NAME" in out


def test_param_on_describe():
    base = ["describe", "intruder_distance", "300", "--descriptors", str(DESCRIPTORS), "--rules", str(RULES)]
    assert _run([*base, "--param", "safe_distance_m=250"]) == _run([*base, "--set", "safe_distance_m=250"])
    assert _run([*base, "--param", "safe_distance_m=250"])[1] != _run(base)[1]


@pytest.mark.parametrize("args", [
    ["simulate", str(SCENARIO), "--param", "safe_distanse_m=800"],
    ["build-dataset", str(DATASET), "--param", "safe_distanse_m=800", "--quiet"],
])
def test_param_typos_fail_before_any_simulation(tmp_path, args):
    code, out = _run([*args, *(["--out", str(tmp_path / "o")] if args[0] == "build-dataset" else [])])
    assert code == 2 and out.startswith(f"error: {RULES}:") and "did you mean 'safe_distance_m'?" in out, out
    assert not (tmp_path / "o").exists()


def test_relabel_param_is_checked_and_set_is_refused_with_a_hint(tmp_path):
    from tests.hostile.test_data import make_dataset, tree

    dataset = make_dataset(tmp_path / "ds")
    before = tree(dataset)
    code, out = _run(["relabel", str(dataset), "--set", "safe_distance_m=800"])
    assert code == 2 and out == f"error: {dataset}: relabel reads no spec file to --set; rule parameters are " \
                                "--param NAME=VALUE\n"
    code, out = _run(["relabel", str(dataset), "--param", "safe_distanse_m=800"])
    assert code == 2 and "did you mean 'safe_distance_m'?" in out
    code, out = _run(["relabel", str(dataset), "--param", "safe_distance_m=.nan"])
    assert code == 2 and "not a finite number" in out
    assert tree(dataset) == before


def test_param_on_rules_diff_sets_new_only():
    by_set = _run(["rules", "diff", str(RULES), str(RULES), "--set", "safe_distance_m=500"])
    by_param = _run(["rules", "diff", str(RULES), str(RULES), "--param", "safe_distance_m=500"])
    assert by_set[0] == by_param[0] == 1  # witnesses are the solver's: compare the declared change only
    assert all("| parameter | safe_distance_m | `400` | `500` |" in out for _, out in (by_set, by_param))
