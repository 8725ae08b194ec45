# Low-altitude airspace over Frisco, Texas (Section 4: "the simulation environment was
# configured to emulate low-altitude airspace over the city of Frisco, Texas"), centred on
# 33.15 N, 96.82 W. The paper does not publish its layout; this one has what Section 4 asks
# for: two merging points and one intersection, and a pool of routes through them.
#
#   WP12                        WP10 (north exit)
#       `-.                      |
#          `-.                   |
#   WP3       `--------------- WP9 (Merge) --------------- WP11
#      `.                        |
#   WP1 ---- WP5 (Merge) ------- WP6 (Intersection) ------ WP7 (east exit)
#      .'     |                  |
#   WP2      WP4                 |
#                               WP8 (south origin)
#
# Coordinates are offsets (east, north) in metres from 33.15 N, 96.82 W on a sphere of
# radius 6371 km, rounded to 1e-6 deg; every route is 9-13 km, 5-8 minutes at cruise speed
# (Table 2 of the paper reports average flight times of 5-8 min).
name: frisco
description: west merge WP5 -> intersection WP6 -> east exit; south origin through WP6 -> north merge WP9 -> north exit
altitude_ft: 400   # D2MAV-A (Brittain & Wei) flies its routes at 400 ft; the FAA Part 107 ceiling

waypoints:
  WP1:  {type: Route, lat: 33.150000, lon: -96.884449, description: west origin (6 km W)}
  WP2:  {type: Route, lat: 33.118524, lon: -96.873707, description: south-west origin}
  WP3:  {type: Route, lat: 33.176980, lon: -96.873707, description: north-west origin}
  WP4:  {type: Route, lat: 33.100537, lon: -96.846854, description: south origin of a west-merge feeder}
  WP5:  {type: Merge, lat: 33.150000, lon: -96.841483, description: west merge where the feeders join the east-bound corridor}
  WP6:  {type: Intersection, lat: 33.150000, lon: -96.820000, description: east-bound corridor crosses the north-bound one}
  WP7:  {type: Route, lat: 33.150000, lon: -96.766293, description: east exit (5 km E)}
  WP8:  {type: Route, lat: 33.096041, lon: -96.820000, description: south origin (6 km S)}
  WP9:  {type: Merge, lat: 33.172483, lon: -96.820000, description: north merge where the feeders join the north-bound corridor}
  WP10: {type: Route, lat: 33.208456, lon: -96.820000, description: north exit (6.5 km N)}
  WP11: {type: Route, lat: 33.181476, lon: -96.766293, description: east origin of a north-merge feeder}
  WP12: {type: Route, lat: 33.203959, lon: -96.868337, description: north-west origin of a north-merge feeder}

routes:             # chains of waypoints; a drone spawns at the first and leaves at the last
  R1: [WP1, WP5, WP6, WP7]     # 11.0 km
  R2: [WP2, WP5, WP6, WP7]     # 11.6 km
  R3: [WP3, WP5, WP6, WP7]     # 11.2 km
  R4: [WP4, WP5, WP6, WP7]     # 12.5 km
  R5: [WP8, WP6, WP9, WP10]    # 12.5 km, crosses R1-R4 at WP6
  R6: [WP11, WP9, WP10]        # 9.1 km
  R7: [WP12, WP9, WP10]        # 9.7 km
