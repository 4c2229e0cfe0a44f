# The letter's budget: 3000 PF episodes (and as many again after the transfer) and 2000
# formation episodes of 600 steps; one-step DDPG, one gradient update per transition,
# tau = 0.001. Hours of CPU: meant for a GPU or a cluster.
defaults:
  - budget_schema
  - _self_
name: paper
num_envs: 16
pf_frames: 1800000           # 3000 episodes x 600 steps
pf_transfer_frames: 1800000  # "other conditions remain the same"
formation_frames: 1200000    # 2000 episodes x 600 steps
init_random_frames: 10000
updates_per_step: 16         # = num_envs: one update per transition
formation_updates_per_step: null   # the formation stage's: null = updates_per_step
n_step: 1
tau: 0.001
checkpoint_every_frames: 100000
validation_every_frames: 100000
validation_episodes: 32
validation_seed: 1000003
validation_min_converged: 0.9375   # select: best_smooth passes a policy when >= this fraction converge (the issue's 60 of 64)
validation_max_median_rmse: 0.2    # m, and their median RMSE after 25 s is at most this
