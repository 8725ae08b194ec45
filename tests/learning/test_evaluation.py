"""Per-rule evaluation, the stratified --limit, and the exact decision cache of LLM seats."""

import csv
import json
from collections import Counter
from pathlib import Path

import pytest
from datasets import load_from_disk

from toolkit.evaluate.per_rule import stratified_indices

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "experiments" / "scenarios" / "A.yaml"
SMALL = {"traffic.per_route": 2, "sim.time_cap_s": 500}


def test_stratified_indices_keep_every_class_in_proportion():
    labels = ["hold"] * 950 + ["accelerate"] * 45 + ["decelerate"] * 5
    picked = stratified_indices(labels, 40, seed=3)
    n = Counter(labels[i] for i in picked)
    assert len(picked) == len(set(picked)) == 40 and picked == sorted(picked)
    assert set(n) == set(labels) and n["hold"] >= 36 and n["decelerate"] >= 1
    assert stratified_indices(labels, 40, seed=3) == picked != stratified_indices(labels, 40, seed=4)
    assert stratified_indices(labels, 2000) == list(range(1000))
    with pytest.raises(ValueError, match="one sample of each"):
        stratified_indices(labels, 2)


def test_offline_limit_is_stratified_and_per_rule_tables_recount(plain, tmp_path):
    from typer.testing import CliRunner

    from toolkit.cli import app

    out = tmp_path / "offline"
    result = CliRunner().invoke(app, ["evaluate", "offline", "rules", "--dataset", str(plain), "--split", "test",
                                      "--limit", "60", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "Rules: accuracy 100.0%, macro F1 100.0%" in result.output
    test = load_from_disk(str(plain))["test"]
    picked = test.select(stratified_indices(test["action"], 60, 0))
    doc = json.loads((out / "offline.json").read_text())
    confusion = doc["rows"][0]["metrics"]["confusion"]
    assert {y: sum(v.values()) for y, v in confusion.items() if sum(v.values())} == dict(Counter(picked["action"]))
    assert set(picked["action"]) == set(test["action"])   # every class present
    rows = list(csv.DictReader((out / "per_rule.csv").open()))
    by_rule = {r["key"]: int(r["samples"]) for r in rows if r["group"] == "rule"}
    by_cell = {r["key"]: (r["rule"], int(r["samples"])) for r in rows if r["group"] == "cell"}
    assert by_rule == dict(Counter(picked["rule_id"]))
    assert by_cell == {c: (rule, n) for (c, rule), n in Counter(zip(picked["cell"], picked["rule_id"])).items()}
    assert all(float(r["Rules"]) == 1.0 for r in rows)
    assert "| rule | samples | Rules |" in (out / "per_rule.md").read_text()


@pytest.fixture(scope="module")
def base_model(plain, tmp_path_factory) -> Path:
    """The untrained tiny model of the tiny experiment (random weights, its own tokenizer)."""
    from toolkit.spec.experiment import load_experiment
    from toolkit.train.tiny import build_tiny

    spec = load_experiment(ROOT / "experiments" / "sft_tiny_cpu.yaml").exp.model.tiny
    return build_tiny(load_from_disk(str(plain))[spec.tokenizer_split], spec, tmp_path_factory.mktemp("tiny"))


def _policy(base_model, plain, cache):
    import torch

    from toolkit.evaluate.cache import DecisionCache
    from toolkit.evaluate.models import prompt_setup
    from toolkit.spec.manifest import read_manifest
    from toolkit.evaluate.policy import LLMPolicy
    from toolkit.rewards import load_parser

    torch.set_num_threads(1)
    setup = prompt_setup(read_manifest(plain))
    return LLMPolicy.load(str(base_model), None, renderer=setup.renderer(),
                          parser=load_parser(ROOT / "rulespecs" / "rewards.yaml"), name="Base",
                          cache=DecisionCache() if cache else None)


def test_cache_on_and_off_fly_identical_episodes(base_model, plain):
    from toolkit.sim import assign_policies, draw_agents, load_scenario, rule_policy, run_episode

    scen = load_scenario(SCENARIO, SMALL)
    rest = rule_policy(ROOT / "rulespecs" / "deconfliction.yaml", scen.sim.decision_interval_s, name="rule-based")
    flown = {}
    for cache in (False, True):
        policy = _policy(base_model, plain, cache)
        runs = []
        for seed in (11, 12):      # two episodes: the cache carries over between them
            mapping = assign_policies([p.id for p in draw_agents(scen, seed)], policy, 4, rest, seed)
            r = run_episode(scen, seed, mapping)
            runs.append((r.actions, r.speed_commands, r.trajectories, [(e.agents, e.time_s) for e in r.nmacs],
                         r.outcomes, r.sim_time_s))
        flown[cache] = (runs, policy)
    assert flown[True][0] == flown[False][0]
    cached, uncached = flown[True][1], flown[False][1]
    assert cached.counters.decisions == uncached.counters.decisions > 0
    stats = cached.cache.stats()
    assert stats["lookups"] == cached.counters.decisions and 0 < stats["hits"] < stats["lookups"]
    assert stats["entries"] == stats["lookups"] - stats["hits"]


def test_cache_key_names_model_decoder_and_prompt():
    from toolkit.evaluate.cache import DecisionCache

    p = [{"role": "system", "content": "s"}, {"role": "user", "content": "u"}]
    k = DecisionCache.key(("m", "a", "score"), p)
    assert k == DecisionCache.key(("m", "a", "score"), [dict(m) for m in p])
    assert len({k, DecisionCache.key(("m", "b", "score"), p), DecisionCache.key(("m", "a", "generate", 10, None), p),
                DecisionCache.key(("m", "a", "score"), [p[0], {"role": "user", "content": "v"}])}) == 4
    full = DecisionCache(max_entries=1)
    full.put(k, ("hold", None))
    full.put(b"other", ("hold", None))
    assert len(full) == 1 and full.get(k) == ("hold", None)


def test_closed_loop_reports_cache_hits_and_rule_disagreement(base_model, plain, tmp_path):
    from toolkit.evaluate.closed_loop import evaluate_closed_loop
    from toolkit.evaluate.models import resolve_models
    from toolkit.spec.manifest import read_manifest

    refs = resolve_models([f"Base={base_model}"])
    result = evaluate_closed_loop(refs, {"A": SCENARIO}, episodes=2, llm_agents=4, workers=1, out=tmp_path,
                                  overrides=SMALL, fallback_manifest=read_manifest(plain), snapshots=False)
    records = result.records
    assert not any(r.get("error") for r in records)
    for r in records:
        assert 0 < r["cache_hits"] < r["cache_lookups"] == r["decisions"]
        assert sum(g["decisions"] for g in r["rule_disagreement"].values()) == r["decisions"]
        assert all(0 <= g["differed"] <= g["decisions"] for g in r["rule_disagreement"].values())
    st = result.stats["A"]["Base"]
    assert st["cache"]["lookups"] == sum(r["decisions"] for r in records)
    assert "decision cache hits" in result.tables["md"] and "differed from the rules" in result.tables["md"]


def test_weighted_metrics_equal_the_expanded_rows():
    from toolkit.evaluate.metrics import classification
    from toolkit.evaluate.per_rule import group_accuracy

    predicted = ["hold", "accelerate", None, "decelerate", "hold"]
    labels = ["hold", "hold", "decelerate", "decelerate", "accelerate"]
    weights = [3, 1, 2, 5, 1]
    expand = lambda xs: [x for x, w in zip(xs, weights) for _ in range(w)]  # noqa: E731
    actions = ["accelerate", "hold", "decelerate"]
    weighted = classification(predicted, labels, actions, weights)
    plain = classification(expand(predicted), expand(labels), actions)
    assert weighted["scored_rows"] == 5 and plain["scored_rows"] == weighted["samples"] == 12
    strip = lambda m: {k: v for k, v in m.items() if k != "scored_rows"}  # noqa: E731
    assert strip(weighted) == strip(plain)
    keys = ["a", "b", "a", "c", "b"]
    assert group_accuracy(keys, predicted, labels, weights) == group_accuracy(expand(keys), expand(predicted),
                                                                                expand(labels))
    with pytest.raises(ValueError):
        classification(predicted, labels, actions, [1, 1, 0, 1, 1])


def test_a_deduplicated_split_scores_as_the_whole_split(base_model, plain, tmp_path):
    """`dedup: prompt` keeps one row per prompt with its `count`; scoring it weighted gives the
    metrics of the split it came from (a deterministic decoder answers every copy alike)."""
    from typer.testing import CliRunner

    from toolkit.cli import app
    from toolkit.dataset.build import build

    from tests.learning.conftest import reuse_shards, spec_file

    deduped = reuse_shards(plain, tmp_path / "dedup")
    build(spec_file(tmp_path / "spec", dedup="prompt"), out=deduped, workers=1, progress=False)
    assert len(load_from_disk(str(deduped))["validation"]) < len(load_from_disk(str(plain))["validation"])
    docs = []
    for data in (plain, deduped):
        out = tmp_path / f"offline_{data.name}"
        result = CliRunner().invoke(app, ["evaluate", "offline", f"Base={base_model}", "--dataset", str(data),
                                          "--split", "validation", "--threads", "1", "--out", str(out)])
        assert result.exit_code == 0, result.output
        docs.append(json.loads((out / "offline.json").read_text()))
        docs[-1]["per_rule"] = (out / "per_rule.csv").read_text()
    whole, weighted = docs
    assert whole["samples"] == weighted["samples"] > weighted["scored_rows"]
    strip = lambda m: {k: v for k, v in m.items() if k != "scored_rows"}  # noqa: E731
    assert strip(whole["rows"][0]["metrics"]) == strip(weighted["rows"][0]["metrics"])
    assert 0 < whole["rows"][0]["metrics"]["accuracy"] < 1   # an untrained model: a real mix of answers
    assert whole["per_rule"] == weighted["per_rule"]


@pytest.mark.parametrize("count", [0, -3, 10**12, 1.5])
def test_a_hostile_count_column_is_one_line_before_any_model_loads(tmp_path, count):
    import datasets
    from typer.testing import CliRunner

    from toolkit.cli import app

    rows = {"prompt": [[{"role": "user", "content": "p"}]] * 3, "action": ["hold"] * 3,
            "observation": ["{}"] * 3, "count": [1, count, 1]}
    datasets.DatasetDict({"validation": datasets.Dataset.from_dict(rows)}).save_to_disk(str(tmp_path / "d"))
    result = CliRunner().invoke(app, ["evaluate", "offline", "rules", "--dataset", str(tmp_path / "d"),
                                      "--split", "validation"])
    assert result.exit_code == 2
    where = "0" if isinstance(count, float) else "1"   # a float column: its first value is already no count
    assert result.output.startswith(f"error: {tmp_path / 'd'}: validation[{where}].count: expected a whole number")
    assert result.output.count("\n") == 1
    limited = CliRunner().invoke(app, ["evaluate", "offline", "rules", "--dataset", str(tmp_path / "d"),
                                       "--split", "validation", "--limit", "2"])
    assert limited.output == result.output   # the whole split is checked, not the --limit sample


def test_an_empty_or_damaged_dataset_is_one_line(tmp_path):
    import datasets
    from typer.testing import CliRunner

    from toolkit.cli import app

    rows = {"prompt": [[{"role": "user", "content": "p"}]], "action": ["hold"], "observation": ["{}"]}
    ds = datasets.Dataset.from_dict(rows)
    datasets.DatasetDict({"validation": ds.select([]), "train": ds}).save_to_disk(str(tmp_path / "d"))
    result = CliRunner().invoke(app, ["evaluate", "offline", "rules", "--dataset", str(tmp_path / "d"),
                                      "--split", "validation"])
    assert result.exit_code == 2 and result.output.startswith("error: ") and result.output.count("\n") == 1
