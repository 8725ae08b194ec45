"""Hypothesis strategies for observations concentrated near the shipped spec's thresholds."""

from hypothesis import strategies as st

from toolkit.spec.observation import Observation

near_values = lambda *centres: st.one_of(  # noqa: E731
    st.sampled_from(centres), st.floats(0, 2 * max(centres), allow_nan=False),
    *[st.floats(c - 1, c + 1, allow_nan=False).map(lambda v: max(v, 0.0)) for c in centres])


@st.composite
def intruder(draw, k: int):
    return {"id": draw(st.sampled_from(["B01", "C02", "D03"])) + str(k), "type": "t",
            "config": draw(st.sampled_from("XY")), "lat": 33.15, "lon": -96.82, "alt_m": 120.0,
            "heading_deg": 0.0, "speed_mps": draw(near_values(20.0, 25.0, 30.0)), "route_id": "R1",
            "next_wpt_id": "W", "next_wpt_type": "Merge", "dist_to_next_wpt_m": 900.0,
            "last_action": "hold", "distance_m": draw(near_values(150.0, 400.0)),
            "time_to_collision_s": draw(st.one_of(st.none(), st.floats(0, 300))),
            "same_route": draw(st.booleans()), "ahead": draw(st.booleans())}


@st.composite
def observations(draw):
    speed = draw(near_values(20.0, 25.0, 30.0, 36.33, 8.55))
    own = {"id": draw(st.sampled_from(["A01", "A02", "E05"])), "type": "t", "config": "X", "lat": 33.15,
           "lon": -96.82, "alt_m": 120.0, "heading_deg": 0.0, "speed_mps": speed, "min_speed_mps": 0.0,
           "max_speed_mps": draw(st.sampled_from([44.88, 30.12])), "accel_mps2": draw(st.sampled_from([1.71, 1.02])),
           "desired_speed_mps": draw(near_values(25.0, 30.0)), "route_id": "R1", "next_wpt_id": "W",
           "next_wpt_type": "Merge", "dist_to_next_wpt_m": draw(near_values(400.0)),
           "sensing_range_m": 1000.0, "last_action": "hold", "had_nmac": False}
    intr = sorted([draw(intruder(k)) for k in range(draw(st.integers(0, 2)))], key=lambda i: i["distance_m"])
    return Observation.model_validate({"ownship": own, "intruders": intr})
