# Integration of eq. (1): the letter's control period and RK4 (values: SimConfig in
# usv_marl/config.py, the one home of every default; print them with --cfg job).
defaults:
  - sim_schema
  - _self_
