hydra:
  run:
    dir: outputs/train/${experiment}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: experiments/results/reproduce/train
    subdir: ${hydra.job.num}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: 2
    backend: null
    prefer: processes
    require: null
    verbose: 0
    timeout: null
    pre_dispatch: 2*n_jobs
    batch_size: auto
    temp_folder: null
    max_nbytes: null
    mmap_mode: r
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params: null
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks:
    failed_jobs:
      _target_: usv_marl.cli.FailedJobs
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra.sweep.dir=experiments/results/reproduce/train
    - hydra/launcher=joblib
    - hydra.launcher.n_jobs=2
    - hydra.mode=MULTIRUN
    task:
    - +experiment=formation
    - seed=0,1,2
    - runs_dir=/work/main/runs
    - progress=false
    - threads=1
  job:
    name: train
    chdir: false
    override_dirname: +experiment=formation,progress=false,runs_dir=/work/main/runs,seed=0,1,2,threads=1
    id: ???
    num: ???
    config_name: train
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/main
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/main/conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      experiment: formation
      scenario@eval_formation: paper_formation
      scenario: paper_pf
      budget: fast
      algorithm: ddpg
      controller: rbf
      sim: default
      vessel: cybership2
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: joblib
      hydra/output: default
  verbose: false
experiment: formation
vessel:
  name: cybership2
  model:
    m: 23.8
    I_z: 1.76
    x_g: 0.046
    X_udot: -2.0
    Y_vdot: -10.0
    Y_rdot: 0.0
    N_vdot: 0.0
    N_rdot: -1.0
    X_u: -0.72253
    X_uu: -1.32742
    X_uuu: -5.86643
    Y_v: -0.88965
    Y_vv: -36.47287
    Y_rv: -0.805
    Y_r: -7.25
    Y_vr: -0.845
    Y_rr: -3.45
    N_v: 0.0313
    N_vv: 3.95645
    N_rv: 0.13
    N_r: -1.9
    N_vr: 0.08
    N_rr: -0.75
  tau_u_max: 30.0
  tau_r_max: 5.0
sim:
  dt: 0.05
  substeps: 1
  method: rk4
  dtype: float32
  device: ${device}
  compile: false
  check_finite: true
controller:
  name: rbf
  nodes: 11
  gamma1: 4.0
  gamma3: 4.0
  kappa1: 0.003
  kappa3: 0.5
  K1: 2.0
  K3: 10.0
  alpha1: 5.0
  alpha3: 5.0
  mu_u: 20.0
  mu_r: 20.0
  width: 1.0
  u_range:
  - 0.0
  - 2.0
  v_range:
  - -0.5
  - 0.5
  r_range:
  - -0.5
  - 0.5
  adapt: true
  adaptation_error: compensated
  kp_u: 40.0
  ki_u: 10.0
  kd_u: 0.0
  kp_r: 20.0
  ki_r: 5.0
  kd_r: 0.0
  filter_T_u: 0.5
  filter_T_r: 0.1
algorithm:
  name: ddpg
  hidden:
  - 400
  - 300
  actor_hidden: null
  actor_lr: 0.0001
  critic_lr: 0.001
  gamma: 0.99
  tau: ${budget.tau}
  batch_size: 128
  buffer_size: 1000000
  noise: gaussian
  sigma_init: 0.3
  sigma_end: 0.05
  annealing_frames: 0
  ou_theta: 0.15
  weight_decay: 0.0
  pf_obs_scale:
  - 3.1416
  - 0.5
  - 10.0
  - 1.0
  - 100.0
  - 1.0
  pf_int_scale: 5.0
  pf_features: null
  formation_obs_scale:
  - 0.1
  - 0.05
  fused_adam: false
  compile: false
  policy_delay: 1
  target_noise: 0.2
  target_noise_clip: 0.5
  critic_layer_norm: false
  critic_previous_action: false
  prior: null
  prior_k_chi: null
  prior_frames: 10000
  prior_fit_updates: 2000
  prior_critic_updates: 2000
  transfer_critic_updates: 0
  transfer_actor_anchor: 0.0
  prior_pull: 0.0
  prior_pull_width: 3.0
  transfer_replay: false
  actor_average_rate: 0.0
  actor_rate_penalty: 0.0
  actor_rate_l1: false
  actor_spatial_penalty: 0.0
  actor_spatial_sigma: 0.05
budget:
  name: fast
  num_envs: 16
  pf_frames: 60000
  pf_transfer_frames: 30000
  formation_frames: 80000
  init_random_frames: 2000
  updates_per_step: 8
  formation_updates_per_step: 4
  n_step: 10
  tau: 0.005
  checkpoint_every_frames: 10000
  validation_every_frames: 7500
  validation_episodes: 32
  validation_seed: 1000003
  validation_min_converged: 0.9375
  validation_max_median_rmse: 0.2
scenario:
  name: paper_pf
  task: path_following
  path:
    start:
    - 0.0
    - 0.0
    end:
    - 100.0
    - 0.0
  initial_pose:
  - 0.0
  - -10.0
  - 0.0
  initial_velocity:
  - 0.0
  - 0.0
  - 0.0
  speed: 1.0
  duration: 60.0
  disturbance:
    enabled: true
    scale: 1.0
    time_offset: 0.0
  uncertainty:
    enabled: true
    scale: 1.0
  measurement_noise:
    y_e_std: 0.0
    psi_std_deg: 0.0
    seed: 0
env:
  max_steps: 600
  path_length: 100.0
  random_path_length:
  - 50.0
  - 150.0
  random_speed:
  - 0.5
  - 1.5
  random_y_e:
  - -15.0
  - 15.0
  random_psi_deg:
  - -45.0
  - 45.0
  random_path_angle_deg:
  - -180.0
  - 180.0
  random_time_offset:
  - 0.0
  - 600.0
  random_disturbance_scale: null
  random_start_delay: null
  disturbance: true
  uncertainty: true
  pf_integral: false
  formation_followers:
  - offset: 10.0
    alpha_d_deg: 90.0
    start_along: 0.0
  - offset: -10.0
    alpha_d_deg: -90.0
    start_along: 0.0
  heading_hold_speed: null
  random_start_along:
  - -10.0
  - 10.0
  formation_speed: 1.0
  random_route: null
  acceptance_radius: 5.0
eval_formation:
  name: paper_formation
  task: formation
  path:
    start:
    - 0.0
    - 0.0
    end:
    - 200.0
    - 0.0
  speed: 1.0
  duration: 60.0
  followers:
  - offset: 10.0
    alpha_d_deg: 90.0
    start_along: 10.0
  - offset: -10.0
    alpha_d_deg: -90.0
    start_along: -10.0
  leader_burst:
    start: 20.0
    end: 30.0
    speed: 1.3
  leaves: []
  heading_hold_speed: null
  disturbance:
    enabled: true
    scale: 1.0
    time_offset: 0.0
  uncertainty:
    enabled: true
    scale: 1.0
curriculum:
  stages:
  - name: pf_source
    task: path_following
    reward:
      lambda_x: 1.0
      lambda_y: 1.0
      c: 0.0
      sigma_y: 1.0
    init_from: null
    frames: 0
    select: last
    env: {}
    algorithm: {}
  - name: pf_target
    task: path_following
    reward:
      lambda_x: 0.5
      lambda_y: 1.5
      c: 0.02
      sigma_y: 1.0
    init_from: pf_source
    frames: ${budget.pf_transfer_frames}
    select: last
    env: {}
    algorithm: {}
  - name: formation
    task: formation
    reward:
      lambda_x: 1.0
      lambda_y: 1.0
      c: 0.0
      sigma_y: 1.0
    init_from: null
    frames: 0
    select: last
    env: {}
    algorithm: {}
  pf_checkpoint: null
live_eval:
  points: 6
  episodes: 16
  seed: 2026
  gif: true
seed: 0
device: cpu
threads: 1
runs_dir: /work/main/runs
tensorboard_dir: ${runs_dir}/tb
cache: true
resume: true
progress: false
export: null
