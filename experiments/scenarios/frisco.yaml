# The dataset scenario of Section 4 ("Scenario Configurations"): per seed, 4-6 active routes
# of the Frisco pool, 20-30 drones, configurations X and Y mixed, random spawn times.
name: frisco
description: Section 4 dataset draw, 4-6 of 7 routes, 20-30 drones per episode
agents: ../../rulespecs/agents.yaml
airspace: frisco_airspace.yaml
sim: sim.yaml
routes:
  pool: [R1, R2, R3, R4, R5, R6, R7]
  count: {min: 4, max: 6}        # Section 4: "randomly varied between four and six"
traffic:
  total: {min: 20, max: 30}      # Section 4: "each scenario involves 20-30 sUASs"
  config_mix: {X: 0.5, Y: 0.5}   # not in the paper: an even mix of Table 1's configurations
  spawn_window_s: {min: 0, max: 240}
  # 20 s apart on one route is >= 400 m at the slowest desired speed (20 m/s), the rule spec's
  # safe distance, so no drone spawns inside another's threat radius. 13 slots per route.
  min_headway_s: 20
