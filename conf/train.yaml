# Primary config of `python -m usv_marl.train`. Choose a curriculum with +experiment=NAME
# (conf/experiment/): pf_source, pf_target, formation, formation_only, route.
defaults:
  - train_schema
  - vessel: cybership2
  - sim: default
  - controller: rbf
  - algorithm: ddpg
  - budget: fast
  - scenario: paper_pf     # the evaluation scenario
  - scenario@eval_formation: paper_formation   # the formation stages' evaluation scenario
  - _self_

experiment: pf
# The letter's curricula judge their formation stages as the letter's system, without the
# low-speed LOS blend that paper_formation turns on for evaluation (docs/model.md, "Formation
# headings at low speed"); +experiment=guided and formation_only train and judge with it.
eval_formation:
  heading_hold_speed: null
seed: 0
device: cpu        # where training runs: the learner and the physics of every stage's env
sim:
  device: ${device}   # one key: sim.device follows device in training
algorithm:
  tau: ${budget.tau}  # one key: the soft-update rate of a training budget (budget.tau)
threads: 0
runs_dir: runs      # stage checkpoints: runs/stages/<stage>-<config hash>/
tensorboard_dir: ${runs_dir}/tb   # one run per stage: <experiment>/<algorithm>/seed<N>/<stage> (make tensorboard)
cache: true
resume: true        # an interrupted stage (Ctrl-C, SIGTERM, SLURM pre-emption) continues from stage_last.pt
progress: true

# The live evaluation of every stage (docs/training.md): `points` times per stage, the last at its
# end, the deterministic actor runs in one batch the evaluation scenario (`scenario`, paper_pf) and
# `episodes` fixed episodes of the training distribution drawn with `seed` (path following), or
# eval_formation (formation); TensorBoard plots it under eval/. It never changes what a stage learns.
live_eval:
  points: 6
  episodes: 16
  seed: 2026
  gif: true           # fleet.gif of the final evaluation in the stage folder

hydra:
  run:
    dir: outputs/train/${experiment}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${experiment}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  callbacks:
    failed_jobs:   # a multirun whose jobs failed ends with one line and exit status 1 (usv_marl/cli.py)
      _target_: usv_marl.cli.FailedJobs

# The distribution of training episodes (usv_marl/config.py: TrainEnvConfig, docs/training.md).
env:
  max_steps: 600                      # 30 s episodes (letter)
  path_length: 100.0                  # m, path (0,0) -> (L,0), rotated by a random path angle
  random_path_length: [50.0, 150.0]   # m, path following: L per episode, so x_e(0) = -L (null: path_length)
  random_speed: [0.5, 1.5]            # constant u_d per episode, m/s (letter: "random constant speed")
  random_y_e: [-15.0, 15.0]           # initial cross-track offset, m
  random_psi_deg: [-45.0, 45.0]       # initial heading relative to the path, deg
  random_path_angle_deg: [-180.0, 180.0]
  random_time_offset: [0.0, 600.0]    # phase of omega(t), s
  random_disturbance_scale: null      # [low, high]: a factor on omega(t)'s amplitude per episode (not in the letter)
  random_start_delay: null            # path following: [low, high] s at rest (u_d = 0) first, then the speed (not in the letter)
  disturbance: true
  uncertainty: true
  pf_integral: false                  # X_PF + y_int, a banded leaky integral of y_e (not in the letter; worse at budget=fast, docs/training.md)
  # formation stage: leader + 2 followers (+-10 m, alpha_d = +-90 deg) starting at random
  # along-track offsets from their slots; the leader holds formation_speed = u_c
  formation_followers:
    - {offset: 10.0, alpha_d_deg: 90.0, start_along: 0.0}
    - {offset: -10.0, alpha_d_deg: -90.0, start_along: 0.0}
  random_start_along: [-10.0, 10.0]
  formation_speed: 1.0
  heading_hold_speed: null            # formation: m/s below which each heading command blends into plain LOS (not in the letter; docs/model.md)
  formation_potential: false          # formation: train with eq. (5) applied near the slot, as deployed (not in the letter; docs/formation.md)
  formation_potential_damping: true   # with formation_potential: eq. (5) damped, as evaluated by default (docs/model.md, "A damped eq. (5)")
  # a random waypoint route per episode (null: one segment); a stage sets it in its own env:
  # (curriculum.stages.N.env, conf/experiment/route.yaml), e.g. {legs: [2, 6], max_turn_deg: 150,
  # leg_length: [30, 150]}; the switch is the acceptance circle of radius acceptance_radius
  random_route: null
  acceptance_radius: 5.0
