"""BlueSky stack commands of an episode: the same lines spawn drones in the loop and in a replay .scn.

Stack units: latitude/longitude in degrees, altitude in ft, speed in kts CAS (`CASMACHTHR 0`
keeps low speeds from being read as Mach). The loop works in TAS (m/s); at 400 ft CAS and
TAS differ by 0.6%, and every conversion goes through BlueSky's own `aero`.
"""

from __future__ import annotations

from toolkit.sim.draw import AgentPlan
from toolkit.spec.scenario import Scenario


def waypoint_commands(scenario: Scenario) -> list[str]:
    """DEFWPT every airspace waypoint, so a replay GUI shows the declared names."""
    return [f"DEFWPT {wid} {w.lat:.6f} {w.lon:.6f} FIX" for wid, w in scenario.airspace.waypoints.items()]


def tas_to_cas_kts(tas_mps: float, alt_m: float) -> float:
    from bluesky.tools import aero

    return float(aero.vtas2cas(tas_mps, alt_m)) / aero.kts


def spawn_commands(plan: AgentPlan, scenario: Scenario) -> list[str]:
    """CRE at the route's first waypoint heading for the second, at the desired speed, then its route.

    ADDWPT takes coordinates, not the DEFWPT names: a name is looked up in the whole
    navigation database, ~20 ms per waypoint."""
    from bluesky.tools import geo

    airspace = scenario.airspace
    first, second = (airspace.waypoints[w] for w in plan.waypoints[:2])
    heading, _ = geo.qdrdist(first.lat, first.lon, second.lat, second.lon)
    cas = tas_to_cas_kts(plan.desired_speed_mps, airspace.altitude_m)
    cfg = scenario.configurations[plan.config]
    alt = f"{airspace.altitude_ft:g}"
    route = [airspace.waypoints[w] for w in plan.waypoints[1:]]
    return [f"CRE {plan.id} {cfg.bluesky_type} {first.lat:.6f} {first.lon:.6f} {float(heading) % 360:.2f} "
            f"{alt} {cas:.3f}"] + [f"ADDWPT {plan.id} {w.lat:.6f} {w.lon:.6f} {alt}" for w in route]


def speed_command(agent_id: str, tas_mps: float, alt_m: float) -> str:
    return f"SPD {agent_id} {tas_to_cas_kts(tas_mps, alt_m):.3f}"
