# yaml-language-server: $schema=../schemas/descriptors.json
# Qualitative descriptors: the words the user prompt uses instead of numbers (Appendix C:
# "very safe", "very long", "a moderately higher speed compared to the ownship").
#
# The prompt shows no numbers, so a model that reads it can only follow the rules
# (rulespecs/deconfliction.yaml) as far as these words carry the rules' thresholds. Every
# threshold a rule compares against is therefore a bin edge here, named after the rule
# parameter it comes from so that it moves when the parameter is overridden:
#   near            dist_to_next_wpt_m <= safe_distance_m       -> waypoint_distance edge 0
#   threat          i.distance_m <= safe_distance_m             -> intruder_distance edge 1
#   collision_risk  intruders[0].distance_m <= collision_distance_m -> intruder_distance edge 0
#   speed_advantage own - closest intruder speed >, <, == 0      -> intruder_relative_speed point 0
#   far_clear_*     speed_mps < / >= desired_speed_mps           -> speed_vs_desired edge 0 (left-closed)
#   speed_limit     next_speed(action) beyond max / min               -> *_headroom edge 0
# `toolkit describe --list` prints every bin; `toolkit describe NAME VALUE` one lookup.
#
# A descriptor:
#   quantity  what the templates pass to `describe`, in the rule condition language over
#             `ownship`, one `intruder` and the rule parameters; `toolkit prompts check` checks
#             that the templates pass exactly this and proves the prompt determines the label
#             (next_speed('<action>') is the templates' next_speed.<action>)
#   unit      the quantity's unit
#   closed    which bin an edge value falls in: right = (lo, hi], left = [lo, hi)
#   edges     strictly increasing: numbers or number expressions over the rule parameters
#             in the condition language (`safe_distance_m`, `2 * safe_distance_m`,
#             `ttc_horizon_decisions * decision_interval_s`)
#   labels    one per bin (len(edges) + 1), lowest bin first, all distinct
#   points    optional {value: label}: exact values (numbers or parameter expressions) that
#             get their own word, before the bins
#   missing   optional label for a missing value (null); without it a null is an error
# Override from the command line: --set intruder_distance.edges[1]=300,
# --set intruder_distance.edges='[150, 300, 800]', --set time_to_collision.missing=never.
name: default
description: descriptors of the default prompt (templates/), aligned with rulespecs/deconfliction.yaml

descriptors:
  waypoint_distance:
    quantity: ownship.dist_to_next_wpt_m
    unit: m
    closed: right                      # the rule's `near` is <= safe_distance_m
    edges: [safe_distance_m, 2 * safe_distance_m, 5 * safe_distance_m]
    labels: [very short, short, moderate, long]

  intruder_distance:
    quantity: intruder.distance_m
    unit: m
    closed: right                      # `threat` and `collision_risk` are <= their distances
    edges: [collision_distance_m, safe_distance_m, 2 * safe_distance_m]
    labels: [critical, unsafe, safe, very safe]

  time_to_collision:
    quantity: intruder.time_to_collision_s
    unit: s
    closed: right
    # in decision intervals: within 2, 6, 12 and 24 decisions. No rule reads it; it tells
    # the model how urgent a threat is
    edges: [2 * decision_interval_s, 6 * decision_interval_s, 12 * decision_interval_s,
            24 * decision_interval_s]
    labels: [very short, short, moderate, long, very long]
    missing: never (not closing in)    # the simulation's null: the two never come that close

  speed_vs_desired:
    quantity: ownship.speed_mps - ownship.desired_speed_mps
    unit: m/s
    closed: left                       # far and clear: accelerate if speed < desired, else hold
    edges: [-5, 0, 5]
    labels: [well below, slightly below, slightly above, well above]
    points: {0: exactly at}

  intruder_relative_speed:
    quantity: intruder.speed_mps - ownship.speed_mps
    unit: m/s
    closed: right
    # the collision tie-break looks only at the sign: faster ownship accelerates, slower
    # decelerates, equal speeds toss a coin, so "the same speed" is its own word
    edges: [-10, -3, 0, 3, 10]
    labels: [a much lower speed, a moderately lower speed, a slightly lower speed,
             a slightly higher speed, a moderately higher speed, a much higher speed]
    points: {0: the same speed}

  accel_headroom:
    # the speed-limit override: accelerate becomes hold when its next speed is above max.
    # Per drone (accel differs by configuration), so the quantity is the margin left after
    # one acceleration and the edge is 0; next_speed is the rule's own quantity (the rule
    # spec's `actions`), so it is exact. A quantity's next_speed('<action>') must name an
    # action of the rule spec
    quantity: ownship.max_speed_mps - next_speed('accelerate')
    unit: m/s
    closed: left                       # reaching the maximum exactly is allowed
    edges: [0]
    labels: [would take it above, would keep it at or below]

  decel_headroom:
    # decelerate becomes hold when its next speed is below min
    quantity: next_speed('decelerate') - ownship.min_speed_mps
    unit: m/s
    closed: left
    edges: [0]
    labels: [would take it below, would keep it at or above]
