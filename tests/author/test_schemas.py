"""JSON Schemas for editors (issue 13 point 5): generated from the pydantic models, kept in
schemas/, named by every shipped YAML's first line, and as strict as the loaders on keys."""

from __future__ import annotations

import copy
import json
import re
import subprocess
from pathlib import Path

import jsonschema
import pytest
from typer.testing import CliRunner

from tests.conftest import ROOT
from toolkit.cli import app
from toolkit.spec.schemas import KINDS, json_schema, model
from toolkit.spec.source import SpecError, read_yaml, validate

FIRST_LINE = re.compile(r"^# yaml-language-server: \$schema=(\S+)\n")
SHIPPED_FOLDERS = ("rulespecs", "experiments")     # the declared files users copy and edit (not test inputs)
SHIPPED = sorted(subprocess.run(["git", "ls-files", "--", *(f"{d}/*.{e}" for d in SHIPPED_FOLDERS for e in ("yaml", "yml"))],
                                cwd=ROOT, capture_output=True, text=True, check=True).stdout.split())
runner = CliRunner()


def _kind_of(path: str) -> tuple[str, Path]:
    """The schema a shipped file's first line names: (kind, resolved schema file)."""
    head = FIRST_LINE.match((ROOT / path).read_text(encoding="utf-8"))
    assert head, f"{path} does not start with a yaml-language-server $schema line"
    target = ((ROOT / path).parent / head.group(1)).resolve()
    assert target.parent == ROOT / "schemas" and target.is_file(), f"{path}: {head.group(1)} is not in schemas/"
    return target.stem, target


def _validator(kind: str) -> jsonschema.Draft202012Validator:
    schema = json_schema(kind)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.mark.parametrize("kind", list(KINDS))
def test_the_kept_schema_is_what_the_command_prints(kind):
    result = runner.invoke(app, ["schema", kind])
    assert result.exit_code == 0, result.output
    kept = (ROOT / "schemas" / f"{kind}.json").read_text(encoding="utf-8")
    assert result.output == kept, f"schemas/{kind}.json is stale: run `toolkit schema --write schemas`"


def test_every_kept_schema_has_a_kind():
    assert sorted(p.stem for p in (ROOT / "schemas").glob("*.json")) == sorted(KINDS)


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_object_rejects_unknown_keys(kind):
    def objects(node):
        if isinstance(node, dict):
            if "properties" in node:
                yield node
            for v in node.values():
                yield from objects(v)
        elif isinstance(node, list):
            for v in node:
                yield from objects(v)

    # trainer and lora sections take any key of TRL's / peft's config dataclasses (checked against
    # those dataclasses when the experiment loads); their common numbers are typed here
    open_by_design = {"TrainerNumbers", "LoraNumbers"}
    found = [o for o in objects(json_schema(kind)) if o.get("title") not in open_by_design]
    assert found and all(o.get("additionalProperties") is False for o in found)


@pytest.mark.parametrize("path", SHIPPED)
def test_every_shipped_file_names_its_schema_and_validates(path):
    kind, _ = _kind_of(path)
    errors = [f"{list(e.absolute_path)}: {e.message}" for e in _validator(kind).iter_errors(read_yaml(ROOT / path).data)]
    assert not errors, errors


def test_every_kind_has_a_shipped_file():
    assert {_kind_of(p)[0] for p in SHIPPED} == set(KINDS)


def _misspell(data: dict, path: tuple) -> dict:
    """A copy of `data` with the key at `path` renamed by a dropped letter ('when' -> 'whn')."""
    out = copy.deepcopy(data)
    node = out
    for step in path[:-1]:
        node = node[step]
    key = path[-1]
    node[key[:1] + key[2:]] = node.pop(key)
    return out


# a shipped file of each kind and the key to misspell (top level and nested)
MISSPELT = [("rulespecs/deconfliction.yaml", ("hit_policy",)), ("rulespecs/deconfliction.yaml", ("rules", 0, "when")),
            ("rulespecs/descriptors.yaml", ("descriptors",)), ("rulespecs/rewards.yaml", ("components",)),
            ("experiments/datasets/default.yaml", ("episodes",)), ("experiments/scenarios/A.yaml", ("traffic", "per_route")),
            ("experiments/scenarios/sim.yaml", ("dt_s",)), ("experiments/sft_tiny_cpu.yaml", ("stage",)),
            ("experiments/eval_tiny_cpu.yaml", ("llm_agents",))]


@pytest.mark.parametrize("path,key", MISSPELT)
def test_a_misspelt_key_is_rejected_by_the_schema_and_the_loader(path, key):
    kind, _ = _kind_of(path)
    source = read_yaml(ROOT / path)
    bad = _misspell(source.data, key)
    errors = list(_validator(kind).iter_errors(bad))
    assert errors and any("Additional properties are not allowed" in e.message for e in errors)
    source.data = bad
    with pytest.raises(SpecError):     # the loader refuses it too (first error: the extra or the missing key)
        validate(model(kind), source)


def test_unknown_kind_is_one_error_line():
    result = runner.invoke(app, ["schema", "rulespecs"])
    assert result.exit_code == 2 and "unknown schema kind 'rulespecs'" in result.output


def test_write_regenerates_every_kind(tmp_path):
    result = runner.invoke(app, ["schema", "--write", str(tmp_path)])
    assert result.exit_code == 0, result.output
    for kind in KINDS:
        assert json.loads((tmp_path / f"{kind}.json").read_text()) == json_schema(kind)
