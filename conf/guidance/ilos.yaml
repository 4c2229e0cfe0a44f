# Integral LOS (Borhaug, Pavlov, Pettersen 2008): delta, kappa (GuidanceConfig).
defaults:
  - guidance_schema
  - _self_
name: ilos
