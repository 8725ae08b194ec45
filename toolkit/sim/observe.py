"""Observations (toolkit.spec.observation) of every active drone, built from BlueSky's state.

Definitions, vectorised over all agents of a decision step:
- dist_to_next_wpt_m: BlueSky's geodesic `geo.qdrdist` from the drone to its active
  waypoint (the one BlueSky's LNAV flies to; it switches at the fly-by turn start).
- distance_m between drones: BlueSky's `geo.kwikdist` (flat earth, within 0.05% of
  qdrdist at these ranges), the same distance the NMAC check uses.
- Intruder candidates of an ownship (sim setting `intruders`): other drones within its
  sensing range whose route passes through the ownship's next waypoint (same route, or a
  route merging or crossing there), i.e. traffic converging on the same bottleneck.
  `front` (Appendix B's "two closest front intruders"; front = closer to the next
  bottleneck waypoint) keeps the candidates that are ahead, and any candidate inside the
  NMAC radius whichever is ahead: Appendix A's collision tie-break gives the two drones
  of such a pair opposite actions, so each must see the other. `converging` keeps every
  candidate, ahead or behind. The two closest by distance_m are kept, closest first (ties
  by BlueSky order).
- ahead: the intruder is closer than the ownship to the ownship's next waypoint (both
  by qdrdist), or it has already passed that waypoint (its own next waypoint comes later on
  its route): a drone 250 m past a merge is in front of one 200 m before it on the trunk
  they share, though farther from the merge. Without the second clause such a leader drops
  out of the front intruders (FINDINGS, C episode 2: a drone accelerated blind into one
  braking just past WP4).
- same_route: both fly the same route id.
- time_to_collision_s (sim setting `time_to_collision`), with constant ground velocities
  on a local flat earth: `closing_speed` (Appendix B: 116.05 s = 1074.77 m / 9.26 m/s) is
  distance_m over the closing speed (the rate at which the distance shrinks, -d'/d), None
  when the two are not closing; `nmac_radius` is the time until the horizontal distance
  first falls to the NMAC horizontal threshold, 0 when already inside it, None when the two
  never come that close or are diverging.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.spec.observation import Intruder, Observation, Ownship
from toolkit.spec.scenario import Scenario

NM = 1852.0
DEG_M = 6371000.0 * np.pi / 180.0  # metres per degree on BlueSky's kwikdist sphere


@dataclass
class FleetState:
    """Active drones at one instant, in BlueSky's aircraft order (arrays of equal length)."""

    ids: list[str]
    route: np.ndarray        # index into Scenario.airspace.routes
    next_wp: np.ndarray      # index into Scenario.airspace.waypoints
    config: list[str]
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray          # m
    hdg: np.ndarray          # deg
    tas: np.ndarray          # m/s; no wind, so also the ground speed
    gs_north: np.ndarray     # m/s
    gs_east: np.ndarray      # m/s
    desired: np.ndarray      # m/s
    last_action: list[str]
    had_nmac: np.ndarray     # bool


class ObservationBuilder:
    def __init__(self, scenario: Scenario):
        from bluesky.tools import geo  # after BlueSky's init: the compiled functions

        self._geo = geo
        airspace = scenario.airspace
        self.wp_ids = list(airspace.waypoints)
        self.wp_types = [w.type for w in airspace.waypoints.values()]
        self.wp_lat = np.array([w.lat for w in airspace.waypoints.values()])
        self.wp_lon = np.array([w.lon for w in airspace.waypoints.values()])
        self.route_ids = list(airspace.routes)
        # route_pos[r, w]: index of waypoint w in route r's chain, -1 where r does not pass w
        self.route_pos = np.full((len(self.route_ids), len(self.wp_ids)), -1)
        for r, chain in enumerate(airspace.routes.values()):
            self.route_pos[r, [self.wp_ids.index(w) for w in chain]] = np.arange(len(chain))
        self.route_has = self.route_pos >= 0
        self.configs = scenario.configurations
        self.nmac_m = scenario.sim.nmac_horizontal_m.value
        self.ttc = self.time_to_nmac if scenario.sim.time_to_collision == "nmac_radius" else self.time_to_close
        self.front_only = scenario.sim.intruders == "front"

    def pair_distances(self, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        """(n, n) horizontal distances in metres."""
        return np.asarray(self._geo.kwikdist_matrix(lat, lon, lat, lon)).reshape(len(lat), len(lat)) * NM

    def waypoint_distances(self, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        """(n, waypoints) geodesic distances in metres."""
        n, w = len(lat), len(self.wp_ids)
        _, d = self._geo.qdrdist(np.repeat(lat, w), np.repeat(lon, w), np.tile(self.wp_lat, n),
                                 np.tile(self.wp_lon, n))
        return np.asarray(d).reshape(n, w) * NM

    @staticmethod
    def relative(s: FleetState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(n, n) east and north offsets (m) and velocities (m/s) of drone j relative to drone i."""
        mean_lat = np.radians((s.lat[:, None] + s.lat[None, :]) / 2)
        east = (s.lon[None, :] - s.lon[:, None]) * np.cos(mean_lat) * DEG_M
        north = (s.lat[None, :] - s.lat[:, None]) * DEG_M
        return east, north, s.gs_east[None, :] - s.gs_east[:, None], s.gs_north[None, :] - s.gs_north[:, None]

    @staticmethod
    def time_to_close(s: FleetState, dist: np.ndarray) -> np.ndarray:
        """(n, n) distance / closing speed (Appendix B), NaN where the two are not closing."""
        east, north, ve, vn = ObservationBuilder.relative(s)
        with np.errstate(invalid="ignore", divide="ignore"):
            closing = -(east * ve + north * vn) / np.hypot(east, north)
            return np.where(closing > 0, dist / closing, np.nan)

    def time_to_nmac(self, s: FleetState, dist: np.ndarray | None = None) -> np.ndarray:
        """(n, n) seconds until drone j comes within the NMAC radius of drone i; NaN for never."""
        east, north, ve, vn = self.relative(s)
        a = ve * ve + vn * vn
        b = east * ve + north * vn                       # half the linear coefficient
        c = east * east + north * north - self.nmac_m ** 2
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(disc)) / a
        closing = (a > 0) & (b < 0) & (disc >= 0)
        return np.where(c <= 0, 0.0, np.where(closing, t, np.nan))

    def build(self, s: FleetState) -> list[Observation]:
        n = len(s.ids)
        if n == 0:
            return []
        dist = self.pair_distances(s.lat, s.lon)
        to_wp = self.waypoint_distances(s.lat, s.lon)
        d_next = to_wp[np.arange(n), s.next_wp]
        ttc = self.ttc(s, dist)
        # candidates[i, j]: j converges on i's next waypoint and is within i's sensing range
        sensing = np.array([self.configs[c].sensing_range_m for c in s.config])
        candidate = self.route_has[s.route][:, s.next_wp].T & (dist <= sensing[:, None])
        np.fill_diagonal(candidate, False)
        # [i, j]: j nearer i's next waypoint, or already past it on j's route
        own_wp_on_j = self.route_pos[s.route][:, s.next_wp].T
        passed = (own_wp_on_j >= 0) & (self.route_pos[s.route, s.next_wp][None, :] > own_wp_on_j)
        ahead = (to_wp[:, s.next_wp].T < d_next[:, None]) | passed
        if self.front_only:
            candidate &= ahead | (dist < self.nmac_m)
        order = np.argsort(np.where(candidate, dist, np.inf), axis=1, kind="stable")[:, :2]

        common = self._common(s, d_next)
        out = []
        for i in range(n):
            cfg = self.configs[s.config[i]]
            own = Ownship.model_construct(
                **common[i], min_speed_mps=cfg.min_speed_mps, max_speed_mps=cfg.max_speed_mps,
                accel_mps2=cfg.accel_mps2, desired_speed_mps=float(s.desired[i]),
                sensing_range_m=cfg.sensing_range_m, had_nmac=bool(s.had_nmac[i]))
            intruders = []
            for j in order[i].tolist():
                if not candidate[i, j]:
                    break
                t = float(ttc[i, j])
                intruders.append(Intruder.model_construct(
                    **common[j], distance_m=float(dist[i, j]), time_to_collision_s=None if t != t else t,
                    same_route=bool(s.route[i] == s.route[j]), ahead=bool(ahead[i, j])))
            out.append(Observation.model_construct(ownship=own, intruders=intruders))
        return out

    def _common(self, s: FleetState, d_next: np.ndarray) -> list[dict]:
        """The Aircraft fields of every drone, as plain Python values."""
        cols = zip(s.ids, s.config, s.lat.tolist(), s.lon.tolist(), s.alt.tolist(), s.hdg.tolist(),
                   s.tas.tolist(), s.route.tolist(), s.next_wp.tolist(), d_next.tolist(), s.last_action)
        return [dict(id=i, type=self.configs[c].display_type, config=c, lat=la, lon=lo, alt_m=al,
                     heading_deg=h, speed_mps=v, route_id=self.route_ids[r], next_wpt_id=self.wp_ids[w],
                     next_wpt_type=self.wp_types[w], dist_to_next_wpt_m=d, last_action=a)
                for i, c, la, lo, al, h, v, r, w, d, a in cols]
