# DDPG as in the letter (Lillicrap et al. 2016 hyperparameters where the letter gives them):
# AlgorithmConfig's defaults (usv_marl/config.py), overridable as algorithm.<key>=...
defaults:
  - algorithm_schema
  - _self_
name: ddpg
