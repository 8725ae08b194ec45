"""The scalar and the numpy batch paths of the native engine agree on random observations."""

from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.rules import load_engine
from tests.rules.strategies import observations

ENGINE = load_engine("rulespecs/deconfliction.yaml", seed=3)


@settings(max_examples=300, deadline=None)
@given(st.lists(observations(), min_size=1, max_size=20))
def test_scalar_equals_batch(batch):
    assert ENGINE.decide_batch(batch) == [ENGINE.decide(o) for o in batch]


def test_coin_gives_the_pair_opposite_actions():
    from toolkit.rules.codegen import coin_value
    for a, b in [("A01", "B02"), ("X9", "X10"), ("D02", "C04")]:
        assert coin_value(7, a, b) != coin_value(7, b, a)


KERNEL_SPEC = """\
name: kernel corners
hit_policy: FIRST
parameters:
  safe_distance_m: {value: 400, unit: m}
  scale: {value: 100, unit: "1"}
features:
  crowd: len(intruders) * 100 + scale - scale
  close: any(i.distance_m <= safe_distance_m and i.ahead for i in intruders)
  close_same: any(i.distance_m <= safe_distance_m and i.ahead and i.same_route for i in intruders)
  ratio: ownship.dist_to_next_wpt_m / (ownship.speed_mps - ownship.speed_mps)
  spread: abs(min(ownship.speed_mps, 30) - max(ownship.desired_speed_mps, 20))
  lucky: any(coin(ownship.id, i.id) for i in intruders if i.same_route)
  ttc_known: all(known(i.time_to_collision_s) for i in intruders)
rules:
  - {id: never, when: "not true", then: hold}
  - {id: crowded, when: crowd > 150 and close, then: decelerate}
  - {id: tie, when: "close_same and (lucky or coin(ownship.id, intruders[0].id))", then: accelerate}
  - {id: same, when: close_same, then: decelerate}
  - {id: echo, when: ratio > 0 and spread < 3, then: accelerate}
  - {id: known, when: "ttc_known and ownship.config == 'X'", then: hold}
  - {id: rest, when: "true", then: hold}
overrides:
  - {id: repeat, when: "action == ownship.last_action and action != 'hold'", then: hold}
"""


def test_kernel_matches_scalar_on_every_construct(tmp_path):
    """Constructs the shipped spec lacks: counts in arithmetic (no small-integer overflow),
    constant conditions, a coin inside a loop and under `or`, division by zero, the action's
    name compared with a field; and each shared subexpression computed once."""
    import math

    from hypothesis import HealthCheck

    from toolkit.rules.codegen import batch_inputs, truth_values

    path = tmp_path / "corners.yaml"
    path.write_text(KERNEL_SPEC)
    engine = load_engine(path, seed=5)
    src = engine._kernel.source
    assert src.count("(I['distance_m'] <= P['safe_distance_m'])") == 1  # shared by two features
    assert "X['action']" in engine._override_kernel.source

    @settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(st.lists(observations(), min_size=1, max_size=20))
    def check(batch):
        for k, o in enumerate(batch):  # let the override see a repeated action sometimes
            o.ownship.last_action = ["accelerate", "decelerate", "hold"][k % 3]
        assert engine.decide_batch(batch) == [engine.decide(o) for o in batch]
        F = truth_values(engine.evaluate(*batch_inputs(batch, engine.fields))[0])
        for r, o in enumerate(batch):
            for name, value in engine.features(o).items():
                got = F[name][r].item()  # a condition: 1.0, 0.0 or NaN (missing: None in the scalar path)
                value = math.nan if value is None else value
                assert got == value or (math.isnan(got) and math.isnan(value)), (name, got, value)

    check()
