# yaml-language-server: $schema=../../schemas/scenario.json
# Closed-loop scenario A (Figure 3): 5 routes, 5 agents per route, random spawn times.
# The west merge with two of its feeders (the straight one and the northern), the whole
# south merge, all crossing at the intersection.
name: A
description: Figure 3 scenario A, routes R1 R3 R4 R5 R6, 5 drones each
agents: agents.yaml
airspace: frisco_airspace.yaml
sim: sim.yaml
routes:
  pool: [R1, R3, R4, R5, R6]
  count: {min: 5, max: 5}        # all of them
traffic:
  per_route: 5                   # Figure 3: "each of which hosts 5 agents"
  config_mix: {X: 0.5, Y: 0.5}
  spawn_window_s: {min: 0, max: 600}   # as frisco.yaml
  min_headway_s: 30                    # as frisco.yaml: 21 slots per route
