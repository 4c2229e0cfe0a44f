# @package _global_
# The guided recipe's PFACN (docs/training.md, "The guided recipe"; not in the letter): the
# letter's transfer (source reward, then the target reward) with algorithm=td3_guided, the
# banded integral y_int as a seventh input, the 0.25 m cross-track kernel in both stages, a
# random amplitude of the current per training episode, and the transfer anchored to its source.
# Not the default curriculum (make train is the letter's); its seed 0 is the shipped PFACN
# (make pretrained; results log, 2026-12-25, rule ODD).
defaults:
  - override /algorithm: td3_guided
experiment: guided_pf
env:
  pf_integral: true
curriculum:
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
