# yaml-language-server: $schema=../../schemas/scenario.json
# The dataset scenario of Section 4 ("Scenario Configurations"): per seed, 4-6 active routes
# of the Frisco pool, 20-30 drones, configurations X and Y mixed, random spawn times.
name: frisco
description: Section 4 dataset draw, 4-6 of 6 routes, 20-30 drones per episode
agents: agents.yaml
airspace: frisco_airspace.yaml
sim: sim.yaml
routes:
  pool: [R1, R2, R3, R4, R5, R6]
  count: {min: 4, max: 6}        # Section 4: "randomly varied between four and six"
traffic:
  total: {min: 20, max: 30}      # Section 4: "each scenario involves 20-30 sUASs"
  config_mix: {X: 0.5, Y: 0.5}   # not in the paper: an even mix of Table 1's configurations
  # 10 minutes of spawns: 20-30 drones then pass a merge about every 30 s, at cruise speed
  # ~1 km apart, so the corridors after the merges are below their capacity at the rule spec's
  # 400 m safe distance (with 4 minutes they saturate and jam whatever the policy).
  spawn_window_s: {min: 0, max: 600}
  # 30 s apart on one route is >= 600 m at the slowest desired speed (20 m/s), beyond the rule
  # spec's 400 m safe distance, so no drone spawns inside another's threat radius. 21 slots.
  min_headway_s: 30
