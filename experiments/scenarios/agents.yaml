# yaml-language-server: $schema=../../schemas/agents.json
# Agent configurations of Table 1 ("Kinematic and sensing specifications for UAS
# configurations X (strong) and Y (weak)"). Loaded by every scenario (experiments/scenarios/).
#
# bluesky_type: both fly as BlueSky's OpenAP rotor type AMZN ("Amazon octocopter"), whose
# stock envelope (+-44 m/s) is the closest to Table 1: the simulation overrides the stock
# limits per aircraft with the ones below (speed range and acceleration), and a replay of a
# `--scn` file in a stock BlueSky GUI then differs only above 44 m/s and in the acceleration
# ramp (stock rotor: 3.5 m/s^2). The other stock small drone, M600 (DJI Matrice 600), caps at
# 18 m/s, below both configurations' cruise speeds.
configurations:
  X:
    description: strong; speed and acceleration of the Google Wing Hummingbird (paper ref. wing2024howItWorks)
    display_type: Google Wing Hummingbird
    bluesky_type: AMZN
    min_speed_mps: 0         # Table 1: speed range [0, 44.88] m/s
    max_speed_mps: 44.88     # Table 1
    accel_mps2: 1.71         # Table 1: acceleration {-1.71, 0, 1.71} m/s^2
    sensing_range_m: 1000    # Table 1: sensing range R = 1000 m (Remote ID / radar class)
    desired_speed_mps:       # not in the paper: 67-89% of the maximum speed; Appendix B's record
      min: 30                # holds desired 33.44 m/s for a 41.16 m/s-max drone (81%)
      max: 40
  Y:
    description: weak; speed and acceleration of the Amazon Prime Air MK30 (paper ref. faa2025amazonMK30)
    display_type: Amazon Prime Air - MK30 Model   # the name Appendix B prints
    bluesky_type: AMZN
    min_speed_mps: 0         # Table 1: speed range [0, 30.12] m/s
    max_speed_mps: 30.12     # Table 1
    accel_mps2: 1.02         # Table 1: acceleration {-1.02, 0, 1.02} m/s^2
    sensing_range_m: 750     # Table 1: sensing range R = 750 m
    desired_speed_mps:       # not in the paper: 66-90% of the maximum speed, as for X
      min: 20
      max: 27
