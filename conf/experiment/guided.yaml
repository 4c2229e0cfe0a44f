# @package _global_
# The guided recipe's whole curriculum (docs/training.md, "The guided recipe"; not in the
# letter): guided_pf's two PF stages (algorithm=td3_guided), then the letter's FACN stage with
# the guided options on the letter's DDPG and networks, trained with that frozen PFACN steering
# every vehicle, each heading blended into plain LOS below 0.5 m/s of surge (docs/model.md,
# "Formation headings at low speed": a course-based law is undefined at rest).
# Not the default curriculum (make train is the letter's); its seed 0 is what ships
# (make pretrained, make pretrained-formation). paper_formation and survey evaluate with the same
# blend by default.
defaults:
  - override /algorithm: td3_guided
experiment: guided
env:
  pf_integral: true
  heading_hold_speed: 0.5     # the formation stage's env (the PF stages ignore it)
eval_formation:
  heading_hold_speed: 0.5     # and its evaluation scenario
curriculum:
  pf_checkpoint: null
  stages:
    - name: pf_source
      task: path_following
      reward: {lambda_x: 1.0, lambda_y: 1.0, c: 0.0, sigma_y: 0.25}
      init_from: null
      env: {random_disturbance_scale: [0.25, 1.75]}
    - name: pf_target
      task: path_following
      reward: {lambda_x: 0.5, lambda_y: 1.5, c: 0.02, sigma_y: 0.25}
      init_from: pf_source
      frames: ${budget.pf_transfer_frames}
      env: {random_disturbance_scale: [0.25, 1.75]}
      algorithm: {transfer_actor_anchor: 1.0}
    - name: formation
      task: formation
      init_from: null
      # algorithm=ddpg_guided's values (results log, 2026-12-25, rules R5F, R5FS and ODD)
      algorithm:
        name: ddpg
        policy_delay: 1
        hidden: [400, 300]
        prior_pull_course_lead: null   # the lead and the mirror are the PFACN's
        pf_mirror_odd: false
