"""Hostile templates (issue 10): no code runs, no file outside the folder is read, every
resource is bounded, and every refusal is one line naming the template (and the line).

The corpus (tests/hostile/templates/*.j2) holds one attack per file; its first line says
which shipped template it replaces and what the error must say:
`{#- as: user.j2 | expect: integer too large | line: 2 -#}` (`expect` alternatives are
separated by `|`, `link: NAME=TARGET` makes a symlink, `pad: N` pads the file with a comment
to N bytes, `bytes: HEX` appends raw bytes, `file:` names the template the error must name
when it is not the replaced one). Files without `as:` are helpers that every
case's folder holds as well. All cases load in one subprocess limited to 2 GiB of address
space, each timed.
"""

import json
import re
import shutil
import subprocess
import sys
import types
from pathlib import Path

import pytest
from jinja2.exceptions import SecurityError, UndefinedError

from tests.prompts.conftest import DESCRIPTORS, ROOT, TEMPLATES, parameters, renderer  # noqa: F401 (fixtures)
from toolkit.prompts import load_renderer, sandbox
from toolkit.prompts.probes import probes
from toolkit.spec.observation import Ownship
from toolkit.spec.rewards import ActionParser
from toolkit.spec.source import SpecError

CORPUS = Path(__file__).parent / "templates"
MEMORY_LIMIT = 2 * 1024 ** 3
SECONDS_PER_CASE = 15.0
HEADER = re.compile(r"\{#-?\s*(.*?)\s*-?#\}")


def header(path: Path) -> dict[str, str]:
    m = HEADER.match(path.read_text().splitlines()[0])
    fields = [f.split(":", 1) for f in re.split(r"\s\|\s", m.group(1))] if m else []
    return {k.strip(): v.strip() for k, *v in fields for v in v}


CASES = sorted(p.name for p in CORPUS.glob("*.j2") if "as" in header(p))
HELPERS = sorted(p for p in CORPUS.glob("*.j2") if "as" not in header(p))

RUNNER = """
import json, resource, sys, time
resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
from toolkit.prompts.renderer import Renderer
from toolkit.spec.descriptors import load_descriptors
from toolkit.spec.rules import load_rulespec
from toolkit.spec.source import SpecError
root = sys.argv[1]
params = load_rulespec(root + '/rulespecs/deconfliction.yaml').parameters
descriptors = load_descriptors(root + '/rulespecs/descriptors.yaml', params)
out = {{}}
for folder in sys.argv[2:]:
    t0 = time.perf_counter()
    try:
        Renderer(descriptors, folder, params)
        error = None
    except SpecError as exc:
        error = {{"text": str(exc), "file": str(exc.file), "line": exc.line}}
    out[folder] = {{"error": error, "seconds": time.perf_counter() - t0}}
out["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps(out))
"""


def folder_for(case: str, base: Path) -> tuple[Path, Path]:
    """A copy of the shipped templates with the case in place; (folder, marker file)."""
    folder, marker = base / case.removesuffix(".j2") / "templates", base / case.removesuffix(".j2") / "marker"
    shutil.copytree(TEMPLATES, folder)
    for helper in HELPERS:
        shutil.copy(helper, folder / helper.name)
    meta = header(CORPUS / case)
    text = (CORPUS / case).read_text().replace("MARKER", str(marker))
    if "pad" in meta:
        text += "{#" + "x" * (int(meta["pad"]) - len(text) - 4) + "#}"
    (folder / meta["as"]).write_bytes(text.encode() + bytes.fromhex(meta.get("bytes", "")))
    if "link" in meta:
        name, target = meta["link"].split("=")
        (folder / name).unlink(missing_ok=True)
        (folder / name).symlink_to(target)
    return folder, marker


@pytest.fixture(scope="module")
def corpus_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("hostile")
    folders = {case: folder_for(case, base) for case in CASES}
    proc = subprocess.run([sys.executable, "-c", RUNNER.format(limit=MEMORY_LIMIT), str(ROOT),
                           *(str(f) for f, _ in folders.values())],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout)
    return {case: (results[str(folder)], folder, marker) for case, (folder, marker) in folders.items()}, results


@pytest.mark.parametrize("case", CASES)
def test_a_hostile_template_is_refused_in_one_line(corpus_run, case):
    results, _ = corpus_run
    result, folder, marker = results[case]
    meta = header(CORPUS / case)
    error = result["error"]
    assert error is not None, f"{case} loaded"
    text = error["text"]
    assert "\n" not in text and "Traceback" not in text
    assert any(e in text for e in meta["expect"].split("|")), text
    assert error["file"] == str(folder / meta.get("file", meta["as"])), text
    if "line" in meta:
        assert error["line"] == int(meta["line"]), text
    assert result["seconds"] < SECONDS_PER_CASE, (case, result["seconds"])
    assert not marker.exists(), "the template ran a command"
    assert "root:" not in text  # nothing of /etc/passwd


def test_the_whole_corpus_stays_under_the_memory_bound(corpus_run):
    _, results = corpus_run
    assert results["peak_rss_bytes"] < MEMORY_LIMIT


def pickle_payload(marker: Path) -> str:
    """The string literal of the corpus's pickle case, unescaped as Jinja does."""
    text = (CORPUS / "pickle_parse_raw.j2").read_text().replace("MARKER", str(marker))
    literal = re.search(r'parse_raw\("(.*?)"', text).group(1)
    return literal.encode("ascii", "backslashreplace").decode("unicode-escape")


def test_the_pickle_payload_runs_a_command_outside_the_sandbox(tmp_path):
    """The corpus's payload is live: given a pydantic model, as templates were, it runs."""
    marker = tmp_path / "marker"
    with pytest.warns(DeprecationWarning), pytest.raises(Exception):
        Ownship.parse_raw(pickle_payload(marker), proto="pickle", allow_pickle=True)
    assert marker.exists()


# -- every object a template can reach --------------------------------------------------

REACHABLE = ["ownship", "intruders", "intruders[0]", "intruders[1]", "ownship.speed_mps", "ownship.type",
             "ownship.had_nmac", "intruders[0].time_to_collision_s", "ownship.dist_to_next_wpt_m",
             "parameters", "parameters.safe_distance_m", "actions", "actions[0]", "action", "describe",
             "range", "dict", "namespace", "joiner", "joiner()", "namespace()", "self", "loop", "caller"]
METHODS = ["parse_raw", "parse_file", "model_dump", "model_validate", "copy", "items", "keys", "get", "format",
           "format_map", "upper", "count", "index", "mro", "hex", "conjugate", "fromkeys", "update", "__class__",
           "__init__", "__globals__", "__reduce__", "__call__", "__self__"]


def expression(obj: str, call: str) -> str:
    """`obj.call` where `obj` exists: `loop` inside a loop, `caller` inside a call block."""
    if obj == "loop":
        return "{% for x in [1] %}{{ loop." + call + " }}{% endfor %}"
    if obj == "caller":
        return "{% macro m() %}{{ caller." + call + " }}{% endmacro %}{% call m() %}{% endcall %}"
    return "{{ " + obj + "." + call + " }}"


@pytest.fixture(scope="module")
def variables():
    data = sandbox.freeze(probes()[2])
    return {"ownship": data["ownship"], "intruders": data["intruders"], "action": "hold"}


@pytest.mark.parametrize("obj", REACHABLE)
def test_no_method_of_a_reachable_object_can_be_called(renderer, variables, tmp_path, obj):
    marker = tmp_path / "marker"
    arg = json.dumps(pickle_payload(marker))
    for method in METHODS:
        call = f"{method}({arg}, proto='pickle', allow_pickle=True)" if method.startswith("parse_") else f"{method}()"
        forms = [expression(obj, call), expression(obj, method), "{{ (" + obj + "|attr('" + method + "'))() }}"]
        if obj in ("loop", "caller"):
            forms.pop()  # they exist only inside their tags
        if obj == "loop" and method == "index":
            forms.pop(1)  # loop.index is the iteration number, not a method
        for source in forms:
            template = renderer.environment.from_string(source)
            with pytest.raises((SecurityError, UndefinedError)) as exc:
                sandbox.render(template, **variables)
            assert method in str(exc.value) or "not callable" in str(exc.value), (source, str(exc.value))
    assert not marker.exists()


@pytest.mark.parametrize("name, obj", [("user.j2", o) for o in ("ownship", "intruders[0]", "ownship.type",
                                                              "parameters", "actions", "describe")]
                         + [("response.j2", "action"), ("system.j2", "parameters.safe_distance_m")])
def test_a_method_call_in_a_template_fails_the_load_naming_template_and_line(tmp_path, parameters, name, obj):
    marker = tmp_path / "marker"
    shutil.copytree(TEMPLATES, tmp_path / "t")
    payload = json.dumps(pickle_payload(marker))
    text = "{% if intruders is not defined or intruders %}\n{{ " + obj + ".parse_raw(" + payload + \
           ", proto='pickle', allow_pickle=True) }}\n{% endif %}{{ action | default('') }}"
    (tmp_path / "t" / name).write_text(text)
    with pytest.raises(SpecError) as exc:
        load_renderer(DESCRIPTORS, tmp_path / "t", parameters)
    assert str(exc.value).startswith(f"{tmp_path / 't' / name}:2: ") and "parse_raw" in str(exc.value)
    assert not marker.exists()


# -- what templates can still do -----------------------------------------------------------

def test_templates_read_fields_by_attribute_or_item_even_when_named_like_a_method(renderer):
    data = {"record": sandbox.freeze({"items": 3, "speed_mps": 2.5, "nested": [{"keys": "k"}]})}
    template = renderer.environment.from_string(
        "{{ record.items }} {{ record['speed_mps'] }} {{ record.nested[0].keys }} {{ record | dictsort | first }}")
    assert sandbox.render(template, **data) == "3 2.5 k ('items', 3)"


def test_ordinary_template_features_still_work(tmp_path, parameters):
    shutil.copytree(TEMPLATES, tmp_path / "t")
    (tmp_path / "t" / "macros.j2").write_text("{% macro pair(a, b) %}{{ a }}/{{ b }}{% endmacro %}")
    (tmp_path / "t" / "system.j2").write_text(
        "{% import 'macros.j2' as m %}{% from 'macros.j2' import pair %}"
        "{% for a in actions %}{{ loop.cycle('-', '+') }}{{ a.name | upper }}{% endfor %} {{ m.pair(1, 2) }} "
        "{{ pair('x', 'y') }} {{ parameters | dictsort | map('first') | select('eq', 'safe_distance_m') | join }} "
        "{{ '%.1f' % parameters.safe_distance_m }} {% set j = joiner(', ') %}{% for i in range(3) %}{{ j() }}{{ i }}"
        "{% endfor %} {{ {'k': actions[0].name} | tojson }} {{ 300 | describe('intruder_distance') }}")
    r = load_renderer(DESCRIPTORS, tmp_path / "t", parameters)
    assert r.system == ('-ACCELERATE+HOLD-DECELERATE 1/2 x/y safe_distance_m 400.0 0, 1, 2 {"k": "accelerate"} '
                        'unsafe')


def test_frozen_data_cannot_change_and_holds_only_plain_values():
    class Speed(float):
        def parse_file(self, path):
            return open(path).read()

    data = sandbox.freeze({"ownship": probes()[0].ownship, "speeds": [Speed(1.5)], "k": (1, "a")})
    assert isinstance(data, types.MappingProxyType) and isinstance(data["ownship"], types.MappingProxyType)
    assert type(data["speeds"][0]) is float and data["k"] == (1, "a")
    with pytest.raises(TypeError):
        data["ownship"]["speed_mps"] = 0.0
    with pytest.raises(TypeError, match="templates receive plain data"):
        sandbox.freeze({"f": open})


def test_all_the_templates_together_are_bounded(tmp_path, parameters):
    shutil.copytree(TEMPLATES, tmp_path / "t")
    filler = "{#" + "x" * 60_000 + "#}"
    (tmp_path / "t" / "user.j2").write_text("{% include 'part0.j2' %}")
    for k in range(5):
        (tmp_path / "t" / f"part{k}.j2").write_text(f"{{% include 'part{k + 1}.j2' ignore missing %}}{filler}")
    with pytest.raises(SpecError, match=r"t/part4\.j2: the templates reachable from .* are over 262,144 bytes together"):
        load_renderer(DESCRIPTORS, tmp_path / "t", parameters)


def test_hashes_skip_a_symlink_out_of_the_folder(tmp_path, parameters):
    shutil.copytree(TEMPLATES, tmp_path / "t")
    (tmp_path / "t" / "secret.j2").symlink_to("/etc/passwd")
    hashes = load_renderer(DESCRIPTORS, tmp_path / "t", parameters).hashes()
    assert sorted(hashes) == ["descriptors", "templates/response.j2", "templates/system.j2", "templates/user.j2"]


def test_the_response_check_uses_the_given_reward_parser(tmp_path, parameters):
    shutil.copytree(TEMPLATES, tmp_path / "t")
    (tmp_path / "t" / "response.j2").write_text("{{ ('maintain' if action == 'hold' else action) | capitalize }}.")
    with pytest.raises(SpecError, match=r"response\.j2: the response for 'hold' \('Maintain\.', an action of .*\) reads back as no"):
        load_renderer(DESCRIPTORS, tmp_path / "t", parameters)
    parser = ActionParser(r"\b(?P<action>{actions})\b", ["accelerate", "hold", "decelerate"], {"maintain": "hold"})
    assert load_renderer(DESCRIPTORS, tmp_path / "t", parameters, parser=parser).response("hold") == "Maintain."
