# DDPG as in the letter (Lillicrap et al. 2016 hyperparameters where the letter gives them).
defaults:
  - algorithm_schema
  - _self_
name: ddpg
hidden: [400, 300]       # ReLU hidden layers of actor and critic (letter)
actor_lr: 1.0e-4         # letter
critic_lr: 1.0e-3        # letter
gamma: 0.99              # letter
tau: 0.001               # soft target update (letter)
batch_size: 128          # letter
buffer_size: 1000000     # letter
noise: gaussian          # gaussian | ou (Ornstein-Uhlenbeck, theta = ou_theta)
sigma_init: 0.3          # exploration std, fraction of the action half-range
sigma_end: 0.05
annealing_frames: 0      # 0: anneal over the whole stage
ou_theta: 0.15
weight_decay: 0.0
pf_obs_scale: [3.1416, 0.5, 10.0, 1.0, 100.0, 1.0]   # X_PF is divided by this (not in the letter)
pf_int_scale: 5.0                                    # y_int is divided by this (with env.pf_integral)
formation_obs_scale: [0.1, 0.05]                     # X_F (rad, rad/s)
fused_adam: false        # PyTorch's fused Adam kernel (cpu, cuda): the same rule, other rounding, ~0.9 ms less per update (docs/training.md)
compile: false           # torch.compile the TorchRL loss forward (docs/training.md)
policy_delay: 1          # critic steps per actor step and target update (DDPG: every step)
critic_layer_norm: false # LayerNorm after each hidden layer of the critic (not in the letter)
target_noise: 0.2        # unused by DDPG (TD3's target policy smoothing)
target_noise_clip: 0.5
