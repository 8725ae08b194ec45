"""Hostile input files, through the ordinary CLI: every one is one line `error: FILE[:LINE]: ...`,
exit status 2, within seconds and a bounded amount of memory, and nothing is written.

The corpus (tests/hostile/inputs/) holds pathological YAML documents; each is tried as every
spec kind, since every kind loads through the same bounded loader. Files too big or too binary
to keep in the repository (20,000-deep nesting, NUL bytes, Latin-1, over 1 MiB) are made here.
The alias bomb and the deep nesting also run in a child process under a 2 GiB address-space
limit, as a user would run them.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolkit.cli import app

ROOT = Path(__file__).resolve().parents[2]
INPUTS = Path(__file__).parent / "inputs"
RULES = ROOT / "rulespecs" / "deconfliction.yaml"
DESCRIPTORS = ROOT / "rulespecs" / "descriptors.yaml"
SCENARIOS = ROOT / "experiments" / "scenarios"
MAX_SECONDS = 20        # per case, on a loaded 2-core machine; the loader itself takes milliseconds
MAX_PYTHON_BYTES = 256 << 20  # peak Python allocations of one case (tracemalloc)

runner = CliRunner()

# spec kind -> the command that reads such a file (F: the file, T: the test's folder)
COMMANDS = {
    "rules": lambda f, t: ["rules", "check", f],
    "descriptors": lambda f, t: ["describe", "--list", "--descriptors", f, "--rules", str(RULES)],
    "dataset": lambda f, t: ["build-dataset", f, "--out", str(t / "out"), "--quiet"],
    "rewards": lambda f, t: ["reward", f, "-c", "hold", "-t", "hold"],
    "scenario": lambda f, t: ["simulate", f, "--out", str(t / "episode.json")],
    "experiment": lambda f, t: ["train", "sft", f],
    "evaluation": lambda f, t: ["evaluate", "offline", f, "--dataset", str(t / "dataset"),
                                "--out", str(t / "offline")],
}


def generated() -> dict[str, bytes]:
    """The corpus members made at test time."""
    return {
        "deep_flow.yaml": b"name: " + b"[" * 20_000 + b"]" * 20_000 + b"\n",
        "deep_block.yaml": b"".join(b"  " * k + b"k%d:\n" % k for k in range(200)) + b"  " * 200 + b"x: 1\n",
        "binary.yaml": bytes(range(256)) * 4,
        "latin1.yaml": "name: café\n".encode("latin-1"),
        "oversize.yaml": b"name: x\n" + b"# padding\n" * 110_000,
    }


def corpus() -> dict[str, bytes]:
    return {**{p.name: p.read_bytes() for p in sorted(INPUTS.glob("*.yaml"))}, **generated()}


def files_under(folder: Path) -> dict[str, float]:
    return {str(p.relative_to(folder)): p.stat().st_mtime for p in folder.rglob("*")}


def invoke(args: list[str], cwd: Path) -> tuple[int, str, float, int]:
    """(exit code, output, seconds, peak Python bytes) of one CLI run in `cwd`."""
    old = Path.cwd()
    os.chdir(cwd)
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        result = runner.invoke(app, args)
    finally:
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        os.chdir(old)
    return result.exit_code, result.output, seconds, peak


def assert_refused(args: list[str], folder: Path, names: str, must_say: str | None = None) -> str:
    """Exit 2 with one line `error: NAMES...`, fast, small, nothing new or changed under `folder`."""
    before = files_under(folder)
    code, out, seconds, peak = invoke(args, folder)
    assert code == 2, out
    assert out.startswith(f"error: {names}") and out.count("\n") == 1, out
    assert "Traceback" not in out
    if must_say:
        assert must_say in out, out
    assert seconds < MAX_SECONDS, seconds
    assert peak < MAX_PYTHON_BYTES, peak
    assert files_under(folder) == before, "something was written"
    return out


CORPUS = corpus()
EXPECTED = {  # what each corpus member's error says
    "alias_bomb.yaml": "expands to more than", "recursive_alias.yaml": "recursive alias",
    "complex_key.yaml": "a key must be a plain scalar", "local_tag.yaml": "tag '!foo' is not allowed",
    "python_tag.yaml": "is not allowed", "binary_tag.yaml": "is not allowed", "merge_key.yaml": "merge keys",
    "nan.yaml": "not a finite number", "inf.yaml": "not a finite number", "huge_int.yaml": "bad int",
    "top_level_list.yaml": "expected a mapping at the top level", "duplicate_key.yaml": "duplicate key",
    "malformed.yaml": "malformed YAML", "tab_indent.yaml": "malformed YAML",
    "deep_flow.yaml": "nesting deeper than", "deep_block.yaml": "nesting deeper than",
    "binary.yaml": "a binary file", "latin1.yaml": "not UTF-8 text", "oversize.yaml": "larger than",
}


def test_every_corpus_member_has_an_expected_message():
    assert set(CORPUS) == set(EXPECTED)


@pytest.mark.parametrize("kind", sorted(COMMANDS))
@pytest.mark.parametrize("member", sorted(EXPECTED))
def test_hostile_file_of_every_kind_is_one_line_error(tmp_path, kind, member):
    spec = tmp_path / f"{kind}.yaml"
    spec.write_bytes(CORPUS[member])
    assert_refused(COMMANDS[kind](str(spec), tmp_path), tmp_path, str(spec), EXPECTED[member])
    assert not (tmp_path / "pwned").exists()


_CHILD = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
from toolkit.cli import app
sys.argv = ["toolkit", *sys.argv[1:]]
app()
"""


@pytest.mark.parametrize("member", ["alias_bomb.yaml", "deep_flow.yaml"])
def test_bombs_in_a_child_process_with_2_gib(tmp_path, member):
    """The real `toolkit` process, under RLIMIT_AS = 2 GiB and a timeout (before: 800 MB and growing)."""
    spec = tmp_path / "dataset.yaml"
    spec.write_bytes(CORPUS[member])
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _CHILD, "build-dataset", str(spec), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"error: {spec}:") and done.stderr.count("\n") == 1, done.stderr
    assert time.perf_counter() - t0 < 120
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dataset.yaml"]


# -- field-level cases: each a shipped file with one hostile value ------------------------------------
def _copy_scenario(tmp_path: Path, **replace: str) -> Path:
    for name in ("A.yaml", "agents.yaml", "frisco_airspace.yaml", "sim.yaml"):
        text = (SCENARIOS / name).read_text()
        for old, new in replace.items():
            text = text.replace(old, new)
        (tmp_path / name).write_text(text)
    return tmp_path / "A.yaml"


@pytest.mark.parametrize("old, new, file, says", [
    ("min_headway_s: 30", "min_headway_s: .inf", "A.yaml", "not a finite number"),
    ("min_headway_s: 30", "min_headway_s: 1e-300", "A.yaml", "greater than or equal to 0.5"),
    ("dt_s: 1.0", "dt_s: 1e-9", "sim.yaml", "greater than or equal to 0.05"),
    ("time_cap_s: 1800", "time_cap_s: 1e300", "sim.yaml", "less than or equal to"),
    ("per_route: 5", "per_route: 2020-13-45", "A.yaml", "valid integer"),
])
def test_non_finite_and_absurd_scenario_values(tmp_path, old, new, file, says):
    scen = _copy_scenario(tmp_path, **{old: new})
    assert new in (tmp_path / file).read_text()
    assert_refused(["simulate", str(scen)], tmp_path, f"{tmp_path / file}:", says)


def test_example_with_a_non_mapping_ownship(tmp_path):
    text = RULES.read_text()
    assert "given: {ownship: {speed_mps: 20}}" in text
    bad = tmp_path / "rules.yaml"
    bad.write_text(text.replace("given: {ownship: {speed_mps: 20}}", "given: {ownship: 5}"))
    out = assert_refused(["rules", "test", str(bad)], tmp_path, f"{bad}:")
    assert "given.ownship: Input should be a valid dictionary" in out


def test_nan_observation_is_refused_with_its_line(tmp_path):
    from toolkit.prompts.probes import probes

    good = probes()[1].model_dump_json()
    obs = tmp_path / "obs.jsonl"
    obs.write_text(good + "\n" + good.replace('"max_speed_mps":44.88', '"max_speed_mps":NaN') + "\n")
    assert '"max_speed_mps":NaN' in obs.read_text()
    out = assert_refused(["rules", "decide", str(RULES), "-i", str(obs)], tmp_path, f"{obs}:2: ownship.max_speed_mps")
    assert "finite" in out


def test_explain_index_out_of_range(tmp_path):
    obs = _observations(tmp_path)
    assert_refused(["rules", "explain", str(RULES), "-i", str(obs), "--index", "3"], tmp_path, str(obs),
                   "--index 3 is out of range: the file has 3 observations")
    code, out, _, _ = invoke(["rules", "explain", str(RULES), "-i", str(obs), "--index", "2"], tmp_path)
    assert code == 0 and out.startswith("# observation 2"), out


def _observations(folder: Path) -> Path:
    from toolkit.prompts.probes import probes

    path = folder / "obs.jsonl"
    path.write_text("".join(o.model_dump_json() + "\n" for o in probes()))
    return path


@pytest.mark.parametrize("target", ["folder", "under_a_file"])
def test_output_that_is_a_folder_or_under_a_file(tmp_path, target):
    out = tmp_path / "existing"
    if target == "folder":
        out.mkdir()
        (out / "keep.txt").write_text("keep")
        path, names = out, f"{out}: is a folder"
    else:
        out.write_text("a file")
        path, names = out / "decisions.jsonl", f"{out / 'decisions.jsonl'}: {out} is a file, not a folder"
    assert_refused(["rules", "decide", str(RULES), "-i", str(_observations(tmp_path)), "-o", str(path)],
                   tmp_path, names)


@pytest.mark.parametrize("code, words", [(errno.ENOSPC, "No space left on device"),
                                         (errno.EROFS, "Read-only file system"),
                                         (errno.EACCES, "Permission denied")])
def test_write_errors_are_one_line_and_leave_no_temp_file(tmp_path, monkeypatch, code, words):
    """A full disk, a read-only mount, a folder one may not write (as root, chmod cannot show it):
    the write fails, the error names the file, and the temp file is gone."""
    import toolkit.files as files

    real = files.os.fdopen

    class Failing:
        def __init__(self, fd, mode):
            self.fh = real(fd, mode)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, data):
            raise OSError(code, os.strerror(code), str(target))

    target = tmp_path / "decisions.jsonl"
    observations = _observations(tmp_path)
    monkeypatch.setattr(files.os, "fdopen", Failing)
    out = assert_refused(["rules", "decide", str(RULES), "-i", str(observations), "-o", str(target)], tmp_path,
                         f"{target}: {words}")
    assert out.strip() == f"error: {target}: {words}"


def test_dataset_spec_that_is_a_list_with_a_set(tmp_path):
    spec = tmp_path / "dataset.yaml"
    spec.write_text("- name: x\n")
    assert_refused(["build-dataset", str(spec), "--set", "episodes=2", "--out", str(tmp_path / "o")], tmp_path,
                   f"{spec}:1: expected a mapping at the top level, got list")


def test_render_split_that_does_not_exist(tmp_path):
    import datasets

    from toolkit.prompts.probes import probes

    out = tmp_path / "built"
    obs = probes()[1]
    datasets.DatasetDict({"train": datasets.Dataset.from_dict({
        "observation": [obs.model_dump_json()], "action": ["hold"], "episode": [0], "step": [0],
        "agent_id": ["P01"], "rule_id": ["near_clear"]})}).save_to_disk(str(out))
    spec = ROOT / "experiments" / "datasets" / "default.yaml"
    args = ["render", str(spec), "--set", f"output.dir={out}"]
    assert_refused([*args, "--split", "nosuch"], tmp_path, str(out), "--split nosuch: no such split; the dataset "
                                                                     "has train")
    assert_refused([*args, "--index", "1"], tmp_path, f"{out}: --index 1 is out of range: split 'train' has 1 rows")
    code, text, _, _ = invoke(args, tmp_path)
    assert code == 0 and text.startswith("# train[0]"), text


def test_train_refuses_a_bad_set_before_importing_trl(tmp_path):
    """`train --set max_steps=abc` used to fail after ~25 s of TRL/transformers set-up."""
    probe = ("import sys\nfrom typer.testing import CliRunner\nfrom toolkit.cli import app\n"
             f"r = CliRunner().invoke(app, ['train', 'sft', {str(ROOT / 'experiments' / 'sft_tiny_cpu.yaml')!r}, "
             "'--set', 'max_steps=abc'])\n"
             "print(json.dumps([r.exit_code, r.output, 'trl' in sys.modules, 'transformers' in sys.modules]))")
    done = subprocess.run([sys.executable, "-c", "import json\n" + probe], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    code, out, trl, transformers = json.loads(done.stdout.strip().splitlines()[-1])
    assert code == 2 and "trainer.max_steps: Input should be a valid integer" in out and "(set by --set)" in out
    assert out.startswith(f"error: {ROOT / 'experiments' / 'sft_tiny_cpu.yaml'}:")
    assert not trl and not transformers


def test_limits_hold_for_the_address_space_used_above():
    """The child-process limit is real: a 3 GiB allocation under it fails."""
    done = subprocess.run([sys.executable, "-c", "import resource; resource.setrlimit(resource.RLIMIT_AS, "
                           "(2 << 30, 2 << 30)); b = bytearray(3 << 30)"], capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "MemoryError" in done.stderr


@pytest.mark.parametrize("args, says", [
    (["build-dataset", "--bogus"], "error: toolkit build-dataset: No such option: --bogus"),
    (["evaluate", "offline", "rules", "--limit", "abc"],
     "error: toolkit evaluate offline: Invalid value for '--limit': Input should be a valid integer"),
    (["evaluate", "offline", "rules", "--limit", "0"], "error: toolkit evaluate offline: Invalid value for '--limit'"),
    (["rules", "decide"], "error: toolkit rules decide: Missing argument 'spec'"),
])
def test_command_line_usage_errors_are_one_line(tmp_path, args, says):
    """The command line's own errors (typer/click parsing) read as every other bad input: one
    `error:` line on stderr, exit 2, no framed box, nothing written."""
    done = subprocess.run([sys.executable, "-m", "toolkit.cli", *args], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(says) and done.stderr.count("\n") == 1, done.stderr
    assert "╭" not in done.stderr + done.stdout and not list(tmp_path.iterdir())
