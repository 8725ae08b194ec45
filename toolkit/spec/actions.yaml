# The documented meanings of the list form of a rule spec's `actions:`.
#
# `actions: [accelerate, hold, decelerate]` (or any subset, in any order) reads each name's
# entry here; a spec that wants other names or other effects writes the mapping form
# itself (README, "Writing a rule spec"). `speed_steps: 1` moves the target speed by one
# step of the configuration's acceleration over one decision interval (accel_mps2 x
# decision_interval_s), clipped to the configuration's speed range.
accelerate: {description: increase the speed, speed_steps: 1}
hold: {description: keep the current speed, speed_steps: 0}
decelerate: {description: reduce the speed, speed_steps: -1}
