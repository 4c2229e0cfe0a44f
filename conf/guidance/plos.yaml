# Pure pursuit and LOS (Niu et al. 2016): heading fixed point psi_d = theta_d - (k2/k1) y_e.
defaults:
  - guidance_schema
  - _self_
name: plos
k1: 0.9
k2: 0.18
k_psi: 1.0
r_max: 0.5
