# Primary config of `python -m usv_marl.evaluate`: one scenario, one guidance law.
defaults:
  - evaluate_schema
  - vessel: cybership2
  - sim: default
  - controller: rbf
  - guidance: los
  - scenario: paper_pf
  - _self_

seed: 0
figures: true
threads: 0

hydra:
  run:
    dir: outputs/evaluate/${scenario.name}/${guidance.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/evaluate/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${guidance.name}_${controller.name}
  job:
    chdir: false
  callbacks:
    failed_jobs:   # a multirun whose jobs failed ends with one line and exit status 1 (usv_marl/cli.py)
      _target_: usv_marl.cli.FailedJobs
