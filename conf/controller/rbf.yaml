# Adaptive RBF-NN controller, eqs. (3)-(4), with the letter's gains: ControllerConfig's
# defaults (usv_marl/config.py), overridable as controller.<key>=...
defaults:
  - controller_schema
  - _self_
name: rbf
