"""Rendering: the paper's prompt shape, 0/1/2 intruders, determinism, and template errors with file and line."""

import json
import shutil
import subprocess
import sys

import pytest

from tests.prompts.conftest import DESCRIPTORS, ROOT, TEMPLATES, line_of
from toolkit.prompts import load_renderer
from toolkit.prompts.probes import probes
from toolkit.spec.rules import load_rulespec
from toolkit.spec.source import SpecError

RESPONSE = "The recommended action is: Hold."


def appendix_b():
    """Appendix B's record, as the rule spec's first example holds it (labelled Hold there)."""
    return load_rulespec(ROOT / "rulespecs" / "deconfliction.yaml").examples[0][1]


def test_response_reads_as_in_the_paper(renderer):
    assert renderer.response("hold") == RESPONSE
    assert renderer.render(appendix_b(), "hold").response == RESPONSE
    assert [renderer.response(a) for a in ("accelerate", "decelerate")] == \
        ["The recommended action is: Accelerate.", "The recommended action is: Decelerate."]
    assert renderer.completion_messages("hold") == [{"role": "assistant", "content": RESPONSE}]
    with pytest.raises(ValueError, match="unknown action 'climb'"):
        renderer.response("climb")


def test_system_prompt_states_role_objective_and_format(renderer):
    s = renderer.system
    assert "tactical deconfliction assistant" in s and "Safety" in s and "collision" in s
    assert '"The recommended action is: <action>."' in s and "Accelerate, Hold, Decelerate" in s
    assert not s.endswith("\n")


def test_appendix_b_record_reads_qualitatively(renderer):
    user = renderer.user_prompt(appendix_b())
    assert "next waypoint, of type Intersection, is at a long distance" in user
    assert "flying slightly above its desired speed" in user
    # the record lists D02 (1074.77 m, TTC 116.05 s) before C04 (501.82 m, no TTC), as printed
    assert "Intruder 1 (the closest):\n- Its distance from the ownship is very safe." in user
    assert "Intruder 2:\n- Its distance from the ownship is safe." in user
    assert "Time to collision: very long." in user and "Time to collision: never (not closing in)." in user
    assert "a moderately lower speed compared to the ownship" in user
    assert not any(ch.isdigit() for ch in user.replace("Intruder 1", "").replace("Intruder 2", ""))
    assert user.splitlines()[-1].startswith("Which action do you recommend for the ownship? Reply exactly")


@pytest.mark.parametrize("n", [0, 1, 2])
def test_zero_one_or_two_intruders(renderer, n):
    user = renderer.user_prompt(probes()[n])
    assert user.count("\nIntruder ") == n
    assert ("No intruder heading to the same waypoint" in user) == (n == 0)
    assert ("(the closest)" in user) == (n == 2)
    if n:  # the first probe intruder has a null time to collision, the second 42 s (> 24 decisions of 1 s)
        assert "Time to collision: never (not closing in)." in user
    if n == 2:
        assert "Time to collision: very long." in user and "behind the ownship, on a different route" in user
    assert "\n\n\n" not in user and not user.endswith("\n")


def test_messages_accept_a_stored_dict_observation(renderer):
    obs = probes()[2]
    messages = renderer.prompt_messages(obs.model_dump(mode="json"))
    assert [m["role"] for m in messages] == ["system", "user"]
    assert messages[1]["content"] == renderer.user_prompt(obs)


def test_rendering_is_deterministic_across_loads_and_processes(renderer, parameters):
    obs = probes()[2]
    again = load_renderer(DESCRIPTORS, TEMPLATES, parameters)
    assert again.render(obs, "hold") == renderer.render(obs, "hold") == renderer.render(obs, "hold")
    code = ("import sys, json; from toolkit.prompts import load_renderer; from toolkit.prompts.probes import probes;"
            "r = load_renderer(sys.argv[1], sys.argv[2], json.loads(sys.argv[3]));"
            "sys.stdout.write(r.user_prompt(probes()[2]))")
    outputs = {subprocess.run([sys.executable, "-c", code, str(DESCRIPTORS), str(TEMPLATES), json.dumps(parameters)],
                              env={"PYTHONHASHSEED": seed, "PATH": ""}, capture_output=True, text=True,
                              check=True, cwd=ROOT).stdout for seed in ("1", "2")}
    assert outputs == {renderer.user_prompt(obs)}


def test_a_changed_threshold_changes_the_prompt(renderer, parameters):
    obs = probes()[1]  # one intruder at 300 m: unsafe under the 400 m safe distance
    assert "distance from the ownship is unsafe" in renderer.user_prompt(obs)
    by_set = load_renderer(DESCRIPTORS, TEMPLATES, parameters, {"intruder_distance.edges[1]": 250})
    by_rule = load_renderer(DESCRIPTORS, TEMPLATES, load_rulespec(ROOT / "rulespecs" / "deconfliction.yaml",
                                                                  {"safe_distance_m": 250}).parameters)
    assert by_set.user_prompt(obs).replace("is safe.", "is unsafe.") == renderer.user_prompt(obs)
    # the rule parameter moves every edge that names it: the waypoint's 5 * safe_distance_m too
    assert "distance from the ownship is safe" in by_rule.user_prompt(obs)
    assert "waypoint, of type Intersection, is at a long distance" in by_rule.user_prompt(obs)
    assert by_set.hashes()["descriptors"] != renderer.hashes()["descriptors"]


def test_hashes_cover_the_descriptors_and_every_template(tmp_path, renderer, parameters):
    h = renderer.hashes()
    assert set(h) == {"descriptors", "templates/system.j2", "templates/user.j2", "templates/response.j2"}
    shutil.copytree(TEMPLATES, tmp_path / "t")
    (tmp_path / "t" / "system.j2").write_text("You advise drones.\n")
    other = load_renderer(DESCRIPTORS, tmp_path / "t", parameters).hashes()
    assert [k for k in h if h[k] != other[k]] == ["templates/system.j2"]


def broken(tmp_path, name: str, old: str, new: str):
    path = tmp_path / "t" / name
    shutil.copytree(TEMPLATES, tmp_path / "t")
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return path, text.replace(old, new, 1)


@pytest.mark.parametrize("name, old, new, message", [
    ("user.j2", "ownship.next_wpt_type", "ownshp.next_wpt_type", "'ownshp' is undefined"),
    # inside the intruder loop: only a probe with intruders reaches it
    ("user.j2", "i.distance_m |", "i.distanc_m |", "has no attribute 'distanc_m'"),
    ("user.j2", "describe('time_to_collision')", "describe('ttc')", "unknown descriptor 'ttc'"),
    ("user.j2", "{% endfor %}", "{% endfo %}", "template syntax error: Encountered unknown tag 'endfo'"),
    ("user.j2", "of type {{", "of type {{ ''.__class__ }} {{", "attribute '__class__' of 'str' object is unsafe"),
    ("user.j2", "of type {{", "of type {{ parameters.clear() }} {{", "has no attribute 'clear'"),
    ("system.j2", "{{ action.name | capitalize }}:", "{{ acton.name | capitalize }}:", "'acton' is undefined"),
    ("response.j2", "{{ action | capitalize }}", "{{ action | capitalise }}", "No filter named 'capitalise'"),
])
def test_template_errors_name_the_template_and_line(tmp_path, parameters, name, old, new, message):
    path, text = broken(tmp_path, name, old, new)
    with pytest.raises(SpecError) as exc:
        load_renderer(DESCRIPTORS, path.parent, parameters)
    msg = str(exc.value)
    assert msg.startswith(f"{path}:{line_of(text, new)}: "), msg
    assert message in msg and "\n" not in msg


def test_missing_template_is_named(tmp_path, parameters):
    shutil.copytree(TEMPLATES, tmp_path / "t")
    (tmp_path / "t" / "user.j2").unlink()
    with pytest.raises(SpecError, match=r"t/user\.j2: template not found"):
        load_renderer(DESCRIPTORS, tmp_path / "t", parameters)
