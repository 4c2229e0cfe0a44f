# @package _global_
# The PFACN on the source reward only (lambda_x = 1, lambda_y = 1, c = 0).
experiment: pf_source
curriculum:
  stages:
    - name: pf_source
      task: path_following
      reward: {lambda_x: 1.0, lambda_y: 1.0, c: 0.0}
      init_from: null
