"""The default prompt determines the rule label: identical prompts never carry different actions.

Observations are drawn on and next to every threshold the rules compare (exact edges and their
float neighbours), rendered without numbers, and labelled by the engine. The one thing a
prompt cannot show is the seeded coin of the equal-speed tie-break, which hashes the drone
ids, so the ids are fixed here; with varying ids only those tie cases could disagree.
"""

import math

import numpy as np
import pytest

from tests.prompts.conftest import DESCRIPTORS, RULES, TEMPLATES
from toolkit.prompts import load_renderer
from toolkit.rules import load_engine
from toolkit.spec.observation import Observation

CONFIGS = {"X": (44.88, 1.71), "Y": (30.12, 1.02)}


def around(rng, *values):
    """One of the values, a float neighbour of one, or (half the time) anything nearby."""
    v = float(rng.choice(values))
    return float(rng.choice([v, math.nextafter(v, -math.inf), math.nextafter(v, math.inf)]))


def draw(rng, p: dict[str, float]) -> Observation:
    config = str(rng.choice(list(CONFIGS)))
    vmax, accel = CONFIGS[config]
    step = accel * p["decision_interval_s"]
    desired = float(rng.uniform(20, 40))
    speed = around(rng, vmax - step, step, desired) if rng.random() < 0.5 else float(rng.uniform(0, vmax))
    base = dict(type="t", config=config, lat=33.15, lon=-96.82, alt_m=120.0, heading_deg=0.0, route_id="R1",
                next_wpt_id="W", next_wpt_type="Merge", last_action="hold")
    wpt = around(rng, p["safe_distance_m"]) if rng.random() < 0.5 else float(rng.uniform(0, 3000))
    own = dict(base, id="A01", speed_mps=speed, min_speed_mps=0.0, max_speed_mps=vmax, accel_mps2=accel,
               desired_speed_mps=desired, dist_to_next_wpt_m=wpt, sensing_range_m=1000.0)
    distances = sorted(around(rng, p["collision_distance_m"], p["safe_distance_m"]) if rng.random() < 0.5
                       else float(rng.uniform(0, 1000)) for _ in range(rng.integers(0, 3)))
    intruders = [dict(base, id=f"B0{k}", dist_to_next_wpt_m=1000.0, distance_m=d,
                      speed_mps=around(rng, speed) if rng.random() < 0.5 else float(rng.uniform(15, 45)),
                      time_to_collision_s=None if rng.random() < 0.3 else float(rng.uniform(0, 200)),
                      same_route=bool(rng.random() < 0.5), ahead=bool(rng.random() < 0.5))
                 for k, d in enumerate(distances)]
    return Observation.model_validate({"ownship": own, "intruders": intruders})


@pytest.mark.parametrize("overrides", [None, {"safe_distance_m": 300, "collision_distance_m": 100}])
def test_identical_prompts_carry_one_action(overrides):
    engine = load_engine(RULES, overrides)
    renderer = load_renderer(DESCRIPTORS, TEMPLATES, engine.parameters)
    rng = np.random.default_rng(7)
    observations = [draw(rng, engine.parameters) for _ in range(4000)]
    decisions = engine.decide_batch(observations)
    seen: dict[str, tuple[str, int]] = {}
    for k, (obs, d) in enumerate(zip(observations, decisions)):
        prompt = renderer.user_prompt(obs)
        first = seen.setdefault(prompt, (d.action, k))
        assert first[0] == d.action, f"same prompt, {first[0]} for #{first[1]}, {d.action} for #{k}:\n{prompt}"
    fired = {d.rule_id for d in decisions} | {d.override_id for d in decisions if d.override_id}
    assert fired >= set(engine.rule_ids) - {"near_collision_tie_yield"} | {"speed_limit"}  # fixed ids: one coin side
    assert len(seen) > 500
