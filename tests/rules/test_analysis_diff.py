"""`rules diff OLD NEW`: semantic differences with witnesses both engines decide as reported."""

import csv
import io
import json

import pytest
import yaml
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.rules import load_engine
from toolkit.rules.diff import NONE, diff
from toolkit.spec.observation import Observation

runner = CliRunner()


def variant(tmp_path, default_spec, name, edit):
    doc = yaml.safe_load(default_spec.read_text())
    edit(doc)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def decided(path, witness):
    """(action, rule id) of the witness under both engines, which must agree."""
    obs = Observation.model_validate(witness)
    native, durable = load_engine(path).decide(obs), load_engine(path, engine="durable").decide(obs)
    assert native == durable, witness
    return native


def assert_witnesses(report, old, new):
    assert report.differences
    for d in report.differences:
        before, after = decided(old, d.witness), decided(new, d.witness)
        assert (before.action, before.rule_id, before.override_id) == (d.old_action, d.old_rule, d.old_override)
        assert (after.action, after.rule_id, after.override_id) == (d.new_action, d.new_rule, d.new_override)


def test_a_spec_against_itself_is_empty(default_spec):
    engine = load_engine(default_spec)
    report = diff(engine, load_engine(default_spec))
    assert report.differences == [] and report.changes == [] and report.exit_code == 0
    r = runner.invoke(app, ["rules", "diff", str(default_spec), str(default_spec)])
    assert r.exit_code == 0 and "No observation is decided differently" in r.output


def test_a_changed_threshold_is_found_and_named(tmp_path, default_spec):
    new = variant(tmp_path, default_spec, "wider",
                  lambda d: d["parameters"]["collision_distance_m"].update(value=200))
    report = diff(load_engine(default_spec), load_engine(new))
    assert_witnesses(report, default_spec, new)
    assert [(c.kind, c.name, c.old, c.new) for c in report.changes] == [
        ("parameter", "collision_distance_m", "150", "200")]
    for d in report.differences:  # every difference lies in the band the new threshold adds
        assert 150 < d.witness["intruders"][0]["distance_m"] <= 200
        assert "intruders[0].distance_m <= collision_distance_m: F -> T" in d.parting
    r = runner.invoke(app, ["rules", "diff", str(default_spec), str(new), "--format", "json"])
    assert r.exit_code == 1
    assert len(json.loads(r.output)["differences"]) == len(report.differences)


def test_a_reordered_rule_is_found(tmp_path, default_spec):
    """The collision tie-break moved to the head of the near set wins over the traffic-ahead
    rules where both hold (a tie-break pair with a second drone ahead within the safe distance)."""
    ids = [r["id"] for r in yaml.safe_load(default_spec.read_text())["rules"]]
    head = ids.index("near_threat_ahead_same_route")

    def move(doc):
        rules = doc["rules"]
        faster = next(r for r in rules if r["id"] == "near_collision_faster")
        rules.remove(faster)
        rules.insert(head, faster)
    new = variant(tmp_path, default_spec, "reordered", move)
    report = diff(load_engine(default_spec), load_engine(new))
    assert_witnesses(report, default_spec, new)
    assert {d.new_rule for d in report.differences} == {"near_collision_faster"}
    assert {d.old_rule for d in report.differences} <= {"near_threat_ahead_same_route", "near_threat_ahead_other_route"}
    assert ("decelerate", "accelerate") in {(d.old_action, d.new_action) for d in report.differences}
    assert ("rule", "near_collision_faster (position)", str(ids.index("near_collision_faster") + 1), str(head + 1)) in \
        [(c.kind, c.name, c.old, c.new) for c in report.changes]
    r = runner.invoke(app, ["rules", "diff", str(default_spec), str(new), "--format", "csv"])
    rows = list(csv.DictReader(io.StringIO(r.output)))
    assert r.exit_code == 1 and {row["kind"] for row in rows} >= {"decision", "rule"}


def test_different_action_sets_are_diffed_over_the_union(tmp_path, default_spec):
    def no_accelerate(doc):
        doc["actions"] = ["hold", "decelerate"]
        for r in doc["rules"]:
            if r["then"] == "accelerate":
                r["then"] = "hold"
        doc["overrides"][0]["when"] = ("action == 'decelerate' and ownship.speed_mps - ownship.accel_mps2 * "
                                       "decision_interval_s < ownship.min_speed_mps")
        doc["examples"]["cases"] = []
    new = variant(tmp_path, default_spec, "cautious", no_accelerate)
    report = diff(load_engine(default_spec), load_engine(new))
    assert_witnesses(report, default_spec, new)
    assert {(d.old_action, d.new_action) for d in report.differences} == {("accelerate", "hold")}
    assert ("actions", "actions") in [(c.kind, c.name) for c in report.changes]


def test_a_gap_is_a_difference(tmp_path, default_spec):
    def drop_threat_behind(doc):  # the rule, and its example
        doc["rules"] = [r for r in doc["rules"] if r["id"] != "far_threat_behind"]
        doc["examples"]["cases"] = [c for c in doc["examples"]["cases"] if c.get("rule") != "far_threat_behind"]
    new = variant(tmp_path, default_spec, "gap", drop_threat_behind)
    report = diff(load_engine(default_spec), load_engine(new))
    # accelerate, or hold where the speed limit overrides it
    assert {(d.old_action, d.new_action) for d in report.differences} == {("accelerate", NONE), ("hold", NONE)}
    for d in report.differences:
        assert decided(default_spec, d.witness).rule_id == "far_threat_behind" == d.old_rule
        assert load_engine(new).hits(Observation.model_validate(d.witness)) == [] and d.new_rule is None


@pytest.mark.parametrize("flag", [["--set", "safe_distance_m=500"]])
def test_set_applies_to_new(default_spec, flag):
    r = runner.invoke(app, ["rules", "diff", str(default_spec), str(default_spec), *flag])
    assert r.exit_code == 1 and "| parameter | safe_distance_m | `400` | `500` |" in r.output
