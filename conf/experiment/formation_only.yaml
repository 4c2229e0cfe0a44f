# @package _global_
# The FACN alone, steering every vehicle with an existing PFACN (default: the shipped one).
experiment: formation_only
curriculum:
  pf_checkpoint: usv_marl/pretrained/pfacn.pt
  stages:
    - name: formation
      task: formation
      init_from: null
