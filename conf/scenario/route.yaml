# One vessel along a waypoint route (usv_marl/route.py, docs/model.md "Waypoint routes"):
# a transit from the start point (0, 0) through 4 waypoints, with turns of +45 (starboard),
# -90 (port) and +135 deg (starboard); legs of 60, 70.7, 70.7 and 80 m. The vessel starts
# as in paper_pf: 10 m to port of the first leg, heading north, at rest; 1 m/s; disturbance
# and model uncertainty on. The run lasts long enough for the route (duration: null).
defaults:
  - route_scenario_schema
  - _self_
name: route
task: path_following
route:
  waypoints: [[0.0, 0.0], [60.0, 0.0], [110.0, 50.0], [160.0, 0.0], [160.0, 80.0]]
  acceptance_radius: 5.0            # R, m: a leg ends inside the circle of radius R around its end
  switching: circle                 # circle | along_track (x_e >= -R)
initial_pose: [0.0, -10.0, 0.0]     # x (m), y (m), psi (deg)
initial_velocity: [0.0, 0.0, 0.0]   # u, v (m/s), r (rad/s)
speed: 1.0                          # u_d, m/s
duration: null                      # s; null: 1.2 x route length / speed + 30 s
# disturbance, uncertainty and measurement_noise: their schemas' defaults (omega(t) and Delta
# on at scale 1, phase 0; no measurement noise; usv_marl/config.py), overridable as
# scenario.disturbance.enabled=false, scenario.measurement_noise.y_e_std=0.2, ...
