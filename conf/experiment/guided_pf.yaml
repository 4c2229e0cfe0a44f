# @package _global_
# The guided recipe's PFACN (docs/training.md, "The guided recipe"; not in the letter): the
# letter's transfer (source reward, then the target reward) with algorithm=ddpg_guided, the
# banded integral y_int as a seventh input, and the 0.5 m cross-track kernel in both stages.
# Not the default curriculum (make train is the letter's); its seed 0 is the shipped PFACN
# (make pretrained; results log, 2026-12-24, rule SHIP3).
defaults:
  - override /algorithm: ddpg_guided
experiment: guided_pf
env:
  pf_integral: true
curriculum:
  stages:
    - name: pf_source
      task: path_following
      reward: {lambda_x: 1.0, lambda_y: 1.0, c: 0.0, sigma_y: 0.5}
      init_from: null
    - name: pf_target
      task: path_following
      reward: {lambda_x: 0.5, lambda_y: 1.5, c: 0.02, sigma_y: 0.5}
      init_from: pf_source
      frames: ${budget.pf_transfer_frames}
