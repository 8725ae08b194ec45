"""A policy that checks every observation it gets against BlueSky's own state, then asks the rules."""

from __future__ import annotations

import math

from toolkit.spec.observation import Observation

NM = 1852.0


class ProbePolicy:
    """Wraps a policy; `failures` collects every observation field that disagrees with BlueSky."""

    def __init__(self, inner, scenario, seed):
        from toolkit.sim import draw_agents

        self.inner, self.name = inner, inner.name
        self.route_of = {p.id: p.route_id for p in draw_agents(scenario, seed)}
        self.decision_interval_s = inner.decision_interval_s
        self.airspace, self.nmac_m = scenario.airspace, scenario.sim.nmac_horizontal_m.value
        self.sim = scenario.sim
        self.failures: list[str] = []
        self.checked = self.intruders = 0

    def act(self, observations):
        for o in observations:
            self._check(o)
        return self.inner.act(observations)

    def _fail(self, o, what):
        self.failures.append(f"{o.ownship.id}: {what}")

    def _check(self, o: Observation) -> None:
        import bluesky as bs
        from bluesky.tools import geo

        t = bs.traf
        ids = list(t.id)
        own, i = o.ownship, ids.index(o.ownship.id)
        self.checked += 1
        if Observation.model_validate_json(o.model_dump_json()) != o:
            self._fail(o, "not a valid Observation")
        for name, value in (("lat", t.lat), ("lon", t.lon), ("alt_m", t.alt), ("speed_mps", t.tas),
                            ("heading_deg", t.hdg)):
            if getattr(own, name) != float(value[i]):
                self._fail(o, f"{name} {getattr(own, name)} != BlueSky {float(value[i])}")
        wp = self.airspace.waypoints[own.next_wpt_id]
        if (round(float(t.actwp.lat[i]), 6), round(float(t.actwp.lon[i]), 6)) != (wp.lat, wp.lon):
            self._fail(o, f"next waypoint {own.next_wpt_id} is not BlueSky's active waypoint")
        if own.next_wpt_type != wp.type:
            self._fail(o, "next_wpt_type")
        _, d = geo.qdrdist(t.lat[i], t.lon[i], t.actwp.lat[i], t.actwp.lon[i])
        if not math.isclose(own.dist_to_next_wpt_m, float(d) * NM, rel_tol=1e-9, abs_tol=1e-6):   # 1 um at the waypoint
            self._fail(o, f"dist_to_next_wpt_m {own.dist_to_next_wpt_m} != qdrdist {float(d) * NM}")
        eligible = []
        for j, other in enumerate(ids):
            route = self.airspace.routes[self.route_of[other]]
            dist = float(geo.kwikdist(t.lat[i], t.lon[i], t.lat[j], t.lon[j])) * NM
            _, dj = geo.qdrdist(t.lat[j], t.lon[j], wp.lat, wp.lon)
            front = self._ahead(t, j, other, own, float(dj) * NM) or dist < self.nmac_m
            if j != i and own.next_wpt_id in route and dist <= own.sensing_range_m and \
                    (front or self.sim.intruders == "converging"):
                eligible.append((dist, other, j))
        eligible.sort()
        kept = [x.id for x in o.intruders]
        if [round(e[0], 6) for e in eligible[:2]] != [round(x.distance_m, 6) for x in o.intruders] or \
                not set(kept) <= {e[1] for e in eligible}:
            self._fail(o, f"intruders {kept} but the two closest eligible are {eligible[:2]}")
        for x in o.intruders:
            j = ids.index(x.id)
            dist = float(geo.kwikdist(t.lat[i], t.lon[i], t.lat[j], t.lon[j])) * NM
            self.intruders += 1
            if not math.isclose(x.distance_m, dist, rel_tol=1e-9):
                self._fail(o, f"{x.id} distance_m {x.distance_m} != kwikdist {dist}")
            if x.lat != float(t.lat[j]) or x.speed_mps != float(t.tas[j]):
                self._fail(o, f"{x.id} state differs from BlueSky")
            _, dj = geo.qdrdist(t.lat[j], t.lon[j], wp.lat, wp.lon)
            if x.ahead != self._ahead(t, j, x.id, own, float(dj) * NM):
                self._fail(o, f"{x.id} ahead={x.ahead} but it is {float(dj) * NM:.1f} m from {own.next_wpt_id}")
            if x.same_route != (x.route_id == own.route_id):
                self._fail(o, f"{x.id} same_route")
            if x.time_to_collision_s is not None and x.time_to_collision_s > 0:
                if self.sim.time_to_collision == "nmac_radius":
                    miss = _separation_after(t, i, j, x.time_to_collision_s)
                    if not math.isclose(miss, self.nmac_m, rel_tol=1e-3):
                        self._fail(o, f"{x.id} after ttc {x.time_to_collision_s:.1f} s they are {miss:.1f} m apart")
                else:   # distance / closing speed, the closing speed by a finite difference
                    h = 1e-3     # a central difference: no error from the separation's curvature
                    closing = (_separation_after(t, i, j, -h) - _separation_after(t, i, j, h)) / (2 * h)
                    # compared as closing speeds: on near-parallel tracks the difference is only
                    # good to ~1e-6 m/s, and the TTC is 1e5 s
                    if not math.isclose(x.distance_m / x.time_to_collision_s, closing, rel_tol=1e-3, abs_tol=1e-5):
                        self._fail(o, f"{x.id} ttc {x.time_to_collision_s:.2f} s != distance / closing speed "
                                      f"{x.distance_m / closing:.2f} s")


    def _ahead(self, t, j: int, other: str, own, dj_m: float) -> bool:
        """Nearer the ownship's next waypoint, or past it: BlueSky's active waypoint of `other`
        comes later on its route than the ownship's next waypoint."""
        if dj_m < own.dist_to_next_wpt_m:
            return True
        chain = self.airspace.routes[self.route_of[other]]
        active = next(w for w in chain if (self.airspace.waypoints[w].lat, self.airspace.waypoints[w].lon)
                      == (round(float(t.actwp.lat[j]), 6), round(float(t.actwp.lon[j]), 6)))
        return own.next_wpt_id in chain and chain.index(active) > chain.index(own.next_wpt_id)


def _separation_after(t, i: int, j: int, dt: float) -> float:
    """Horizontal distance of aircraft i and j after dt seconds at constant ground velocity."""
    lat = math.radians((t.lat[i] + t.lat[j]) / 2)
    deg = 6371000.0 * math.pi / 180
    east = (t.lon[j] - t.lon[i]) * math.cos(lat) * deg + (t.gseast[j] - t.gseast[i]) * dt
    north = (t.lat[j] - t.lat[i]) * deg + (t.gsnorth[j] - t.gsnorth[i]) * dt
    return math.hypot(east, north)
