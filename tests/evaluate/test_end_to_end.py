"""Tables 2 and 3 end to end through the CLI: a built dataset, the tiny model (untrained and after a
few SFT steps) and the rule engine as the model; LLMPolicy's batching and decoders."""

import csv
import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.spec.observation import Observation
from toolkit.spec.rules import load_rulespec

ROOT = Path(__file__).resolve().parents[2]
ACTIONS = load_rulespec(ROOT / "rulespecs" / "deconfliction.yaml").actions.names   # the shipped vocabulary
SPEC = ROOT / "experiments" / "datasets" / "default.yaml"
runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from toolkit.dataset.build import build

    out = tmp_path_factory.mktemp("evds") / "ds"
    build(SPEC, {"episodes": 3}, out, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def sft(data, tmp_path_factory) -> Path:
    """A few SFT steps of the tiny experiment: the run folder (base_model/ is the untrained tiny model)."""
    from toolkit.train import train_sft

    out = tmp_path_factory.mktemp("evsft") / "sft"
    train_sft(ROOT / "experiments" / "sft_tiny_cpu.yaml",
              {"dataset.path": str(data), "output_dir": str(out), "max_steps": 12, "logging_steps": 4,
               "save_steps": 1000, "evaluation.split": None})
    assert (out / "adapter" / "adapter_config.json").is_file()
    return out


@pytest.fixture(scope="module")
def policies(sft):
    import torch

    from toolkit.evaluate.models import prompt_setup, resolve_model
    from toolkit.evaluate.policy import LLMPolicy
    from toolkit.rewards import load_parser

    torch.set_num_threads(1)
    ref = resolve_model(str(sft))
    setup = prompt_setup(ref.manifest)
    parser = load_parser(ref.rewards)
    trained = LLMPolicy.load(ref.base, ref.adapter, renderer=setup.renderer(), parser=parser, name="SFT")
    base = LLMPolicy.load(ref.base, None, renderer=setup.renderer(), parser=parser, name="Base")
    return trained, base


def _rows(data: Path, n: int, split: str = "test"):
    import datasets

    ds = datasets.load_from_disk(str(data))[split]
    step = max(1, len(ds) // n)
    return ds.select(range(0, step * n, step))


def _csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# -- the policy ------------------------------------------------------------------------------
def test_prompts_are_the_training_prompts(policies, data):
    trained, _ = policies
    rows = _rows(data, 8)
    for row in rows:
        assert trained.renderer.prompt_messages(Observation.model_validate_json(row["observation"])) == row["prompt"]


@pytest.mark.parametrize("decoder", ["score", "generate"])
def test_batching_equals_one_at_a_time(policies, data, decoder):
    rows = _rows(data, 12)
    obs = [Observation.model_validate_json(o) for o in rows["observation"]]
    for policy in policies:
        policy.decoder = decoder
        policy.reset_counters()
        batched = policy.act(obs)
        single = [policy.act([o])[0] for o in obs]
        assert batched == single, (policy.name, decoder)
        assert set(batched) <= set(ACTIONS)
        c = policy.counters
        assert c.decisions == 2 * len(obs) and c.steps == 1 + len(obs) and c.latency_per_decision_s > 0
        policy.decoder = "score"


def test_shared_prefix_scoring_is_exact(policies, data):
    """The fast scorer (cached system prefix, one row per agent with a block mask) gives the
    log-likelihoods of scoring every full prompt + response sequence."""
    prompts = list(_rows(data, 16)["prompt"])
    for policy in policies:
        fast, full = policy.score(prompts), policy.score_full(prompts)
        assert len(fast) == len(full) == 16
        for f, g in zip(fast, full):
            assert f == pytest.approx(g, abs=1e-3)


def test_constrained_decoder_is_never_invalid(policies, data):
    _, base = policies                          # untrained: its free text is noise
    prompts = list(_rows(data, 40)["prompt"])
    base.decoder = "generate"
    base.reset_counters()
    generated = base.predict(prompts)
    assert base.counters.invalid == sum(a is None for a in generated) > 0     # counted
    obs = [Observation.model_validate_json(o) for o in _rows(data, 40)["observation"]]
    acted = base.act(obs)                                                      # unparseable flies hold
    assert all(a == "hold" for a, g in zip(acted, generated) if g is None)
    base.decoder = "score"
    base.reset_counters()
    scored = base.predict(prompts)
    assert base.counters.invalid == 0 and all(a in ACTIONS for a in scored)


# -- Table 2 ---------------------------------------------------------------------------------
def test_offline_table2(sft, data, tmp_path):
    out = tmp_path / "offline"
    result = runner.invoke(app, ["evaluate", "offline", "rules", f"Base={sft / 'base_model'}", str(sft),
                                 "--dataset", str(data), "--split", "test", "--limit", "120", "--threads", "1",
                                 "--out", str(out)])
    assert result.exit_code == 0, result.output
    for name in ("table2.md", "table2.csv", "table2.tex", "confusion.png", "offline.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    rows = {r["model"]: r for r in _csv(out / "table2.csv")}
    assert set(rows) == {"Rules", "Base", "SFT"}
    assert float(rows["Rules"]["accuracy"]) == 1.0 and float(rows["Rules"]["macro_f1"]) == 1.0
    doc = json.loads((out / "offline.json").read_text())
    import datasets
    from toolkit.evaluate.per_rule import stratified_indices
    test = datasets.load_from_disk(str(data))["test"]
    picked = stratified_indices(test["action"], 120)     # --limit: the seeded stratified sample of rows
    weight: dict[str, int] = {}                          # the shipped default is deduplicated: rows weigh `count`
    for i in picked:
        weight[test[i]["action"]] = weight.get(test[i]["action"], 0) + test[i]["count"]
    samples = sum(weight.values())
    assert samples > 120 and doc["samples"] == samples and doc["scored_rows"] == 120
    for r in doc["rows"]:
        m = r["metrics"]
        assert m["samples"] == samples and m["scored_rows"] == 120 and m["invalid"] == 0   # score decoder
        confusion = m["confusion"]
        assert {y: sum(v.values()) for y, v in confusion.items() if sum(v.values())} == weight
        assert m["accuracy"] == pytest.approx(sum(confusion[a][a] for a in ACTIONS) / samples)
        assert float(rows[r["label"]]["accuracy"]) == pytest.approx(m["accuracy"], abs=1e-5)
        assert r["latency_per_sample_s"] > 0
    assert "\\begin{tabular}" in (out / "table2.tex").read_text()
    assert "| Rules | rules | **100** |" in (out / "table2.md").read_text()


def test_a_run_folder_moved_whole_still_evaluates(sft, data, tmp_path):
    """run.json names a base built inside the run relatively, so a copied or renamed run folder
    is the same model; a relative base that leaves the run folder is refused."""
    import shutil

    from toolkit.evaluate.models import ModelError, resolve_model

    assert json.loads((sft / "run.json").read_text())["base_model"] == "base_model"
    moved = shutil.copytree(sft, tmp_path / "elsewhere" / "renamed")
    ref = resolve_model(str(moved))
    assert Path(ref.base) == moved / "base_model" and Path(ref.adapter) == moved / "adapter"
    out = tmp_path / "offline"
    result = runner.invoke(app, ["evaluate", "offline", str(sft), f"MOVED={moved}", "--dataset", str(data),
                                 "--split", "test", "--limit", "30", "--threads", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    a, b = (r["metrics"] for r in json.loads((out / "offline.json").read_text())["rows"])
    assert a == b
    shutil.copytree(moved / "base_model", tmp_path / "elsewhere" / "outside")
    info = json.loads((moved / "run.json").read_text())
    assert info["base_key"] == json.loads((moved / "base_model" / "tiny_build.json").read_text())["key"]
    for tampered, says in [({"base_model": "../outside"}, "outside the run folder"),
                           ({"base_model": "../../main/runs/x/base_model"}, "outside the run folder"),
                           ({"adapter": "../outside"}, "outside the run folder"),
                           ({"base_model": 5}, "base_model: expected a non-empty string")]:
        (moved / "run.json").write_text(json.dumps({**info, **tampered}))
        with pytest.raises(ModelError, match=says):
            resolve_model(str(moved))
    config = json.loads((moved / "adapter" / "adapter_config.json").read_text())   # as if the old folder were gone
    (moved / "adapter" / "adapter_config.json").write_text(json.dumps({**config, "base_model_name_or_path": "/gone/x"}))
    (moved / "run.json").write_text(json.dumps(info))
    assert Path(resolve_model(str(moved)).base) == moved / "base_model"   # the build key vouches for it
    (moved / "run.json").write_text(json.dumps({**info, "base_key": "another build"}))
    with pytest.raises(ModelError, match="was trained on the base model"):
        resolve_model(str(moved))
    for text, says in [("[]", "expected a JSON object"), ("{nope", "not a readable JSON file")]:
        (moved / "run.json").write_text(text)
        with pytest.raises(ModelError, match=says):
            resolve_model(str(moved))


def test_offline_generate_counts_invalid(sft, data, tmp_path):
    out = tmp_path / "gen"
    result = runner.invoke(app, ["evaluate", "offline", f"Base={sft / 'base_model'}", str(sft), "--dataset",
                                 str(data), "--decoder", "generate", "--limit", "24", "--threads", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = {r["model"]: r for r in _csv(out / "table2.csv")}
    assert float(rows["Base"]["invalid_rate"]) > 0.5
    doc = json.loads((out / "offline.json").read_text())
    confusion = doc["rows"][0]["metrics"]["confusion"]
    assert int(rows["Base"]["confusion_hold_invalid"]) + int(rows["Base"]["confusion_hold_hold"]) <= \
        sum(confusion["hold"].values()) and doc["scored_rows"] == 24


# -- Table 3 and Figure 3 ------------------------------------------------------------------------
def test_closed_loop_table3_from_a_spec(sft, data, tmp_path):
    spec = tmp_path / "eval.yaml"
    spec.write_text(yaml.safe_dump({
        "name": "eval-test", "dataset": str(data), "scenarios": ["A"], "episodes": 1, "llm_agents": 4,
        "scenario_overrides": {"traffic.per_route": 2, "sim.time_cap_s": 700}, "workers": 1, "threads": 1,
        "models": [{"label": "Base", "model": str(sft / "base_model")}, {"label": "SFT", "model": str(sft)}, "rules"],
        "output_dir": str(tmp_path / "eval")}))
    result = runner.invoke(app, ["evaluate", "closed-loop", str(spec)])
    assert result.exit_code == 0, result.output
    out = tmp_path / "eval" / "closed_loop"
    for name in ("table3.md", "table3.csv", "table3.tex", "episodes.jsonl", "closed_loop.json",
                 "snapshot_A_Base.png", "snapshot_A_SFT.png", "snapshot_A_Rules.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [r["model"] for r in records] == ["Base", "SFT", "Rules"]
    assert not any(r.get("error") for r in records)
    assert len({r["seed"] for r in records}) == 1 and len({tuple(r["llm_ids"]) for r in records}) == 1  # paired
    for r in records:
        assert r["agents"] == 10 and r["llm_agents"] == 4 and r["decisions"] > 0
        assert r["nmac_all"] == r["nmac_ll"] + r["nmac_lr"]
        assert r["success_rate"] == pytest.approx(r["llm_successes"] / 4)
    table = {row["model"]: row for row in _csv(out / "table3.csv")}
    for r in records:
        row = table[r["model"]]
        assert float(row["nmac_all_mean"]) == r["nmac_all"] and float(row["nmac_all_std"]) == 0
        assert float(row["sr_mean"]) == pytest.approx(r["success_rate"])
        if r["mean_flight_time_s"] is not None:
            assert float(row["time_min_mean"]) == pytest.approx(r["mean_flight_time_s"] / 60, rel=1e-5)
    assert records[2]["invalid"] == 0 and records[0]["invalid"] == 0            # score decoder

    # the Rules row is computed: the same episode flown directly gives the same numbers
    from toolkit.evaluate.closed_loop import episode_metrics
    from toolkit.sim import RulePolicy, assign_policies, draw_agents, load_scenario, rule_policy, run_episode
    from toolkit.rules import load_engine

    scen = load_scenario(ROOT / "experiments" / "scenarios" / "A.yaml",
                         {"traffic.per_route": 2, "sim.time_cap_s": 700})
    interval = scen.sim.decision_interval_s
    seats = RulePolicy(load_engine(ROOT / "rulespecs" / "deconfliction.yaml", {"decision_interval_s": interval}),
                       "Rules")
    rest = rule_policy(ROOT / "rulespecs" / "deconfliction.yaml", interval, name="rule-based")
    seed = records[2]["seed"]
    mapping = assign_policies([p.id for p in draw_agents(scen, seed)], seats, 4, rest, seed)
    llm = {a for a, p in mapping.items() if p is seats}
    direct = episode_metrics(run_episode(scen, seed, mapping), llm)
    assert sorted(llm) == records[2]["llm_ids"]
    for key in ("nmac_all", "nmac_ll", "nmac_lr", "nmac_rr", "success_rate", "mean_flight_time_s"):
        assert direct[key] == records[2][key], key
    tex = (out / "table3.tex").read_text()
    assert "\\multicolumn{5}{c}{\\textbf{Base}}" in tex and "\\textbf{A}" in tex

    offline = runner.invoke(app, ["evaluate", "offline", str(spec), "--limit", "30"])   # the same spec, Table 2
    assert offline.exit_code == 0, offline.output
    assert (tmp_path / "eval" / "offline" / "table2.csv").is_file()
