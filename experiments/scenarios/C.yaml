# yaml-language-server: $schema=../../schemas/scenario.json
# Closed-loop scenario C (Figure 3): 6 routes, 5 agents per route, random spawn times.
# The densest: both merges with all three feeders each, crossing at the intersection.
name: C
description: Figure 3 scenario C, routes R1-R6, 5 drones each
agents: agents.yaml
airspace: frisco_airspace.yaml
sim: sim.yaml
routes:
  pool: [R1, R2, R3, R4, R5, R6]
  count: {min: 6, max: 6}
traffic:
  per_route: 5                   # Figure 3
  config_mix: {X: 0.5, Y: 0.5}
  spawn_window_s: {min: 0, max: 600}   # as frisco.yaml
  min_headway_s: 30                    # as frisco.yaml: 21 slots per route
