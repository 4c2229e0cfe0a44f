# @package _global_
# The whole curriculum of the letter: the PFACN (source reward, then target reward), then
# the FACN shared by every follower, trained with the frozen PFACN steering every vehicle.
# Stages whose checkpoint for the same config exists are skipped; give an existing PFACN
# with curriculum.pf_checkpoint=PATH (and drop the PF stages with +curriculum=...).
experiment: formation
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
    - name: formation
      task: formation
      init_from: null
