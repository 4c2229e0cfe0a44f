# The default budget: minutes for pf_source + pf_target on a 2-core CPU (`python -m
# usv_marl.bench --only curriculum` measures it). Two departures from the letter's one-step
# DDPG make that possible (docs/training.md):
# 10-step returns, which carry the narrow r_ye = exp(-0.5 y_e^2) back to the approach
# from 15 m away within a few thousand updates, and a faster target update.
defaults:
  - budget_schema
  - _self_
name: fast
num_envs: 16
pf_frames: 60000           # pf_source: 100 episodes of 600 steps
pf_transfer_frames: 30000  # pf_target, initialised from pf_source
formation_frames: 80000     # formation: 2 followers x 16 envs per step
init_random_frames: 2000
updates_per_step: 8        # 0.5 updates per transition
formation_updates_per_step: 4   # 0.125 per follower transition: as good a FACN as 8 (results log)
n_step: 10
tau: 0.005                 # the letter's 0.001 is for its 1.8M-frame budget
checkpoint_every_frames: 10000
validation_every_frames: 7500   # stages with select: best: held-out validation episodes
validation_episodes: 32
validation_seed: 1000003        # the validation episodes' own seed (never a training seed)
validation_min_converged: 0.9375   # select: best_smooth passes a policy when >= this fraction converge (the issue's 60 of 64)
validation_max_median_rmse: 0.2    # m, and their median RMSE after 25 s is at most this
