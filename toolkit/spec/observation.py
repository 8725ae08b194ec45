"""The rule engine's input: one ownship and its (up to) two closest front intruders.

Modelled on Appendix B of the paper. The simulation produces it, the rule engine
decides on it, the prompt templates describe it, and datasets store it verbatim.
"""

from __future__ import annotations

import json
from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field

Action = Literal["accelerate", "hold", "decelerate"]
ACTIONS: tuple[str, ...] = ("accelerate", "hold", "decelerate")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Aircraft(_Strict):
    id: str
    type: str = Field(description="aircraft model name, e.g. 'Amazon Prime Air - MK30 Model'")
    config: Literal["X", "Y"] = Field(description="kinematic configuration (Table 1): X strong, Y weak")
    lat: float
    lon: float
    alt_m: float
    heading_deg: float
    speed_mps: float
    route_id: str
    next_wpt_id: str
    next_wpt_type: str = Field(description="waypoint role, e.g. Merge, Intersection, Route")
    dist_to_next_wpt_m: float = Field(ge=0)
    last_action: Action = "hold"


class Ownship(Aircraft):
    min_speed_mps: float
    max_speed_mps: float
    accel_mps2: float = Field(gt=0, description="speed change per second of one action")
    desired_speed_mps: float
    sensing_range_m: float = Field(gt=0)
    had_nmac: bool = False


class Intruder(Aircraft):
    distance_m: float = Field(ge=0)
    time_to_collision_s: Optional[float] = Field(None, description="null when the two never meet")
    same_route: bool
    ahead: bool = Field(description="closer than the ownship to the ownship's next waypoint")


class Observation(_Strict):
    ownship: Ownship
    intruders: list[Intruder] = Field(default_factory=list, max_length=2,
                                      description="closest first, within the ownship's sensing range")


OWNSHIP_FIELDS = tuple(Ownship.model_fields)
INTRUDER_FIELDS = tuple(Intruder.model_fields)


def json_schema() -> str:
    return json.dumps(Observation.model_json_schema(), indent=2)
