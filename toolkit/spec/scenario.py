"""Declared simulation scenarios: agent configurations, airspace, traffic draw and sim settings.

A scenario file (experiments/scenarios/*.yaml) says which routes fly and how traffic is
drawn, and names three shared files by path, relative to itself: the agent configurations
(Table 1, experiments/scenarios/agents.yaml), the airspace (waypoint graph and route pool) and the sim
settings (time step, decision interval, NMAC thresholds with their source, time cap).
Each file is validated on its own Source, so an error names the file that holds the bad
value, its line and its field; checks that span files (a route the airspace lacks, more
agents than spawn slots) name the scenario file.

Every number is finite and bounded (see each field's description), so an override such as
`traffic.min_headway_s=1e-300` or `sim.dt_s=1e-9` is refused when it loads instead of
allocating gigabytes or looping forever: dt in [0.05, 10] s, at most MAX_STEPS time steps
per episode, at most MAX_DRONES drones.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from toolkit.spec.observation import ConfigId, WaypointType  # the Observation schema's domains
from toolkit.spec.source import Source, SpecError, read_yaml, set_overrides, validate

FT = 0.3048
MAX_DRONES = 1_000        # agents in one episode
MAX_STEPS = 200_000       # time steps in one episode (time_cap_s / dt_s)
MAX_TIME_S = 86_400.0     # one day: spawn windows, decision intervals, time caps
MAX_SPEED_MPS = 300.0     # far above any small drone
MAX_DISTANCE_M = 100_000.0


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def not_below(v: float, info: ValidationInfo, low: str) -> float:
    """Field `info.field_name` must not be below the already-validated field `low`."""
    lo = info.data.get(low)
    if lo is not None and v < lo:
        raise ValueError(f"{info.field_name} ({v:g}) is below {low} ({lo:g})")
    return v


class Range(_Strict):
    min: float = Field(ge=-1e9, le=1e9)
    max: float = Field(ge=-1e9, le=1e9)

    @field_validator("max")
    @classmethod
    def _ordered(cls, v: float, info: ValidationInfo) -> float:
        return not_below(v, info, "min")


class IntRange(Range):
    min: int = Field(ge=0, le=MAX_DRONES)
    max: int = Field(ge=0, le=MAX_DRONES)


# -- agents.yaml ---------------------------------------------------------------------
class Configuration(_Strict):
    """One kinematic configuration (Table 1) and the BlueSky type that flies it."""

    description: str = ""
    display_type: str = Field(min_length=1, description="model name shown in observations and prompts")
    bluesky_type: str = Field(min_length=1, description="BlueSky/OpenAP aircraft type used for CRE")
    min_speed_mps: float = Field(ge=0, le=MAX_SPEED_MPS, description="0..300 m/s")
    max_speed_mps: float = Field(gt=0, le=MAX_SPEED_MPS, description="up to 300 m/s")
    accel_mps2: float = Field(gt=0, le=100, description="speed change per second of one speed step "
                                                        "(an action's speed_steps), up to 100 m/s2")
    sensing_range_m: float = Field(gt=0, le=MAX_DISTANCE_M, description="up to 100 km")
    desired_speed_mps: Range = Field(description="each drone's desired speed is drawn from this range")

    @field_validator("max_speed_mps")
    @classmethod
    def _speed_order(cls, v: float, info: ValidationInfo) -> float:
        return not_below(v, info, "min_speed_mps")

    @field_validator("desired_speed_mps")
    @classmethod
    def _desired_inside(cls, v: Range, info: ValidationInfo) -> Range:
        lo, hi = info.data.get("min_speed_mps"), info.data.get("max_speed_mps")
        if lo is not None and hi is not None and not (lo <= v.min and v.max <= hi):
            raise ValueError(f"[{v.min:g}, {v.max:g}] is outside the speed range [{lo:g}, {hi:g}]")
        return v


class AgentsFile(_Strict):
    SET_DEFAULT: ClassVar[str] = "configurations"  # `--set agents.X.max_speed_mps=40`

    configurations: dict[ConfigId, Configuration] = Field(min_length=1)


# -- airspace --------------------------------------------------------------------------
class Waypoint(_Strict):
    type: WaypointType
    lat: float = Field(ge=-90, le=90)
    lon: float = Field(ge=-180, le=180)
    description: str = ""


class Airspace(_Strict):
    """A waypoint graph at one altitude and a pool of routes, each a chain of waypoint ids."""

    name: str
    description: str = ""
    altitude_ft: float = Field(gt=0, le=10000, description="up to 10,000 ft")
    max_turn_deg: float = Field(gt=0, le=180, description="the largest heading change a route may make at "
                                                          "a waypoint (feeders join at shallow angles)")
    bottleneck_radius_m: float = Field(600, gt=0, le=10000, description="NMAC forensics: within this distance "
                                                                       "of a waypoint an NMAC is 'at' it")
    waypoints: dict[str, Waypoint] = Field(min_length=2, max_length=10_000)
    routes: dict[str, list[str]] = Field(min_length=1, max_length=10_000)

    @property
    def altitude_m(self) -> float:
        return self.altitude_ft * FT

    def check(self, source: Source) -> None:
        for rid, chain in self.routes.items():
            if len(chain) < 2:
                raise source.error(("routes", rid), "a route needs at least two waypoints")
            for k, wid in enumerate(chain):
                if wid not in self.waypoints:
                    raise source.error(("routes", rid, k), f"undefined waypoint {wid!r}")
                if k and chain[k - 1] == wid:
                    raise source.error(("routes", rid, k), f"waypoint {wid!r} repeats")
            for k in range(1, len(chain) - 1):
                turn = self.turn_deg(*chain[k - 1:k + 2])
                if turn > self.max_turn_deg + 1e-9:
                    raise source.error(("routes", rid, k), f"turns {turn:.1f} deg at {chain[k]!r}, more than "
                                                           f"max_turn_deg ({self.max_turn_deg:g})")

    def bearing_deg(self, a: str, b: str) -> float:
        """Initial great-circle bearing from waypoint a to b (deg, 0 = north, clockwise)."""
        p, q = self.waypoints[a], self.waypoints[b]
        la1, la2, dlon = math.radians(p.lat), math.radians(q.lat), math.radians(q.lon - p.lon)
        y = math.sin(dlon) * math.cos(la2)
        x = math.cos(la1) * math.sin(la2) - math.sin(la1) * math.cos(la2) * math.cos(dlon)
        return math.degrees(math.atan2(y, x)) % 360

    def turn_deg(self, a: str, b: str, c: str) -> float:
        """Heading change at b of a route a -> b -> c (deg, 0-180)."""
        d = (self.bearing_deg(b, c) - self.bearing_deg(a, b) + 180) % 360 - 180
        return abs(d)


# -- sim settings ----------------------------------------------------------------------
class Threshold(_Strict):
    value: float = Field(gt=0, le=MAX_DISTANCE_M, description="a distance in m, up to 100 km")
    source: str = Field(min_length=1, description="where the value comes from")


class SimSettings(_Strict):
    dt_s: float = Field(ge=0.05, le=10, description="BlueSky time step, 0.05..10 s")
    decision_interval_s: float = Field(ge=0.05, le=600, description="time between policy decisions, "
                                                                     "0.05..600 s")
    nmac_horizontal_m: Threshold
    nmac_vertical_m: Threshold
    time_cap_s: float = Field(gt=0, le=MAX_TIME_S, description="the episode ends here even if drones are still "
                                                               f"flying; up to one day and {MAX_STEPS} steps")
    on_nmac: Literal["remove", "continue"] = Field(
        "remove", description="remove: both drones of an NMAC leave the airspace at once (their flight ends, "
                              "unsuccessful); continue: they fly on")
    time_to_collision: Literal["closing_speed", "nmac_radius"] = Field(
        "closing_speed", description="closing_speed: distance / closing speed (Appendix B); nmac_radius: time "
                                     "until the distance falls to the NMAC horizontal threshold")
    intruders: Literal["front", "converging"] = Field(
        "front", description="front: drones converging on the ownship's next waypoint and closer to it "
                             "(Appendix B), and any converging drone inside the NMAC radius; converging: "
                             "every drone converging on the ownship's next waypoint, ahead or behind")

    @field_validator("decision_interval_s")
    @classmethod
    def _whole_steps(cls, v: float, info: ValidationInfo) -> float:
        dt = info.data.get("dt_s")
        if dt and abs(v / dt - round(v / dt)) > 1e-9:
            raise ValueError(f"must be a whole number of time steps (dt_s = {dt:g})")
        return v

    @field_validator("time_cap_s")
    @classmethod
    def _steps(cls, v: float, info: ValidationInfo) -> float:
        dt = info.data.get("dt_s")
        if dt and v / dt > MAX_STEPS:
            raise ValueError(f"{v:g} s at dt_s = {dt:g} is {v / dt:.0f} steps; at most {MAX_STEPS}")
        return v

    @property
    def decision_steps(self) -> int:
        return round(self.decision_interval_s / self.dt_s)


# -- the scenario file -------------------------------------------------------------------
class RouteDraw(_Strict):
    pool: list[str] = Field(min_length=1, max_length=10_000, description="routes of the airspace to draw from")
    count: IntRange = Field(description="how many routes fly; min = max = len(pool) flies them all")


class Traffic(_Strict):
    total: Optional[IntRange] = Field(None, description="agents in all, drawn per seed")
    per_route: Optional[int] = Field(None, ge=1, le=MAX_DRONES, description="agents on every active route")
    config_mix: dict[ConfigId, Annotated[float, Field(ge=0, le=1e6)]] = Field(
        min_length=1, description="relative weight of each configuration, 0..1e6")
    spawn_window_s: Range = Field(description="first and last possible spawn time, within 0..86400 s")
    min_headway_s: float = Field(ge=0.5, le=MAX_TIME_S, description="spawns on one route are at least this far "
                                                                    "apart, 0.5..86400 s")

    @model_validator(mode="after")
    def _one_count(self) -> "Traffic":
        if (self.total is None) == (self.per_route is None):
            raise ValueError("give exactly one of 'total' and 'per_route'")
        return self

    @field_validator("config_mix")
    @classmethod
    def _weights(cls, v: dict[str, float]) -> dict[str, float]:
        if any(w < 0 for w in v.values()) or not sum(v.values()) > 0:
            raise ValueError("weights must be non-negative with a positive sum")
        return v

    @field_validator("spawn_window_s")
    @classmethod
    def _window(cls, v: Range) -> Range:
        if v.min < 0:
            raise ValueError("spawn times start at 0 or later")
        if v.max > MAX_TIME_S:
            raise ValueError(f"spawn times end within {MAX_TIME_S:g} s (one day)")
        return v

    @property
    def slots_per_route(self) -> int:
        """Spawn times on one route: window start, then every min_headway_s up to window end."""
        w = self.spawn_window_s
        return int(math.floor((w.max - w.min) / self.min_headway_s + 1e-9)) + 1

    def slot_times(self) -> list[float]:
        return [self.spawn_window_s.min + k * self.min_headway_s for k in range(self.slots_per_route)]


class ScenarioFile(_Strict):
    name: str
    description: str = ""
    agents: str = Field(description="path of the agent configurations file, relative to this file")
    airspace: str = Field(description="path of the airspace file, relative to this file")
    sim: str = Field(description="path of the sim settings file, relative to this file")
    routes: RouteDraw
    traffic: Traffic


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario: every part validated and cross-checked."""

    name: str
    description: str
    path: str
    configurations: dict[str, Configuration]
    airspace: Airspace
    sim: SimSettings
    routes: RouteDraw
    traffic: Traffic
    digest: str  # sha256 of all parts after overrides: same digest, same draw per seed

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "path": self.path, "digest": self.digest,
                "configurations": {k: c.model_dump() for k, c in self.configurations.items()},
                "airspace": self.airspace.model_dump(), "sim": self.sim.model_dump(),
                "routes": self.routes.model_dump(), "traffic": self.traffic.model_dump()}


_PART_MODELS = {"agents": AgentsFile, "airspace": Airspace, "sim": SimSettings}


def load_scenario(path: str | os.PathLike, overrides: dict[str, Any] | None = None) -> Scenario:
    """Load a scenario and the files it names; `overrides` keys are dotted, e.g.
    `traffic.per_route`, `sim.dt_s`, `sim.nmac_horizontal_m` or `agents.X.max_speed_mps`."""
    source = read_yaml(path)
    if not isinstance(source.data, dict):
        raise source.error((), f"expected a mapping at the top level, got {type(source.data).__name__}")
    parts: dict[str, Source] = {}
    for key in _PART_MODELS:
        ref = source.data.get(key)
        if not isinstance(ref, str):
            raise source.error((key,), "expected the path of a YAML file")
        ref_path = Path(source.file).parent / ref
        if not ref_path.is_file():
            raise source.error((key,), f"file not found: {ref_path}")
        parts[key] = read_yaml(ref_path)
    by_part: dict[str | None, dict[str, Any]] = {}
    for key, value in (overrides or {}).items():
        head, _, rest = key.partition(".")
        target = head if head in parts and rest else None
        by_part.setdefault(target, {})[rest if target else key] = value
    for target, items in by_part.items():
        if target:
            set_overrides(parts[target], items, _PART_MODELS[target])
        else:
            set_overrides(source, items, ScenarioFile)

    scen = validate(ScenarioFile, source)
    agents = validate(AgentsFile, parts["agents"])
    airspace = validate(Airspace, parts["airspace"])
    airspace.check(parts["airspace"])
    sim = validate(SimSettings, parts["sim"])
    _cross_check(scen, airspace, agents, source)
    blob = json.dumps([scen.model_dump(), agents.model_dump(), airspace.model_dump(), sim.model_dump()],
                      sort_keys=True)
    return Scenario(scen.name, scen.description, str(path), dict(agents.configurations), airspace, sim,
                    scen.routes, scen.traffic, hashlib.sha256(blob.encode()).hexdigest())


def _cross_check(scen: ScenarioFile, airspace: Airspace, agents: AgentsFile, source: Source) -> None:
    for k, rid in enumerate(scen.routes.pool):
        if rid not in airspace.routes:
            raise source.error(("routes", "pool", k), f"route {rid!r} is not in airspace {airspace.name!r}")
    if len(set(scen.routes.pool)) != len(scen.routes.pool):
        raise source.error(("routes", "pool"), "a route appears twice")
    if scen.routes.count.min < 1 or scen.routes.count.max > len(scen.routes.pool):
        raise source.error(("routes", "count"), f"must lie within 1..{len(scen.routes.pool)} (the pool size)")
    for cid in scen.traffic.config_mix:
        if cid not in agents.configurations:
            raise source.error(("traffic", "config_mix", cid), f"configuration {cid!r} is not declared")
    t = scen.traffic
    slots = t.slots_per_route
    window = f"window {t.spawn_window_s.min:g}-{t.spawn_window_s.max:g} s, headway {t.min_headway_s:g} s"
    if t.per_route is not None and t.per_route > slots:
        raise source.error(("traffic", "per_route"),
                           f"{t.per_route} agents per route but only {slots} spawn slots per route ({window})")
    if t.total is not None and t.total.max > scen.routes.count.min * slots:
        raise source.error(("traffic", "total", "max"),
                           f"up to {t.total.max} agents but as few as {scen.routes.count.min} routes x "
                           f"{slots} spawn slots = {scen.routes.count.min * slots} ({window})")


__all__ = ["AgentsFile", "Airspace", "Configuration", "Range", "Scenario", "SimSettings", "SpecError",
           "Threshold", "Traffic", "Waypoint", "load_scenario"]
