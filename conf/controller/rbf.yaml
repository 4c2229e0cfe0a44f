# Adaptive RBF-NN controller, eqs. (3)-(4), with the letter's gains.
defaults:
  - controller_schema
  - _self_
name: rbf
nodes: 11
gamma1: 4.0      # Gamma_1 = 4 I
gamma3: 4.0      # Gamma_3 = 4 I
kappa1: 0.003
kappa3: 0.5
K1: 2.0
K3: 10.0
alpha1: 5.0
alpha3: 5.0
mu_u: 20.0
mu_r: 20.0
width: 1.0                 # Gaussian width b of S(Z) (not given in the letter)
u_range: [0.0, 2.0]        # RBF centres spread over this box (not given in the letter)
v_range: [-0.5, 0.5]
r_range: [-0.5, 0.5]
adapt: true                # false: Gamma = 0 (no adaptation), for the ablation
adaptation_error: compensated   # compensated (z = e + beta) | tracking (eq. (4) as printed)
filter_T_u: 0.5            # reference filter for u_d_dot, s
filter_T_r: 0.1            # reference filter for r_d_dot, s
