# The project's formation "paper scenario" (NED): leader path (0,0) -> (200,0), everyone
# at rest, u_c = 1 m/s; Follower1 to starboard (offset +10 m, alpha_d = +90 deg, 10 m
# ahead of the leader), Follower2 to port (offset -10 m, alpha_d = -90 deg, 10 m behind);
# the leader bursts to 1.3 m/s for t in [20, 30) s; 60 s; disturbance on.
defaults:
  - formation_scenario_schema
  - _self_
name: paper_formation
task: formation
path:
  start: [0.0, 0.0]
  end: [200.0, 0.0]
speed: 1.0
duration: 60.0
followers:
  - {offset: 10.0, alpha_d_deg: 90.0, start_along: 10.0}
  - {offset: -10.0, alpha_d_deg: -90.0, start_along: -10.0}
leader_burst: {start: 20.0, end: 30.0, speed: 1.3}
leaves: []          # followers that leave mid-run, e.g. [{follower: 1, t: 35.0}] (0-based index)
heading_hold_speed: 0.5   # m/s: below it a vessel's heading command blends into plain LOS (docs/model.md, "Formation headings at low speed")
# disturbance, uncertainty: their schemas' defaults (omega(t) and Delta on at scale 1, phase
# 0; usv_marl/config.py), overridable as scenario.disturbance.enabled=false, ...
