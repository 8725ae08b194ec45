# yaml-language-server: $schema=../../schemas/airspace.json
# Low-altitude airspace over Frisco, Texas (Section 4: "the simulation environment was
# configured to emulate low-altitude airspace over the city of Frisco, Texas"), centred on
# 33.15 N, 96.82 W. The paper does not publish its layout; this one has what Section 4 says
# and Appendix B shows: "two merging points and one intersection", and feeders that join at
# shallow angles (the Appendix B record holds three drones converging on one waypoint on
# headings 20.13, 20.24 and 20.31 deg, almost parallel).
#
#   WP3 .                                  WP11 (north exit)
#        `-.  25 deg                        |
#   WP1 ------- WP4 (west Merge) ---------- WP5 (Intersection) ------ WP6 (east exit)
#        .-'                                |
#   WP2 '                                   |
#                                          WP10 (south Merge)
#                                        .' | `.   25 deg
#                                    WP8    WP7   WP9   (south origins)
#
# Two trunks: east-bound WP4 -> WP5 -> WP6 and north-bound WP10 -> WP5 -> WP11, crossing at
# right angles at WP5. Each merge takes three feeders: one straight on (no turn) and two
# turning onto the trunk by 25 deg, under the declared max_turn_deg (30 deg). Nothing turns
# at the intersection. Every route is 11.5 km: 5 km feeder, 3 km merge-to-intersection,
# 3.5 km to the exit; 5-6 min at X's and 7-9 min at Y's desired speeds (Table 3's SFT row
# flies 5.7-8.1 min). Coordinates are offsets (east, north) in metres from 33.15 N, 96.82 W
# on a sphere of radius 6371 km, rounded to 1e-6 deg.
name: frisco
description: two merges (WP4 west, WP10 south) of three shallow feeders each, one right-angle intersection (WP5)
# One level for every drone: 400 ft, the FAA Part 107 ceiling that D2MAV-A (Brittain & Wei)
# flies its routes at. Appendix B's record holds 347-377 m (MSL; Frisco's ground is ~200 m
# MSL, so 150-180 m above it), a 29 m spread, inside the 30.48 m NMAC vertical threshold, so
# drawn altitudes would not separate anyone either; one level makes every conflict a
# horizontal one, as the rules (which read no altitude) assume.
altitude_ft: 400
max_turn_deg: 30    # feeders join at shallow angles; a route that turns more at a waypoint is refused
# NMAC forensics: an NMAC whose midpoint is this close to a waypoint happened "at" it. Two
# drones converging at 25 deg are 150 m apart (NMAC) when each is ~350 m from the merge; at
# 600 m the approach of a merge or an intersection is inside and the 3 km legs are not.
bottleneck_radius_m: 600

waypoints:
  WP1:  {type: Route, lat: 33.150000, lon: -96.905932, description: "west origin, straight-on feeder of WP4"}
  WP2:  {type: Route, lat: 33.130997, lon: -96.900900, description: "south-west origin, joins WP4 at 25 deg"}
  WP3:  {type: Route, lat: 33.169003, lon: -96.900900, description: "north-west origin, joins WP4 at 25 deg"}
  WP4:  {type: Merge, lat: 33.150000, lon: -96.852224, description: "west merge, 3 km W of the intersection"}
  WP5:  {type: Intersection, lat: 33.150000, lon: -96.820000, description: "the east-bound trunk crosses the north-bound one"}
  WP6:  {type: Route, lat: 33.150000, lon: -96.782405, description: "east exit (3.5 km E)"}
  WP7:  {type: Route, lat: 33.078054, lon: -96.820000, description: "south origin, straight-on feeder of WP10"}
  WP8:  {type: Route, lat: 33.082267, lon: -96.842698, description: "south-south-west origin, joins WP10 at 25 deg"}
  WP9:  {type: Route, lat: 33.082267, lon: -96.797302, description: "south-south-east origin, joins WP10 at 25 deg"}
  WP10: {type: Merge, lat: 33.123020, lon: -96.820000, description: "south merge, 3 km S of the intersection"}
  WP11: {type: Route, lat: 33.181476, lon: -96.820000, description: "north exit (3.5 km N)"}

routes:             # chains of waypoints; a drone spawns at the first and leaves at the last
  R1: [WP1, WP4, WP5, WP6]     # straight east
  R2: [WP2, WP4, WP5, WP6]     # turns 25 deg right at WP4
  R3: [WP3, WP4, WP5, WP6]     # turns 25 deg left at WP4
  R4: [WP7, WP10, WP5, WP11]   # straight north, crosses R1-R3 at WP5
  R5: [WP8, WP10, WP5, WP11]   # turns 25 deg left at WP10
  R6: [WP9, WP10, WP5, WP11]   # turns 25 deg right at WP10
