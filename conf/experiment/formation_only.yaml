# @package _global_
# The FACN alone, steering every vehicle with an existing PFACN (default: the shipped one, a
# course-based law: so, as in +experiment=guided, every heading blends into plain LOS below
# 0.5 m/s of surge, docs/model.md "Formation headings at low speed"; with another PFACN given
# as curriculum.pf_checkpoint, set env. and eval_formation.heading_hold_speed=null to drop it).
experiment: formation_only
env:
  heading_hold_speed: 0.5
eval_formation:
  heading_hold_speed: 0.5
curriculum:
  pf_checkpoint: usv_marl/pretrained/pfacn.pt
  stages:
    - name: formation
      task: formation
      init_from: null
