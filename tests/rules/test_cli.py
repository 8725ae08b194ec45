"""The `toolkit rules` commands, end to end through the typer app."""

import json

from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.rules import load_engine

runner = CliRunner()


def observations_file(tmp_path, spec):
    engine = load_engine(spec)
    p = tmp_path / "obs.jsonl"
    p.write_text("".join(o.model_dump_json() + "\n" for _, o in engine.compiled.examples))
    return p, engine


def test_check_ok_and_finding_exit_codes(tmp_path, default_spec):
    r = runner.invoke(app, ["rules", "check", str(default_spec)])
    assert r.exit_code == 0, r.output
    assert "ok: proved complete" in r.output and "11 rules" in r.output
    bad = tmp_path / "gap.yaml"
    bad.write_text(default_spec.read_text().replace("when: not near and threat and not threat_ahead",
                                                    "when: not near and threat and not threat_ahead and false"))
    r = runner.invoke(app, ["rules", "check", str(bad), "--timeout", "30"])
    assert r.exit_code == 1
    assert "gap: no rule holds" in r.output and "counterexample: " in r.output


def test_test_runs_examples(default_spec):
    n = len(load_engine(default_spec).compiled.examples)
    r = runner.invoke(app, ["rules", "test", str(default_spec)])
    assert r.exit_code == 0 and f"\n{n} passed, 0 failed" in r.output and r.output.count("PASS  ") == n


def test_test_fails_on_a_wrong_expectation(tmp_path, default_spec):
    p = tmp_path / "s.yaml"
    p.write_text(default_spec.read_text().replace("      expect: accelerate\n      rule: far_clear_slow",
                                                  "      expect: hold\n      rule: far_clear_slow"))
    r = runner.invoke(app, ["rules", "test", str(p)])
    assert r.exit_code == 1 and "FAIL  far, clear, below desired speed" in r.output


def test_decide_writes_one_row_per_input_in_order(tmp_path, default_spec):
    obs, engine = observations_file(tmp_path, default_spec)
    out = tmp_path / "d.jsonl"
    for backend in ("native", "durable"):
        r = runner.invoke(app, ["rules", "decide", str(default_spec), "-i", str(obs), "-o", str(out),
                                "--engine", backend])
        assert r.exit_code == 0, r.output
        rows = [json.loads(line) for line in out.read_text().splitlines()]
        assert [(d["action"], d["rule_id"]) for d in rows] == \
            [(d.action, d.rule_id) for d in engine.decide_batch([o for _, o in engine.compiled.examples])]


def test_set_overrides_a_parameter(tmp_path, default_spec):
    obs, _ = observations_file(tmp_path, default_spec)
    base = runner.invoke(app, ["rules", "decide", str(default_spec), "-i", str(obs)]).output.splitlines()
    wide = runner.invoke(app, ["rules", "decide", str(default_spec), "-i", str(obs),
                               "--set", "safe_distance_m=800"]).output.splitlines()
    # the Appendix B record's intruder at 501.82 m becomes a threat ahead
    assert json.loads(base[0])["rule_id"] == "far_clear_cruise"
    assert json.loads(wide[0])["rule_id"] == "far_threat_ahead"


def test_decide_reports_bad_input_line(tmp_path, default_spec):
    obs, _ = observations_file(tmp_path, default_spec)
    lines = obs.read_text().splitlines()
    lines[2] = lines[2].replace('"speed_mps":30.0', '"speed_mps":"fast"', 1)
    obs.write_text("\n".join(lines) + "\n")
    r = runner.invoke(app, ["rules", "decide", str(default_spec), "-i", str(obs)])
    assert r.exit_code == 2
    assert f"{obs}:3: ownship.speed_mps" in r.output


def test_explain_and_schema(tmp_path, default_spec):
    obs, engine = observations_file(tmp_path, default_spec)
    index = next(k for k, (ex, _) in enumerate(engine.compiled.examples) if ex.rule == "speed_limit")
    r = runner.invoke(app, ["rules", "explain", str(default_spec), "-i", str(obs), "--index", str(index)])
    assert r.exit_code == 0
    assert "-> [x] near_clear" in r.output and "overridden by speed_limit to hold" in r.output
    schema = json.loads(runner.invoke(app, ["rules", "schema"]).output)
    assert set(schema["properties"]) == {"ownship", "intruders"}


def test_table_formats(default_spec):
    md = runner.invoke(app, ["rules", "table", str(default_spec)]).output
    assert "| P1 |" in md and "- P1: `ownship.dist_to_next_wpt_m <= safe_distance_m`" in md
    csv = runner.invoke(app, ["rules", "table", str(default_spec), "--format", "csv"]).output
    assert csv.splitlines()[0].endswith("rule,selected,override,action,cell")
