# The project's path-following "paper scenario" (docs/model.md, "Scenario paper_pf"): NED,
# path (0,0) -> (100,0), vessel at (0,-10) heading north at rest, u_d = 1 m/s, 60 s,
# disturbance omega(t) and model uncertainty Delta on.
defaults:
  - pf_scenario_schema
  - _self_
name: paper_pf
task: path_following
path:
  start: [0.0, 0.0]
  end: [100.0, 0.0]
initial_pose: [0.0, -10.0, 0.0]     # x (m), y (m), psi (deg)
initial_velocity: [0.0, 0.0, 0.0]   # u, v (m/s), r (rad/s)
speed: 1.0                          # u_d, m/s
duration: 60.0                      # s
# disturbance, uncertainty and measurement_noise: their schemas' defaults (omega(t) and Delta
# on at scale 1, phase 0; no measurement noise; usv_marl/config.py), overridable as
# scenario.disturbance.enabled=false, scenario.measurement_noise.y_e_std=0.2, ...
