# The rule-based deconfliction policy of Appendix A, made precise.
# `toolkit rules check rulespecs/deconfliction.yaml` proves it complete; `toolkit rules table`
# prints every feasible case; `toolkit rules test` runs the examples at the bottom.
name: deconfliction
description: >
  Appendix A of "LLM-based tactical deconfliction" (FIRST hit): near/far from the next
  waypoint, threats within the safe distance ahead or behind, a speed-based tie-break
  inside the collision distance, then the speed-limit override.
actions: [accelerate, hold, decelerate]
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
    description: inside it, the speed-based tie-break of rule 1 applies
    source: loss-of-separation distance of the same group's BlueSky work (Brittain & Wei, D2MAV-A)
  decision_interval_s:
    value: 5
    unit: s
    description: time between decisions; one action changes the speed by accel * interval
    source: D2MAV-A decides every 4-12 s; 5 s keeps one action under ~9 m/s of speed change

features:
  near:
    expr: ownship.dist_to_next_wpt_m <= safe_distance_m
    description: the ownship is near its next (bottleneck) waypoint
  threat:
    expr: any(i.distance_m <= safe_distance_m for i in intruders)
    description: some front intruder is within the safe distance
  threat_ahead:
    expr: any(i.distance_m <= safe_distance_m and i.ahead for i in intruders)
  threat_ahead_same_route:
    expr: any(i.distance_m <= safe_distance_m and i.ahead and i.same_route for i in intruders)
  threat_ahead_other_route:
    expr: any(i.distance_m <= safe_distance_m and i.ahead and not i.same_route for i in intruders)
  collision_risk:
    # intruders are sorted closest first, so intruders[0] is the closest such intruder;
    # `len(intruders) > 0 and` makes it false, not missing, with no intruder (three-valued
    # logic, README): so every feature here is known and the spec needed no change for it
    expr: len(intruders) > 0 and intruders[0].distance_m <= collision_distance_m
  speed_advantage:
    expr: ownship.speed_mps - intruders[0].speed_mps if len(intruders) > 0 else 0
    description: ownship speed minus the closest intruder's speed (m/s)

rules:
  - id: near_collision_faster
    when: near and collision_risk and speed_advantage > 0
    then: accelerate
    description: inside the collision distance with a speed advantage, clear the waypoint first
  - id: near_collision_slower
    when: near and collision_risk and speed_advantage < 0
    then: decelerate
  - id: near_collision_tie_go
    when: near and collision_risk and speed_advantage == 0 and coin(ownship.id, intruders[0].id)
    then: accelerate
    description: equal speeds, a seeded coin on the pair; the intruder draws the opposite
  - id: near_collision_tie_yield
    when: near and collision_risk and speed_advantage == 0 and not coin(ownship.id, intruders[0].id)
    then: decelerate
  - id: near_threat_ahead_same_route
    when: near and threat_ahead_same_route
    then: decelerate
  - id: near_threat_ahead_other_route
    when: near and threat_ahead_other_route
    then: decelerate
  - id: near_clear
    when: near and not threat_ahead
    then: accelerate
    description: no threat ahead near the waypoint, clear it
  - id: far_clear_slow
    when: not near and not threat and ownship.speed_mps < ownship.desired_speed_mps
    then: accelerate
  - id: far_clear_cruise
    when: not near and not threat and ownship.speed_mps >= ownship.desired_speed_mps
    then: hold
  - id: far_threat_ahead
    when: not near and threat_ahead
    then: decelerate
  - id: far_threat_behind
    when: not near and threat and not threat_ahead
    then: accelerate

overrides:
  - id: speed_limit
    when: >
      (action == 'accelerate'
       and ownship.speed_mps + ownship.accel_mps2 * decision_interval_s > ownship.max_speed_mps)
      or (action == 'decelerate'
       and ownship.speed_mps - ownship.accel_mps2 * decision_interval_s < ownship.min_speed_mps)
    then: hold
    description: an action that would leave [min, max] speed becomes hold

examples:
  defaults:
    ownship: {id: A01, type: Google Wing Hummingbird, config: X, lat: 33.15, lon: -96.82,
              alt_m: 121.92, heading_deg: 20, speed_mps: 30, min_speed_mps: 0,
              max_speed_mps: 44.88, accel_mps2: 1.71, desired_speed_mps: 33, route_id: R1,
              next_wpt_id: WP4, next_wpt_type: Intersection, dist_to_next_wpt_m: 2000,
              sensing_range_m: 1000, last_action: hold, had_nmac: false}
    intruder: {id: B01, type: Amazon Prime Air - MK30, config: Y, lat: 33.151, lon: -96.82,
               alt_m: 121.92, heading_deg: 20, speed_mps: 25, route_id: R1, next_wpt_id: WP4,
               next_wpt_type: Intersection, dist_to_next_wpt_m: 1800, last_action: hold,
               distance_m: 300, time_to_collision_s: 60, same_route: true, ahead: true}
  cases:
    - name: Appendix B record, intruders beyond the safe distance, above desired speed
      given:
        ownship: {dist_to_next_wpt_m: 4759.71, speed_mps: 34.98, desired_speed_mps: 33.44}
        intruders: [{distance_m: 501.82}, {id: C04, distance_m: 1074.77, time_to_collision_s: null}]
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
    - name: near, inside collision distance with a speed advantage
      given:
        ownship: {dist_to_next_wpt_m: 300, speed_mps: 30}
        intruders: [{distance_m: 120, speed_mps: 25}]
      expect: accelerate
      rule: near_collision_faster
    - name: near, clear ahead
      given:
        ownship: {dist_to_next_wpt_m: 100}
        intruders: [{distance_m: 300, ahead: false}]
      expect: accelerate
      rule: near_clear
    - name: near the speed limit, acceleration becomes hold
      given:
        ownship: {dist_to_next_wpt_m: 100, speed_mps: 40}
      expect: hold
      rule: speed_limit
