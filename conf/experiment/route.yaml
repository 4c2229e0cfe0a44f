# @package _global_
# Beyond one straight line (docs/training.md, "Routes"): the letter's curriculum, then each
# network transferred to random waypoint routes. pf_route starts from pf_target's networks on
# short legs (so that most 30 s episodes cross a switch and start a leg with a large heading
# error); formation is the letter's FACN stage, steered by pf_route; formation_route starts from
# it on random routes with turns of up to 90 deg (the sharpest the 10 m slots allow on 40 m
# legs) in 60 s episodes, so that every episode has a turn.
experiment: route
curriculum:
  pf_checkpoint: null
  stages:
    - name: pf_source
      task: path_following
      reward: {lambda_x: 1.0, lambda_y: 1.0, c: 0.0}
      init_from: null
    - name: pf_target
      task: path_following
      reward: {lambda_x: 0.5, lambda_y: 1.5, c: 0.02}
      init_from: pf_source
      frames: ${budget.pf_transfer_frames}
    - name: pf_route
      task: path_following
      reward: {lambda_x: 0.5, lambda_y: 1.5, c: 0.02}
      init_from: pf_target
      frames: ${budget.pf_transfer_frames}
      env:
        random_route: {legs: [2, 4], max_turn_deg: 150.0, leg_length: [15.0, 35.0]}
    - name: formation
      task: formation
      init_from: null
    - name: formation_route
      task: formation
      init_from: formation
      env:
        max_steps: 1200
        random_route: {legs: [2, 3], max_turn_deg: 90.0, leg_length: [40.0, 60.0]}
