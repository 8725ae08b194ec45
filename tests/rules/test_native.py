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
