# Plain PID on u_e and r_e with conditional-integration anti-windup (ref. [5]'s comparison).
defaults:
  - controller_schema
  - _self_
name: pid
kp_u: 40.0
ki_u: 10.0
kd_u: 0.0
kp_r: 20.0
ki_r: 5.0
kd_r: 0.0
filter_T_u: 0.5
filter_T_r: 0.1
