"""Descriptors: every value gets exactly one word, edges follow rule parameters, bad specs name file:line: field."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.prompts.conftest import DESCRIPTORS, RULES, line_of
from toolkit.spec.descriptors import (Descriptor, DescriptorError, load_descriptors, split_overrides)
from toolkit.spec.expr import Scope, parse
from toolkit.spec.rules import load_rulespec
from toolkit.spec.source import SpecError, read_yaml

TEXT = DESCRIPTORS.read_text()


def bins_containing(d: Descriptor, x: float) -> list[int]:
    """Independent of bisect: test every bin's bounds as the spec's `closed` defines them (the
    outer bins reach -inf and +inf inclusive)."""
    lows, highs, last = (-math.inf, *d.edges), (*d.edges, math.inf), len(d.edges)
    if d.closed == "right":
        return [k for k, (lo, hi) in enumerate(zip(lows, highs)) if (lo < x or k == 0) and x <= hi]
    return [k for k, (lo, hi) in enumerate(zip(lows, highs)) if lo <= x and (x < hi or k == last)]


def check_one_word(d: Descriptor, x: float) -> None:
    inside = bins_containing(d, x)
    assert len(inside) == 1, (d.name, x, inside)
    points = [word for p, word in d.points if x == p]
    assert d.label(x) == (points[0] if points else d.labels[inside[0]])


def near_edges(d: Descriptor):
    around = [v for e in d.edges for v in (e, math.nextafter(e, -math.inf), math.nextafter(e, math.inf))]
    return st.one_of(st.sampled_from(around), st.floats(allow_nan=False), st.sampled_from([-math.inf, math.inf]))


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_every_value_of_the_shipped_descriptors_falls_in_exactly_one_bin(descriptors, data):
    d = data.draw(st.sampled_from(list(descriptors)))
    check_one_word(d, data.draw(near_edges(d)))


@settings(max_examples=200, deadline=None)
@given(edges=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=6, unique=True).map(sorted),
       closed=st.sampled_from(["left", "right"]), data=st.data())
def test_any_increasing_edges_partition_the_line(edges, closed, data):
    d = Descriptor("x", "x", "m", closed, tuple(edges), tuple(map(str, edges)),
                   tuple(f"bin {k}" for k in range(len(edges) + 1)), (), None,
                   parse("ownship.speed_mps", Scope({})), "ownship.speed_mps", {})
    check_one_word(d, data.draw(near_edges(d)))


def test_edges_are_the_rule_thresholds(descriptors):
    d = descriptors["intruder_distance"]
    assert [d.label(x) for x in (0, 150, 150.01, 400, 400.01, 800, 800.01)] == \
        ["critical", "critical", "unsafe", "unsafe", "safe", "safe", "very safe"]
    assert descriptors.describe("waypoint_distance", 400) == "very short"
    assert descriptors.describe("waypoint_distance", 400.01) == "short"
    # left-closed at 0: exactly reaching the maximum speed is allowed, exceeding it is not
    assert descriptors.describe("accel_headroom", 0.0) == "would keep it at or below"
    assert descriptors.describe("accel_headroom", -1e-12) == "would take it above"
    assert descriptors.describe("speed_vs_desired", -1e-9) == "slightly below"
    assert descriptors.describe("speed_vs_desired", 0.0) == "exactly at"


def test_points_and_missing_values(descriptors):
    rel = descriptors["intruder_relative_speed"]
    assert [rel.label(x) for x in (-0.5, 0.0, -0.0, 0.5)] == \
        ["a slightly lower speed", "the same speed", "the same speed", "a slightly higher speed"]
    assert descriptors.describe("time_to_collision", None) == "never (not closing in)"
    with pytest.raises(DescriptorError, match="no word for a missing value"):
        descriptors.describe("intruder_distance", None)
    with pytest.raises(DescriptorError, match="NaN"):
        descriptors.describe("intruder_distance", math.nan)
    with pytest.raises(DescriptorError, match="unknown descriptor 'distance'"):
        descriptors.describe("distance", 3)


def test_edges_move_with_the_rule_parameters():
    moved = load_descriptors(DESCRIPTORS, load_rulespec(RULES, {"safe_distance_m": 300,
                                                                "decision_interval_s": 4}).parameters)
    assert moved["intruder_distance"].edges == (150, 300, 600)
    assert moved["waypoint_distance"].edges[0] == 300
    assert moved["time_to_collision"].edges == (8, 24, 48, 96)
    assert moved.describe("intruder_distance", 350) == "safe"


def test_set_overrides_an_edge_a_label_or_a_whole_list(parameters):
    d = load_descriptors(DESCRIPTORS, parameters, {"intruder_distance.edges[1]": 300,
                                                   "descriptors.intruder_distance.labels[0]": "danger",
                                                   "time_to_collision.edges": [5, 50],
                                                   "time_to_collision.labels": ["soon", "later", "much later"]})
    assert d["intruder_distance"].edges == (150, 300, 800)
    assert d.describe("intruder_distance", 350) == "safe"
    assert d.describe("intruder_distance", 10) == "danger"
    assert d.describe("time_to_collision", 20) == "later"
    with pytest.raises(SpecError, match="5 labels for 2 edges"):  # fewer edges need fewer labels too
        load_descriptors(DESCRIPTORS, parameters, {"time_to_collision.edges": [5, 50]})


def test_overrides_change_the_hash_only_when_they_change_something(parameters):
    base = load_descriptors(DESCRIPTORS, parameters).sha256
    assert load_descriptors(DESCRIPTORS, parameters, {"intruder_distance.edges[1]": "safe_distance_m"}).sha256 == base
    assert load_descriptors(DESCRIPTORS, parameters, {"intruder_distance.edges[1]": 300}).sha256 != base


@pytest.mark.parametrize("key, field, message", [
    ("intruder_distanc.edges[1]", "descriptors", "no such field"),
    ("intruder_distance.edgs[1]", "descriptors.intruder_distance", "no such field"),
    ("intruder_distance.edges[7]", "descriptors.intruder_distance.edges", "no such field"),
    ("intruder_distance.edges[-1]", "intruder_distance.edges[-1]", "a key is NAME, then .NAME or [INDEX] parts"),
])
def test_bad_override_keys_name_the_file_and_field(parameters, key, field, message):
    with pytest.raises(SpecError) as exc:
        load_descriptors(DESCRIPTORS, parameters, {key: 1})
    assert str(exc.value).startswith(f"{DESCRIPTORS}")
    assert f": {field}: --set {key}: {message}" in str(exc.value), str(exc.value)


def test_bad_override_value_is_reported_at_the_overridden_edge(parameters):
    with pytest.raises(SpecError) as exc:
        load_descriptors(DESCRIPTORS, parameters, {"intruder_distance.edges[1]": 100})
    assert str(exc.value) == (f"{DESCRIPTORS}:{line_of(TEXT, 'edges: [collision_distance_m')}: "
                              "descriptors.intruder_distance.edges[1]: edges must be strictly increasing: "
                              "100 is not above collision_distance_m = 150 (set by --set)")


def test_split_overrides_routes_descriptor_keys():
    mine, rest = split_overrides(read_yaml(DESCRIPTORS), {"intruder_distance.edges[1]": 1, "descriptors.x.y": 2,
                                                          "safe_distance_m": 3})
    assert mine == {"intruder_distance.edges[1]": 1, "descriptors.x.y": 2} and rest == {"safe_distance_m": 3}


INTRUDER = "edges: [collision_distance_m, safe_distance_m, 2 * safe_distance_m]"
LABELS = "labels: [critical, unsafe, safe, very safe]"


@pytest.mark.parametrize("old, new, needle, field, message", [
    (INTRUDER, "edges: [safe_distance_m, collision_distance_m, 2 * safe_distance_m]", "edges: [safe_distance_m, c",
     "descriptors.intruder_distance.edges[1]",
     "edges must be strictly increasing: collision_distance_m = 150 is not above safe_distance_m = 400"),
    (INTRUDER, "edges: [collision_distance_m, 400, 400]", "edges: [collision_distance_m, 400",
     "descriptors.intruder_distance.edges[2]", "edges must be strictly increasing: 400 is not above 400"),
    (LABELS, "labels: [critical, unsafe, safe, unsafe]", "labels: [critical, unsafe, safe, unsafe]",
     "descriptors.intruder_distance.labels[3]", "duplicate label 'unsafe': two bins would read the same"),
    ("points: {0: the same speed}", "points: {0: a slightly lower speed}", "points: {0: a slightly lower",
     "descriptors.intruder_relative_speed.points[0]", "duplicate label 'a slightly lower speed'"),
    (LABELS, "labels: [critical, unsafe, safe]", "labels: [critical, unsafe, safe]",
     "descriptors.intruder_distance.labels", "3 labels for 3 edges; need 4, one per bin"),
    (INTRUDER, "edges: [collision_distance_m, saf_distance_m, 2 * safe_distance_m]", "saf_distance_m,",
     "descriptors.intruder_distance.edges[1]", "undefined name (not a parameter, feature or observation field): "
     "'saf_distance_m'; an edge or point names only rule parameters: collision_distance_m, decision_interval_s"),
    (INTRUDER, "edges: [collision_distance_m, ownship.speed_mps, 800]", "ownship.speed_mps,",
     "descriptors.intruder_distance.edges[1]", "an edge or point is a number expression over rule parameters, "
     "not over the observation"),
    (INTRUDER, "edges: [collision_distance_m, safe_distance_m +, 800]", "safe_distance_m +,",
     "descriptors.intruder_distance.edges[1]", "syntax error"),
    ("quantity: intruder.distance_m", "quantity: intruder.distanc_m", "quantity: intruder.distanc_m",
     "descriptors.intruder_distance.quantity", "an intruder has no field 'distanc_m'"),
    ("quantity: intruder.distance_m", "quantity: intruders[0].distance_m", "quantity: intruders[0]",
     "descriptors.intruder_distance.quantity", "a quantity describes the ownship and one `intruder`"),
    ("    quantity: intruder.distance_m\n    unit: m\n", "    quantity: intruder.distance_m\n",
     "  intruder_distance:", "descriptors.intruder_distance.unit", "Field required"),
    ("    closed: right                      # `threat`", "    closed: both # `threat`", "closed: both",
     "descriptors.intruder_distance.closed", "Input should be 'left' or 'right'"),
    (LABELS, LABELS + "\n    edgs: [1]", "edgs: [1]", "descriptors.intruder_distance.edgs", "unknown field"),
    ("  intruder_distance:", "  intruder-distance:", "  intruder-distance:", "descriptors.intruder-distance",
     "a descriptor name must be an identifier"),
])
def test_validation_errors_name_file_line_and_field(tmp_path, parameters, old, new, needle, field, message):
    assert TEXT.count(old) == 1
    text = TEXT.replace(old, new)
    path = tmp_path / "descriptors.yaml"
    path.write_text(text)
    with pytest.raises(SpecError) as exc:
        load_descriptors(path, parameters)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}:{line_of(text, needle)}: {field}: {message}"), msg
