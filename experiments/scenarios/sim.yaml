# yaml-language-server: $schema=../../schemas/sim.json
# Simulation settings shared by the Frisco scenarios. Every value the paper does not give is
# stated here with the reason it was chosen.
dt_s: 1.0                 # BlueSky time step. A 44.88 m/s drone moves 45 m per step, under a third
                          # of the NMAC radius, so NMACs are checked every step without skipping one
decision_interval_s: 1    # Section 6: "At each simulation time step, the state information of every
                          # LLM-controlled agent is transformed into a structured prompt": one decision
                          # per time step, and Appendix B's "speed_change_per_second(m/s2)" reads as one
                          # action changing the speed for one second. Must equal the rule spec's
                          # decision_interval_s, which the loop checks. (5 s was tried: FINDINGS)
nmac_horizontal_m:
  value: 150
  source: >
    The paper does not state its NMAC thresholds. 150 m is the horizontal loss-of-separation
    distance of the same group's BlueSky work on small drones (Brittain & Wei, D2MAV-A), the
    closest published sUAS-to-sUAS figure; it also equals the rule spec's collision_distance_m.
nmac_vertical_m:
  value: 30.48
  source: >
    100 ft, the vertical half-height of the standard NMAC cylinder (500 ft horizontal, 100 ft
    vertical; FAA / RTCA DO-365). All Frisco routes fly at 400 ft, so in practice the
    horizontal threshold decides.
time_cap_s: 1800          # episode end if drones are still flying: 30 min, 3-6x the route flight times
on_nmac: remove           # Section 6: "The Base model's shorter average flight times primarily reflect
                          # early episode termination due to NMACs": an NMAC ends both drones' flights
                          # (they are removed, unsuccessful). `continue` flies them on (this toolkit's
                          # first reading), NMACs counted once per encounter either way
time_to_collision: closing_speed   # Appendix B: 116.05 s = 1074.77 m / 9.26 m/s, distance over closing speed
intruders: front          # Appendix B: "the two closest front intruders"; the paper's comment: front
                          # intruders are the agents closer to the next bottleneck waypoint
