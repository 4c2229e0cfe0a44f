# Line-of-sight guidance (Fossen 2011): psi_d = gamma_p - atan(y_e / Delta).
defaults:
  - guidance_schema
  - _self_
name: los
delta: 5.0     # look-ahead distance, m (the letter's value)
k_psi: 1.0     # shared psi_d -> r_d conversion gain, 1/s
r_max: 0.5     # rad/s
