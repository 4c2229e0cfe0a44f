# CyberShip II (Skjetne, Smogeli, Fossen 2004); coefficients are the schema defaults
# (usv_marl/vessel.py: CyberShip2), overridable as vessel.model.<name>=...
defaults:
  - vessel_schema
  - _self_
name: cybership2
tau_u_max: 30.0   # N   (docs/model.md, "Vessel": the real thrusters cannot hold 1 m/s against omega)
tau_r_max: 5.0    # N m
