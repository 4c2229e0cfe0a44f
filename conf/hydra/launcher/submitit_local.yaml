# @package hydra.launcher
# submitit's local executor: every job of the sweep is a separate process on this machine,
# all started at once, with the same folder layout and logs as on SLURM (a dry run of a
# SLURM sweep). `pip install -e .[sweep]`.
#   python -m usv_marl.train -m +experiment=pf_source seed=0,1 threads=1 hydra/launcher=submitit_local
# This file shadows the plugin's `submitit_local` entry (Hydra validates it against that
# schema), so it carries all of the plugin's LocalQueueConf fields. docs/sweeps.md.
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # pickles and each job's .out/.err logs
timeout_min: 60           # each job is killed after this many minutes
cpus_per_task: null       # not enforced locally: pass threads= to each job instead
gpus_per_node: null       # > 0: CUDA_VISIBLE_DEVICES is split among the jobs
tasks_per_node: 1
mem_gb: null              # not enforced locally
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
