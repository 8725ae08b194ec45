# yaml-language-server: $schema=../schemas/rulespec.json
# A safer variant of rulespecs/deconfliction.yaml (Appendix A as written), beside it, never a
# silent edit: the same rules in the same order; what changes is what counts as a threat ahead.
# Why (FINDINGS, `toolkit evaluate nmacs`): Appendix A reacts to traffic only inside the 400 m
# safe distance. At a right-angle crossing two drones are 400 m apart when each is ~280 m from
# the intersection, 7 s out at 40 m/s: decelerating at 1.02-1.71 m/s^2 the one behind loses
# 25-42 m of the ~150 m it needs, and the NMACs cluster at WP5. On a trunk a fast X (40 m/s)
# closing on a slow Y needs 150 + 30^2 / (2 * 1.71) = 413 m to brake at 30 m/s closing speed.
# Two threats are added, each yielding (decelerate) like Appendix A's "intruder ahead":
# - slot_conflict: an intruder ahead on another route heading for the same waypoint that
#   reaches it less than arrival_headway_s before the ownship would (arrival times at the
#   current speeds), seen as far as the sensing range: the one behind yields the slot;
# - brake_threat: an intruder ahead nearer than the ownship could stop behind if the intruder
#   braked as hard as any drone can: the collision distance, a margin, one decision interval
#   at the ownship's speed, and the ownship's stopping distance less the intruder's (at the
#   strongest deceleration of Table 1). Forensics of the first version (closing speed alone,
#   C seed 0): a Y 226 m behind an X that was braking at 1.71 m/s^2 for traffic of its own
#   decelerated at 1.02 and still lost the 76 m; counting the leader's possible braking is
#   the "responsibility-sensitive" following distance of road traffic.
name: deconfliction_safe
description: >
  Appendix A of "LLM-based tactical deconfliction" (FIRST hit, the appendix's order): far from
  the next waypoint, cruise or follow the threats within the safe distance; near it, yield to
  traffic ahead on the same or another route, a joint speed-based tie-break inside the collision
  distance, else clear the waypoint; then the speed-limit override.
# The vocabulary, in prompt order: what the prompts say each action does, and its effect in
# the simulator (speed_steps: the target speed moves by that many accel * interval steps).
# `actions: [accelerate, hold, decelerate]` means the same (the documented defaults).
actions:
  accelerate: {description: increase the speed, speed_steps: 1}
  hold: {description: keep the current speed, speed_steps: 0}
  decelerate: {description: reduce the speed, speed_steps: -1}
hit_policy: FIRST

parameters:
  safe_distance_m:
    value: 400
    unit: m
    description: threat radius, and the near/far switch on the distance to the next waypoint
    source: >
      Appendix B's record holds an intruder ahead at 501.82 m with action Hold while the
      ownship is above its desired speed, so the safe distance is below ~500 m.
  collision_distance_m:
    value: 150
    unit: m
    description: inside it, the joint speed-based tie-break applies
    source: loss-of-separation distance of the same group's BlueSky work (Brittain & Wei, D2MAV-A); the NMAC radius
  arrival_headway_s:
    value: 10
    unit: s
    description: two drones on different routes reach a shared waypoint at least this far apart
    source: >
      150 m (the NMAC radius) at 20 m/s (the slowest desired speed) is 7.5 s; 10 s leaves a
      margin for the decision interval and the speed ramp
  following_margin_m:
    value: 50
    unit: m
    description: kept beyond the collision distance when stopped behind an intruder
    source: a third of the NMAC radius, for the speed ramp between two decisions
  max_brake_mps2:
    value: 1.71
    unit: m/s^2
    description: the hardest an intruder ahead may brake
    source: Table 1's strongest deceleration (X, the Google Wing Hummingbird); Y brakes at 1.02
  decision_interval_s:
    value: 1
    unit: s
    description: time between decisions; one action changes the speed by accel * interval
    source: >
      Section 6 decides "at each simulation time step" (1 s, sim.yaml), and Appendix B's
      "speed_change_per_second" reads as one action changing the speed for one second

features:
  near:
    expr: ownship.dist_to_next_wpt_m <= safe_distance_m
    description: the ownship is near its next (bottleneck) waypoint
  slot_conflict:
    expr: >
      any(i.ahead and not i.same_route and i.next_wpt_id == ownship.next_wpt_id
          and ownship.dist_to_next_wpt_m / max(ownship.speed_mps, 1)
              - i.dist_to_next_wpt_m / max(i.speed_mps, 1) < arrival_headway_s for i in intruders)
    description: an intruder ahead on another route takes the shared waypoint's slot before the ownship
  brake_threat:
    expr: >
      any(i.ahead and i.distance_m <= collision_distance_m + following_margin_m
             + ownship.speed_mps * decision_interval_s
             + max(0, ownship.speed_mps * ownship.speed_mps / (2 * ownship.accel_mps2)
                      - i.speed_mps * i.speed_mps / (2 * max_brake_mps2)) for i in intruders)
    description: an intruder ahead the ownship could not stop behind if it braked as hard as any drone can
  threat:
    expr: any(i.distance_m <= safe_distance_m for i in intruders) or slot_conflict or brake_threat
    description: some intruder is within the safe distance, or takes the slot ahead, or needs braking now
  threat_ahead:
    expr: any(i.distance_m <= safe_distance_m and i.ahead for i in intruders) or slot_conflict or brake_threat
  collision_pair:
    # intruders are sorted closest first, so intruders[0] is the closest intruder
    expr: len(intruders) > 0 and intruders[0].distance_m <= collision_distance_m and not intruders[0].same_route
    description: the closest intruder is on another route inside the collision distance (the tie-break's pair)
  threat_ahead_same_route:
    expr: any(i.distance_m <= safe_distance_m and i.ahead and i.same_route for i in intruders)
  threat_ahead_other_route:
    expr: >
      (any(i.distance_m <= safe_distance_m and i.ahead and not i.same_route
           and not (collision_pair and i.distance_m <= collision_distance_m) for i in intruders)
       or slot_conflict or brake_threat) and not collision_pair
    description: >
      traffic ahead on another route, a slot conflict or a braking threat, unless the closest
      intruder is a tie-break pair (then the tie-break decides)
  speed_advantage:
    expr: ownship.speed_mps - intruders[0].speed_mps if len(intruders) > 0 else 0
    description: ownship speed minus the closest intruder's speed (m/s)

rules:
  # Far from the next waypoint (d_wp > d_safe)
  - id: far_clear_slow
    when: not near and not threat and ownship.speed_mps < ownship.desired_speed_mps
    then: accelerate
    description: no intruder within the safety distance, below the desired speed
  - id: far_clear_cruise
    when: not near and not threat and ownship.speed_mps >= ownship.desired_speed_mps
    then: hold
    description: no intruder within the safety distance, at or above the desired speed
  - id: far_threat_ahead
    when: not near and threat_ahead
    then: decelerate
  - id: far_threat_behind
    when: not near and threat and not threat_ahead
    then: accelerate
  # Near the next waypoint (d_wp <= d_safe)
  - id: near_threat_ahead_same_route
    when: near and threat_ahead_same_route
    then: decelerate
  - id: near_threat_ahead_other_route
    when: near and threat_ahead_other_route
    then: decelerate
  - id: near_collision_faster
    when: near and collision_pair and speed_advantage > 0
    then: accelerate
    description: inside the collision distance with a speed advantage, clear the waypoint first
  - id: near_collision_slower
    when: near and collision_pair and speed_advantage < 0
    then: decelerate
    description: the pair's other drone, with the advantage, accelerates
  - id: near_collision_tie_go
    when: near and collision_pair and speed_advantage == 0 and coin(ownship.id, intruders[0].id)
    then: accelerate
    description: equal speeds, a seeded coin on the pair; the intruder draws the opposite
  - id: near_collision_tie_yield
    when: near and collision_pair and speed_advantage == 0 and not coin(ownship.id, intruders[0].id)
    then: decelerate
  - id: near_clear
    when: near and not threat_ahead and not collision_pair
    then: accelerate
    description: no intruder ahead within the safety distance, accelerate toward the waypoint

overrides:
  - id: speed_limit
    # next_speed(action): the target speed the selected action asks for (see `actions`)
    when: >
      next_speed(action) > max(ownship.speed_mps, ownship.max_speed_mps)
      or next_speed(action) < min(ownship.speed_mps, ownship.min_speed_mps)
    then: hold
    description: an action that would take the speed (further) beyond [min, max] becomes hold

examples:
  defaults:
    ownship: {id: A01, type: Google Wing Hummingbird, config: X, lat: 33.15, lon: -96.82,
              alt_m: 121.92, heading_deg: 20, speed_mps: 30, min_speed_mps: 0,
              max_speed_mps: 44.88, accel_mps2: 1.71, desired_speed_mps: 33, route_id: R1,
              next_wpt_id: WP4, next_wpt_type: Merge, dist_to_next_wpt_m: 2000,
              sensing_range_m: 1000, last_action: hold, had_nmac: false}
    intruder: {id: B01, type: Amazon Prime Air - MK30, config: Y, lat: 33.151, lon: -96.82,
               alt_m: 121.92, heading_deg: 20, speed_mps: 25, route_id: R1, next_wpt_id: WP4,
               next_wpt_type: Merge, dist_to_next_wpt_m: 1800, last_action: hold,
               distance_m: 300, time_to_collision_s: 60, same_route: true, ahead: true}
  cases:
    # Appendix B's record, every value as the listing prints it. Its "inf" time to collision is
    # null here (the schema's "never"); its config is not printed: X and Y by its speed limits
    # and accelerations (41.16 m/s and 1.7 m/s^2 are X-like, 30.87 and 1.03 Y-like, Table 1).
    # The listing calls D02 "first closest" at 1074.77 m and C04 second at 501.82 m, and flags
    # D02 on the same route although its route is R_4: both kept as printed (no rule reads the
    # order beyond the collision pair, or same_route beyond the safe distance). Neither intruder
    # is within the 400 m safe distance, the ownship (34.98 m/s) is above its desired speed
    # (33.44), far from WP4 (4759.71 m): the appendix's "otherwise, it maintains its current
    # speed", Hold, the record's action.
    - name: Appendix B record
      given:
        ownship: {id: A03, type: Amazon Prime Air - MK30 Model, config: X, lat: 33.137421,
                  lon: -96.861632, next_wpt_id: WP4, next_wpt_type: Intersection,
                  dist_to_next_wpt_m: 4759.71, speed_mps: 34.98, min_speed_mps: 0.0,
                  max_speed_mps: 41.16, accel_mps2: 1.7, heading_deg: 20.13, alt_m: 376.82,
                  route_id: R_3, last_action: hold, desired_speed_mps: 33.44, had_nmac: false}
        intruders:
          - {id: D02, type: Google X-Wing, config: Y, lat: 33.14653, lon: -96.85777,
             next_wpt_id: WP4, next_wpt_type: Intersection, dist_to_next_wpt_m: 3685.01,
             speed_mps: 25.72, heading_deg: 20.31, alt_m: 347.56, route_id: R_4,
             last_action: hold, distance_m: 1074.77, time_to_collision_s: 116.05,
             same_route: true, ahead: true}
          - {id: C04, type: Amazon Prime Air - MK30 Model, config: X, lat: 33.141682,
             lon: -96.859853, next_wpt_id: WP4, next_wpt_type: Intersection,
             dist_to_next_wpt_m: 4257.95, speed_mps: 34.98, heading_deg: 20.24, alt_m: 355.92,
             route_id: R_3, last_action: hold, distance_m: 501.82, time_to_collision_s: null,
             same_route: true, ahead: true}
      expect: hold
      rule: far_clear_cruise
    - name: far, clear, below desired speed
      given: {ownship: {speed_mps: 20}}
      expect: accelerate
      rule: far_clear_slow
    - name: far, slower drone ahead on the same route
      given: {intruders: [{distance_m: 300}]}
      expect: decelerate
      rule: far_threat_ahead
    - name: far, threat behind only
      given: {intruders: [{distance_m: 300, ahead: false}]}
      expect: accelerate
      rule: far_threat_behind
    - name: near, threat ahead on a merging route
      given:
        ownship: {dist_to_next_wpt_m: 300}
        intruders: [{distance_m: 250, same_route: false, route_id: R2}]
      expect: decelerate
      rule: near_threat_ahead_other_route
    - name: near, a faster drone 110 m behind a slower one on the same route yields
      given:
        ownship: {dist_to_next_wpt_m: 300, speed_mps: 30}
        intruders: [{distance_m: 110, speed_mps: 25}]
      expect: decelerate
      rule: near_threat_ahead_same_route
    - name: near, a merging pair inside the collision distance, the faster (behind) accelerates
      given:
        ownship: {dist_to_next_wpt_m: 300, speed_mps: 30}
        intruders: [{distance_m: 120, speed_mps: 25, same_route: false, route_id: R2}]
      expect: accelerate
      rule: near_collision_faster
    - name: near, the same pair seen from the slower drone (ahead), which decelerates
      given:
        ownship: {id: B01, dist_to_next_wpt_m: 250, speed_mps: 25}
        intruders: [{id: A01, distance_m: 120, speed_mps: 30, same_route: false, route_id: R2, ahead: false}]
      expect: decelerate
      rule: near_collision_slower
    - name: near, clear ahead
      given:
        ownship: {dist_to_next_wpt_m: 100}
        intruders: [{distance_m: 300, ahead: false}]
      expect: accelerate
      rule: near_clear
    - name: near the speed limit, acceleration becomes hold
      given:
        ownship: {dist_to_next_wpt_m: 100, speed_mps: 44}
      expect: hold
      rule: speed_limit
