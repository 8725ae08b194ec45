"""Probe observations rendered at load time, so template errors surface before any simulation.

Jinja finds an undefined name only on the path it renders, so the probes take every branch
a prompt template is likely to have: no intruder, one, two; ahead and behind; same and other
route; a null and a numeric time to collision; every action.
"""

from __future__ import annotations

from toolkit.spec.observation import Observation

_AIRCRAFT = dict(type="Google Wing Hummingbird", config="X", lat=33.15, lon=-96.82, alt_m=121.92,
                 heading_deg=90.0, speed_mps=30.0, route_id="R1", next_wpt_id="WP6",
                 next_wpt_type="Intersection", dist_to_next_wpt_m=1500.0)
_OWNSHIP = dict(_AIRCRAFT, id="P01", min_speed_mps=0.0, max_speed_mps=44.88, accel_mps2=1.71,
                desired_speed_mps=33.0, sensing_range_m=1000.0)
_INTRUDERS = [
    dict(_AIRCRAFT, id="P02", speed_mps=25.0, dist_to_next_wpt_m=1200.0, distance_m=300.0,
         time_to_collision_s=None, same_route=True, ahead=True),
    dict(_AIRCRAFT, id="P03", route_id="R2", dist_to_next_wpt_m=1600.0, distance_m=450.0,
         time_to_collision_s=42.0, same_route=False, ahead=False),
]


def probes() -> list[Observation]:
    return [Observation.model_validate({"ownship": _OWNSHIP, "intruders": _INTRUDERS[:n]}) for n in range(3)]
