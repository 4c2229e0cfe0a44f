# Plain PID on u_e and r_e with conditional-integration anti-windup (ref. [5]'s comparison);
# its gains are ControllerConfig's kp_*, ki_*, kd_* (usv_marl/config.py).
defaults:
  - controller_schema
  - _self_
name: pid
