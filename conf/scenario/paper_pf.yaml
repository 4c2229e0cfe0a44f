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
disturbance:
  enabled: true
  scale: 1.0
  time_offset: 0.0
uncertainty:
  enabled: true
  scale: 1.0
measurement_noise:                  # beyond the letter: what the guidance law measures
  y_e_std: 0.0                      # m, white Gaussian on y_e
  psi_std_deg: 0.0                  # deg, white Gaussian on psi
  seed: 0
