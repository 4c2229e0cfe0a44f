# About 9.4 minutes for pf_source + pf_target on a 2-core laptop-class CPU (565 s measured: bench --only curriculum).
# Two departures from the letter's one-step DDPG make that possible (docs/training.md):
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
formation_updates_per_step: 4   # 4 per step = 0.125 per follower transition: the same FACN quality as 8
                                # (measured, docs/training.md) at half the updates
n_step: 10
tau: 0.005                 # the letter's 0.001 is for its 1.8M-frame budget
checkpoint_every_frames: 10000
validation_every_frames: 7500   # stages with select: best: held-out validation episodes (docs/training.md)
validation_episodes: 32
