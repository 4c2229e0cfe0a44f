# Adaptive LOS (Fossen 2023): estimates the crab angle beta_hat.
defaults:
  - guidance_schema
  - _self_
name: alos
delta: 5.0
gamma: 0.005   # adaptation gain (Fossen suggests 0.001 for ships; tuned on paper_pf, docs/model.md)
k_psi: 1.0
r_max: 0.5
