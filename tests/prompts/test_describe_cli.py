"""`toolkit describe`: one value's word and bin, `--set` on descriptors or rule parameters, `--list`."""

import pytest
from typer.testing import CliRunner

from tests.prompts.conftest import DESCRIPTORS, RULES, line_of
from toolkit.cli import app

runner = CliRunner()
FILES = ["--descriptors", str(DESCRIPTORS), "--rules", str(RULES)]


@pytest.mark.parametrize("args, out", [
    (["intruder_distance", "300"], "unsafe: (150, 400] m (collision_distance_m < x <= safe_distance_m)\n"),
    (["intruder_distance", "300", "--set", "safe_distance_m=250"],
     "safe: (250, 500] m (safe_distance_m < x <= 2 * safe_distance_m)\n"),
    (["intruder_distance", "300", "--set", "intruder_distance.edges[1]=300"],
     "unsafe: (150, 300] m (collision_distance_m < x <= 300)\n"),
    (["intruder_relative_speed", "-4"], "a moderately lower speed: (-10, -3] m/s (-10 < x <= -3)\n"),
    (["intruder_relative_speed", "0"], "the same speed: {0} m/s (x = 0)\n"),
    (["accel_headroom", "0"], "would keep it at or below: [0, +inf) m/s (x >= 0)\n"),
    (["time_to_collision", "null"], "never (not closing in): missing (x is null)\n"),
])
def test_describe_one_value(args, out):
    r = runner.invoke(app, ["describe", *args, *FILES])
    assert r.exit_code == 0, r.output
    assert r.output == out


def test_list_prints_every_bin():
    r = runner.invoke(app, ["describe", "--list", *FILES])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0] == "| descriptor | quantity | unit | bin | defined as | label |"
    assert "| intruder_distance | intruder.distance_m | m | (-inf, 150] | x <= collision_distance_m | critical |" \
        in lines
    assert sum(line.startswith("| time_to_collision |") for line in lines) == 6  # 5 bins and the missing word


@pytest.mark.parametrize("args, error", [
    (["distance", "3"], "error: unknown descriptor 'distance'; "),
    (["intruder_distance", "near"], "error: VALUE must be a number, inf or null, got 'near'"),
    (["intruder_distance"], "error: give NAME and VALUE, or --list"),
    (["intruder_distance", "3", "--set", "intruder_distance.edges[1]=100"],
     f"error: {DESCRIPTORS}:{line_of(DESCRIPTORS.read_text(), 'edges: [collision_distance_m')}: "
     "descriptors.intruder_distance.edges[1]: edges must be strictly increasing"),
    (["intruder_distance", "3", "--set", "saf_distance_m=1"],
     f"error: {RULES}:{line_of(RULES.read_text(), 'parameters:')}: parameters: --set saf_distance_m: "
     "no such field (did you mean 'safe_distance_m'?)"),
])
def test_errors_are_one_line(args, error):
    r = runner.invoke(app, ["describe", *args, *FILES])
    assert r.exit_code == 2
    assert r.output.startswith(error) and r.output.count("\n") == 1, r.output
