# Line-of-sight guidance (Fossen 2011): psi_d = gamma_p - atan(y_e / Delta). Its parameters
# (delta, and k_psi, r_max of the shared psi_d -> r_d conversion) are GuidanceConfig's.
defaults:
  - guidance_schema
  - _self_
name: los
