# @package _global_
# The letter's transfer: source reward, then the target reward (lambda_x = 0.5,
# lambda_y = 1.5, c = 0.02), initialised from every network parameter of the source stage.
experiment: pf_target
curriculum:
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
