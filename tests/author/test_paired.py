"""Fleet A/B in closed loop: paired traffic draws and the paired comparison (issue 13 point 3)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from tests.sim.conftest import write_scenario
from toolkit.cli import app
from toolkit.evaluate.closed_loop import ALL_AGENTS, evaluate_closed_loop, parse_llm_agents
from toolkit.evaluate.models import resolve_models
from toolkit.evaluate.paired import bootstrap_ci, compare, markdown, paired_comparison

VOLATILE = {"model", "pid", "wall_s", "policy_seconds", "attempts", "model_index"}


def _record(episode, nmacs, sr, time_s, **extra):
    return {"scenario": "S", "episode": episode, "seed": 100 + episode, "traffic": f"t{episode}",
            "llm_setting": ALL_AGENTS, "llm_ids": ["A01"], "nmac_all": nmacs, "success_rate": sr,
            "mean_flight_time_s": time_s, **extra}


def test_bootstrap_interval_is_seeded_and_brackets_the_mean():
    diffs = [1.0, 2.0, 3.0, 4.0, 10.0]
    lo, hi = bootstrap_ci(diffs, seed=0)
    assert (lo, hi) == bootstrap_ci(diffs, seed=0)
    assert lo < np.mean(diffs) < hi and min(diffs) <= lo and hi <= max(diffs)
    assert bootstrap_ci([2.5, 2.5, 2.5], seed=3) == (2.5, 2.5)


def test_differences_are_paired_by_episode():
    a = [_record(0, 1, 1.0, 300.0), _record(1, 5, 0.5, 360.0), _record(2, 0, 0.0, None)]
    b = [_record(1, 2, 1.0, 240.0), _record(0, 3, 0.5, 420.0), _record(2, 0, 1.0, 300.0)]
    c = compare(a, b, seed=0)
    assert c["episodes_paired"] == 3
    assert c["nmac_all"]["mean"] == pytest.approx(((3 - 1) + (2 - 5) + 0) / 3)
    assert c["success_rate"]["mean"] == pytest.approx((-0.5 + 0.5 + 1.0) / 3)
    assert c["mean_flight_time_s"]["pairs"] == 2          # episode 2 has no successful agent under A
    assert c["mean_flight_time_s"]["mean"] == pytest.approx(((420 - 300) + (240 - 360)) / 2 / 60)


def test_failed_or_differently_drawn_episodes_are_not_paired():
    a = [_record(0, 1, 1.0, 300.0), _record(1, 1, 1.0, 300.0), _record(2, 1, 1.0, 300.0)]
    b = [_record(0, 2, 1.0, 300.0), _record(1, 9, 1.0, 300.0, traffic="other"), {**_record(2, 0, 1.0, 1.0),
                                                                                  "error": "boom"}]
    c = compare(a, b, seed=0)
    assert (c["episodes_paired"], c["episodes_unpaired"]) == (1, 1)
    assert c["nmac_all"]["mean"] == 1


def test_models_with_different_seat_settings_are_never_paired():
    recs = ([{**_record(e, 1, 1.0, 300.0), "model": "A", "llm_setting": 10} for e in range(2)]
            + [{**_record(e, 2, 1.0, 300.0), "model": "B", "llm_setting": ALL_AGENTS} for e in range(2)]
            + [{**_record(e, 4, 1.0, 300.0), "model": "C", "llm_setting": ALL_AGENTS} for e in range(2)]
            + [{**_record(e, 1, 1.0, 300.0), "model": "D", "llm_setting": 10} for e in range(2)])
    out = paired_comparison(recs, ["A", "B", "C", "D"], {"A": 10, "B": ALL_AGENTS, "C": ALL_AGENTS, "D": 10}, 0)
    assert {m: c["against"] for m, c in out["S"].items()} == {"C": "B", "D": "A"}
    assert out["S"]["C"]["nmac_all"]["mean"] == 2 and out["S"]["D"]["nmac_all"]["mean"] == 0
    # records whose seat setting differs are refused even when asked to pair them
    assert compare(recs[:2], recs[2:4], seed=0)["episodes_paired"] == 0


def test_llm_agents_setting():
    assert parse_llm_agents("all") == ALL_AGENTS and parse_llm_agents("7") == 7
    for bad in ("0", "some", "1001"):
        with pytest.raises(ValueError, match="--llm-agents"):
            parse_llm_agents(bad)


@pytest.fixture(scope="module")
def fleet_ab(tmp_path_factory):
    """One short fleet A/B in this process: the shipped spec (A), a copy with a smaller
    collision distance (B) and the shipped spec again (C), every agent flying the model."""
    from tests.conftest import ROOT

    folder = tmp_path_factory.mktemp("fleet")
    scenario = write_scenario(folder, "tiny", pool=("R1", "R2"), per_route=2, window=(0, 60))
    shipped = ROOT / "rulespecs" / "deconfliction.yaml"
    text = shipped.read_text()
    assert "value: 400" in text
    (folder / "new.yaml").write_text(text.replace("value: 400", "value: 150", 1))
    refs = resolve_models([f"A={shipped}", f"B={folder / 'new.yaml'}", f"C={shipped}"])
    result = evaluate_closed_loop(refs, {"tiny": scenario}, episodes=2, llm_agents="all", workers=1,
                                  out=folder / "out", snapshots=False)
    return result, folder / "out"


def test_a_spec_against_itself_flies_identical_episodes_and_differs_by_exactly_zero(fleet_ab):
    result, _ = fleet_ab
    by = {m: [r for r in result.records if r["model"] == m] for m in "ABC"}
    assert all(not r.get("error") for r in result.records)
    for a, c in zip(by["A"], by["C"]):
        assert {k: v for k, v in a.items() if k not in VOLATILE} == {k: v for k, v in c.items() if k not in VOLATILE}
    same = result.paired["tiny"]["C"]
    assert same["against"] == "A" and same["episodes_paired"] == 2
    for key in ("nmac_all", "success_rate"):
        assert same[key]["mean"] == 0 and same[key]["ci"] == [0, 0]


def test_every_agent_flies_the_model_on_the_same_draws(fleet_ab):
    result, _ = fleet_ab
    for e in range(2):
        mine = [r for r in result.records if r["episode"] == e]
        assert len({(r["seed"], r["traffic"]) for r in mine}) == 1         # same spawns for A, B and C
        assert all(r["llm_agents"] == r["agents"] and r["nmac_lr"] == 0 and r["nmac_rr"] == 0 for r in mine)
    assert result.paired["tiny"]["B"]["episodes_paired"] == 2


def test_report_files_say_paired(fleet_ab):
    result, out = fleet_ab
    md = (out / "table3.md").read_text()
    assert "Paired comparison" in md and "paired bootstrap" in md and "| tiny | C | A | 2 |" in md
    assert md.endswith(markdown(result.paired))
    stored = json.loads((out / "closed_loop.json").read_text())
    assert stored["paired"] == json.loads(json.dumps(result.paired)) and stored["llm_agents"] == "all"


def test_cli_rejects_a_bad_seat_setting():
    result = CliRunner().invoke(app, ["evaluate", "closed-loop", "rules", "--scenarios", "A", "--episodes", "1",
                                      "--llm-agents", "most"])
    assert result.exit_code == 2 and "--llm-agents must be a count or 'all'" in result.output
