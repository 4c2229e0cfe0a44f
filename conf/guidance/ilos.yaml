# Integral LOS (Borhaug, Pavlov, Pettersen 2008).
defaults:
  - guidance_schema
  - _self_
name: ilos
delta: 5.0
kappa: 0.2     # integral gain (tuned on paper_pf for CyberShip II scale, docs/model.md)
k_psi: 1.0
r_max: 0.5
