"""Decision cells, coverage and declared sampling (dedup, augment, balance) of built datasets."""

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from datasets import load_from_disk

from toolkit.dataset.build import TABLE_TIMEOUT_S, build
from toolkit.dataset.coverage import CARD_CELLS
from toolkit.dataset.relabel import relabel
from toolkit.dataset.sampling import balance, share_cap
from toolkit.rules import load_engine
from toolkit.rules.analysis import TABLE_TAIL, table as decision_table, table_rows
from toolkit.rules.cells import cell_id, cells_of, truth_string
from toolkit.spec.dataset import load_dataset_spec
from toolkit.spec.manifest import read_manifest
from toolkit.spec.source import SpecError

from tests.learning.conftest import reuse_shards, spec_file

ROOT = Path(__file__).resolve().parents[2]
SAMPLING = {"dedup": "prompt", "augment": {"cover": "cells", "per_cell": 2},
            "balance": {"by": "rule_id", "max_share": 0.3, "min_count": 40}, "coverage": {"min_rule_samples": 30}}


@pytest.fixture(scope="module")
def builds(plain, tmp_path_factory):
    """(plain folder, sampled folder, sampled spec): one simulation, assembled both ways."""
    tmp = tmp_path_factory.mktemp("sampled")
    sampled = reuse_shards(plain, tmp / "sampled")
    spec = spec_file(tmp / "spec", **SAMPLING)
    build(spec, out=sampled, workers=1, progress=False)
    return plain, sampled, spec


@pytest.fixture(scope="module")
def table(builds):
    """The decision table of the datasets' engine: {cell id: (rule, action)}, as `rules table` prints it."""
    manifest = json.loads((builds[0] / "manifest.json").read_text())
    engine = load_engine(ROOT / "rulespecs" / "deconfliction.yaml", manifest["rule_parameters"], seed=manifest["seed"])
    header, rows = table_rows(decision_table(engine, timeout=TABLE_TIMEOUT_S))
    at = {name: header.index(name) for name in TABLE_TAIL}
    return engine, {r[at["cell"]]: (r[at["rule"]], r[at["action"]]) for r in rows}


def test_cell_id_is_stable_and_short():
    assert cell_id([True, False, None]) == cell_id((True, False, None)) != cell_id([True, False, False])
    assert truth_string([True, False, None]) == "10-"
    assert len(cell_id([True])) == 8 and cell_id([]) != cell_id([False])


def test_table_cells_are_distinct_and_witnesses_land_in_them(table):
    engine, cells = table
    result = decision_table(engine, timeout=TABLE_TIMEOUT_S)
    ids = [cell_id(c.truth) for c in result.cells]
    assert len(set(ids)) == len(ids) == len(cells)
    assert cells_of(engine, [c.witness for c in result.cells]) == ids


def test_row_cells_and_coverage_equal_a_recount_from_the_table(builds, table):
    engine, cells = table
    for folder in builds[:2]:
        dd = load_from_disk(str(folder))
        manifest = json.loads((folder / "manifest.json").read_text())
        cov = manifest["coverage"]
        assert read_manifest(folder).manifest.coverage.model_dump(mode="json") == cov   # the typed field
        assert cov["feasible_cells"] == len(cells)
        assert cov["feasible_rules"] == len({rule for rule, _ in cells.values()})
        for split, ds in dd.items():
            for row in ds:   # every row's cell is a table row with the row's own rule and action
                assert cells[row["cell"]] == (row["rule_id"], row["action"])
            assert cov["splits"][split]["cells"] == len(set(ds["cell"]))
            assert cov["splits"][split]["unreached_cells"] == sorted(set(cells) - set(ds["cell"]))
            assert cov["splits"][split]["rules"] == len({cells[c][0] for c in ds["cell"]})
            want = cov["min_rule_samples"]
            counts = Counter(ds["rule_id"])
            assert cov["splits"][split]["rules_below_min"] == {
                r: counts.get(r, 0) for r in sorted({rule for rule, _ in cells.values()}) if counts.get(r, 0) < want}
    text = (builds[1] / "README.md").read_text()
    train = json.loads((builds[1] / "manifest.json").read_text())["coverage"]["splits"]["train"]
    assert "## Coverage" in text and f"{train['cells']}/{len(cells)}" in text
    missed = train["unreached_cells"]   # augmentation reaches almost every cell; the card names any it missed
    assert train["cells"] + len(missed) == len(cells) and len(missed) <= len(cells) // 100
    assert all(c in text for c in missed[:CARD_CELLS]) and (f"{len(missed)} feasible cells have no row" in text) == bool(missed)
    for split, c in json.loads((builds[1] / "manifest.json").read_text())["coverage"]["splits"].items():   # a long list is cut in the card, never in the manifest
        if len(c["unreached_cells"]) > CARD_CELLS:
            line = next(t for t in text.splitlines() if t.startswith(f"{split}: "))
            assert f"and {len(c['unreached_cells']) - CARD_CELLS} more" in line
            assert c["unreached_cells"][CARD_CELLS - 1] in line and c["unreached_cells"][CARD_CELLS] not in line


def test_dedup_keeps_one_row_per_prompt_label_and_cell_and_counts_sum(builds):
    plain, sampled = (load_from_disk(str(f)) for f in builds[:2])
    for split in ("validation", "test"):   # not balanced nor augmented: dedup alone
        key = lambda r: (r["prompt"][0]["content"], r["prompt"][1]["content"], r["action"], r["cell"])  # noqa: E731
        rows = list(sampled[split])
        assert len({key(r) for r in rows}) == len(rows)
        assert sum(r["count"] for r in rows) == len(plain[split])
        per_cell: Counter = Counter()
        for r in rows:
            per_cell[r["cell"]] += r["count"]
        assert per_cell == Counter(plain[split]["cell"])   # weighted by count, the cells recorded, exactly
        assert {key(r) for r in rows} == {key(r) for r in plain[split]}
        assert not any(sampled[split]["synthetic"])


def test_balance_respects_its_caps(builds):
    rows = load_from_disk(str(builds[1]))["train"]
    counts = Counter(rows["rule_id"])
    b = SAMPLING["balance"]
    cap = max(counts.values())
    assert cap <= b["max_share"] * len(rows)
    assert all(n >= min(b["min_count"], cap) for n in counts.values())


def test_augmented_rows_land_in_unreached_cells_with_the_engines_labels(builds, table):
    engine, cells = table
    plain, sampled = (load_from_disk(str(f)) for f in builds[:2])
    train = sampled["train"]
    synthetic = [r for r in train if r["synthetic"]]
    assert synthetic and not any(sampled["test"]["synthetic"])
    # the cells of the recorded rows that dedup kept (a merged prompt keeps its first row's cell)
    recorded = {r["cell"] for r in train if not r["synthetic"]}
    assert recorded <= set(plain["train"]["cell"])
    observations = [json.loads(r["observation"]) for r in synthetic]
    decisions = engine.decide_batch(observations)
    assert cells_of(engine, observations) == [r["cell"] for r in synthetic]
    assert [d.action for d in decisions] == [r["action"] for r in synthetic]
    assert [d.rule_id for d in decisions] == [r["rule_id"] for r in synthetic]
    assert not recorded & {r["cell"] for r in synthetic}
    missed = json.loads((builds[1] / "manifest.json").read_text())["coverage"]["splits"]["train"]["unreached_cells"]
    assert set(cells) - set(train["cell"]) == set(missed)


def test_relabel_keeps_count_and_synthetic_and_drops_coverage(builds, tmp_path):
    sampled = builds[1]
    manifest = relabel(sampled, out=tmp_path / "relabelled", parquet=False)
    assert manifest.coverage is None and read_manifest(tmp_path / "relabelled").manifest.coverage is None
    before, after = load_from_disk(str(sampled)), load_from_disk(str(tmp_path / "relabelled"))
    for split in before:
        assert after[split]["count"] == before[split]["count"]
        assert after[split]["synthetic"] == before[split]["synthetic"]
    assert any(after["train"]["synthetic"]) and max(after["validation"]["count"]) > 1


def test_sampled_build_is_byte_identical(builds, tmp_path):
    plain, sampled, spec = builds
    again = reuse_shards(plain, tmp_path / "again")
    build(spec, out=again, workers=1, progress=False)
    for name in ("train", "validation", "test"):
        assert (again / "parquet" / f"{name}.parquet").read_bytes() == (sampled / "parquet" / f"{name}.parquet").read_bytes()


def test_share_cap_and_balance_on_groups():
    assert share_cap([100, 10, 10], 0.5) == 20 and share_cap([5, 5], 0.4) == 0
    rows = [{"g": "a"}] * 90 + [{"g": "b"}] * 8 + [{"g": "c"}] * 2
    out = balance(rows, "g", 0.5, 5, np.random.default_rng(0), ValueError)
    n = Counter(r["g"] for r in out)
    assert n == {"a": 13, "b": 8, "c": 5} and max(n.values()) <= 0.5 * len(out)
    with pytest.raises(ValueError, match="only 2 groups"):
        balance(rows[:98], "g", 0.4, 0, np.random.default_rng(0), ValueError)


@pytest.mark.parametrize("field, value, message", [
    ("balance", {"by": "rule_id", "max_share": 0}, "balance.max_share"),
    ("balance", {"by": "colour"}, "balance.by"),
    ("augment", {"cover": "cells", "per_cell": 10**9}, "augment.per_cell"),
    ("dedup", "observation", "dedup")])
def test_bad_sampling_fields_name_file_and_field(tmp_path, field, value, message):
    with pytest.raises(SpecError, match=message) as err:
        load_dataset_spec(spec_file(tmp_path, **{field: value}))
    assert str(tmp_path / "spec.yaml") in str(err.value)


def test_the_shipped_default_declares_sampling_and_natural_is_it_without():
    s = load_dataset_spec(ROOT / "experiments" / "datasets" / "default.yaml").spec
    assert s.dedup == "prompt" and s.augment.splits == ["train"] and s.balance.by == "rule_id"
    assert s.balance.splits == ["train"]   # the evaluation splits keep their natural mix
    n = load_dataset_spec(ROOT / "experiments" / "datasets" / "natural.yaml").spec
    assert n.dedup is None and n.augment is None and n.balance is None
    same = lambda spec: spec.model_dump(exclude={"name", "dedup", "augment", "balance", "coverage", "output"})  # noqa: E731
    assert same(s) == same(n)
