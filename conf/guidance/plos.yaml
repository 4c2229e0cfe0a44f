# Pure pursuit and LOS (Niu et al. 2016): heading fixed point psi_d = theta_d - (k2/k1) y_e;
# k1, k2 (GuidanceConfig).
defaults:
  - guidance_schema
  - _self_
name: plos
