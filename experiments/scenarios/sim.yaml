# Simulation settings shared by the Frisco scenarios.
dt_s: 1.0                 # BlueSky time step. A 44.88 m/s drone moves 45 m per step, under a third
                          # of the NMAC radius, so NMACs are checked every step without skipping one
decision_interval_s: 5    # D2MAV-A (Brittain & Wei) decides every 4-12 s; equals the rule spec's
                          # decision_interval_s (rulespecs/deconfliction.yaml), which the loop checks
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
