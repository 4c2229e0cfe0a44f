# A survey in formation (usv_marl/route.py, docs/model.md "Waypoint routes"): the leader
# flies a lawnmower of 4 legs of 150 m, 40 m apart (the first one north, turns to starboard
# first), joined by 40 m crossing legs; u_c = 1 m/s; two followers abeam at +-10 m
# (alpha_d +-90 deg, relative to the leader's current leg), each on the leader's route moved
# by its offset with its corners on the outside of a turn cut by 20 m (follower_corner_cut),
# starting 10 m ahead / behind as in paper_formation; disturbance on. A follower whose slot
# is behind it waits at its corner and keeps station (follower_corner_wait,
# follower_station_keeping; docs/model.md).
defaults:
  - survey_scenario_schema
  - _self_
name: survey
task: formation
route:
  waypoints: [[0.0, 0.0], [150.0, 0.0], [150.0, 40.0], [0.0, 40.0], [0.0, 80.0], [150.0, 80.0], [150.0, 120.0], [0.0, 120.0]]
  acceptance_radius: 5.0
  switching: circle
follower_corner_cut: 20.0           # m: each follower cuts its corners on the outside of a turn by a chord from 20 m before to 20 m after them (0: off)
follower_speed_projection: true     # each follower's speed correction projected on its own leg where it and the leader's differ
follower_corner_wait: true          # a follower that turned its corner ahead of the leader waits there until the leader switches
follower_station_keeping:           # with enabled: a follower waiting at rest holds bow or stern into the observed disturbance
  enabled: true
  speed: 0.5                        # m/s: waiting weight 1 at rest, 0 once the command or the surge speed reaches it
  time_constant: 2.0                # s: low-pass of the force observer
  min_force: 0.5                    # N: below it the hold heading is the leg's course
  cross_track_gain: 0.3             # 1/s: surge along the bow closing y_e
  max_surge: 0.3                    # m/s: bound on that surge
speed: 1.0
duration: null                      # s; null: 1.2 x route length / speed + 30 s
followers:
  - {offset: 10.0, alpha_d_deg: 90.0, start_along: 10.0}
  - {offset: -10.0, alpha_d_deg: -90.0, start_along: -10.0}
leader_burst: null
turn_speed:                         # with enabled: the leader's speed near each turn
  enabled: false
  speed: 0.5                        # m/s
  before: 10.0                      # m before each inner waypoint
  after: 20.0                       # m after it
follower_turn_speed:                # with enabled: each follower's u_d is capped near each turn of its own route
  enabled: false
  speed: 1.5                        # m/s (the top of the PFACN's training speeds)
  before: 10.0                      # m before each of its inner waypoints
  after: 5.0                        # m after it
leaves: []
heading_hold_speed: 0.5   # m/s: below it a vessel's heading command blends into plain LOS (docs/model.md, "Formation headings at low speed")
# disturbance, uncertainty: their schemas' defaults (omega(t) and Delta on at scale 1, phase
# 0; usv_marl/config.py), overridable as scenario.disturbance.enabled=false, ...
