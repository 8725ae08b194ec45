"""The rule engine's input: one ownship and its (up to) two closest front intruders.

Modelled on Appendix B of the paper. The simulation produces it, the rule engine
decides on it, the prompt templates describe it, and datasets store it verbatim.
`last_action` is one of the rule spec's actions (checked against the spec that reads the
observation: CompiledSpec.check_observation), or null before a drone's first decision when
the spec has no action that changes nothing.
"""

from __future__ import annotations

import json
from typing import Literal, Optional, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field

ConfigId = Literal["X", "Y"]  # Table 1's kinematic configurations (experiments/scenarios/agents.yaml)
WaypointType = Literal["Route", "Merge", "Intersection"]  # the airspace's waypoint roles


class _Strict(BaseModel):
    # a NaN or inf is an error naming its field, never a value that silently changes decisions. No
    # range bounds beyond the declared ones: toolkit.rules.smt encodes exactly this domain
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Aircraft(_Strict):
    id: str
    type: str = Field(description="aircraft model name, e.g. 'Amazon Prime Air - MK30 Model'")
    config: ConfigId = Field(description="kinematic configuration (Table 1): X strong, Y weak")
    lat: float
    lon: float
    alt_m: float
    heading_deg: float
    speed_mps: float
    route_id: str
    next_wpt_id: str
    next_wpt_type: WaypointType = Field(description="waypoint role: Route, Merge or Intersection")
    dist_to_next_wpt_m: float = Field(ge=0)
    last_action: Optional[str] = Field(None, pattern=r"^[a-z][a-z0-9_]*$",
                                       description="the action of the previous decision (a rule spec action)")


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


def _domains(model) -> dict[str, tuple[str, ...]]:
    return {name: get_args(info.annotation) for name, info in model.model_fields.items()
            if get_origin(info.annotation) is Literal}


# The string fields with a finite declared domain (field -> allowed values), the same for the
# ownship and an intruder: what a rule condition may compare them with (checked at load), and
# the domain the static analysis ranges over. Other string fields (ids, type names) are free;
# `last_action`'s domain is the rule spec's actions (its Scope.domains).
STRING_DOMAINS: dict[str, tuple[str, ...]] = _domains(Ownship)
assert STRING_DOMAINS == _domains(Intruder) and set(STRING_DOMAINS) == {"config", "next_wpt_type"}


def json_schema(actions: tuple[str, ...] | None = None) -> str:
    """The observation JSON Schema; with a spec's actions, `last_action` is one of them."""
    schema = Observation.model_json_schema()
    if actions:
        for model in ("Ownship", "Intruder"):
            schema["$defs"][model]["properties"]["last_action"]["anyOf"] = [
                {"enum": list(actions), "type": "string"}, {"type": "null"}]
    return json.dumps(schema, indent=2)
