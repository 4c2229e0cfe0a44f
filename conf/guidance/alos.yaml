# Adaptive LOS (Fossen 2023): estimates the crab angle beta_hat; delta, gamma (GuidanceConfig).
defaults:
  - guidance_schema
  - _self_
name: alos
