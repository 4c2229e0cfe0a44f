# Optuna (TPE) search over the fast budget's DDPG settings (hydra-optuna-sweeper,
# `pip install -e .[sweep]`), minimising what `python -m usv_marl.train` returns: the last
# stage's cross_track_rmse_after_25s on the paper_pf scenario (m).
#   python -m usv_marl.train -m +experiment=pf_source hydra/sweeper=pf_optuna \
#     hydra.sweeper.n_trials=40 hydra.sweeper.sampler.seed=1
# Add hydra/launcher=joblib hydra.sweeper.n_jobs=2 threads=1 to run 2 trials at a time (a
# batch of n_jobs trials is asked from the sampler, run, then told). The best trial lands
# in <sweep dir>/optimization_results.yaml. Not named `optuna.yaml`: that would be
# validated against the plugin's schema, whose defaults list Hydra then refuses.
# docs/sweeps.md.
defaults:
  - optuna                # the plugin's OptunaSweeperConf (hydra/sweeper/optuna)
  - override sampler: tpe # hydra/sweeper/sampler: tpe | random | cmaes | ...
  - _self_

direction: minimize
study_name: pf_fast
storage: null             # null: in memory; sqlite:///pf_fast.db keeps the study across runs
n_trials: 20
n_jobs: 1                 # trials per batch, run at once by the launcher
sampler:
  seed: 0                 # the TPE sampler's seed: the same seed asks the same first trials
  n_startup_trials: 10    # random trials before TPE takes over
params:
  algorithm.actor_lr: tag(log, interval(1.0e-5, 1.0e-3))
  algorithm.critic_lr: tag(log, interval(1.0e-4, 1.0e-2))
  budget.n_step: int(interval(1, 10))            # integers, both ends included
  budget.updates_per_step: choice(2, 4, 8, 16)
  algorithm.sigma_init: interval(0.1, 0.5)
