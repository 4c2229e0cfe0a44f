# CyberShip II (Skjetne, Smogeli, Fossen 2004): the coefficients and actuator limits are
# VesselConfig's defaults (usv_marl/config.py, usv_marl/vessel.py: CyberShip2), overridable as
# vessel.model.<name>=... and vessel.tau_u_max=...
defaults:
  - vessel_schema
  - _self_
name: cybership2
