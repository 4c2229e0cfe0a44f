# Course-based LOS (Fossen 2011, ch. 10): steers the course, not the heading, so the crab
# angle of the current is compensated: r_d = sat(k_chi (-atan(y_e / Delta) - chi_e), +-r_max),
# chi_e = atan2(y_e_dot, |x_e_dot|). Untuned: the letter's Delta and a unit gain (GuidanceConfig).
defaults:
  - guidance_schema
  - _self_
name: clos
