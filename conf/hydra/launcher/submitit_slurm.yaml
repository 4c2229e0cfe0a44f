# @package hydra.launcher
# SLURM job arrays through submitit (hydra-submitit-launcher, `pip install -e .[sweep]`):
#   python -m usv_marl.train -m +experiment=pf_target seed=0,1,2 threads=4 \
#     hydra/launcher=submitit_slurm hydra.launcher.partition=cpu hydra.launcher.timeout_min=120 \
#     hydra.launcher.cpus_per_task=4 hydra.launcher.mem_gb=8
# One array task per job; the command blocks until every task ends (run it under tmux or
# nohup). This file shadows the plugin's `submitit_slurm` entry (Hydra validates it against
# that schema), so it carries all of the plugin's SlurmQueueConf fields. docs/sweeps.md.
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
# submitit's pickles and each task's .out/.err logs, inside the sweep dir (%j: the SLURM job id)
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
# --- the keys one usually sets (sbatch option in brackets)
partition: null           # [--partition] null: the cluster's default partition
timeout_min: 60           # [--time] wall-clock limit of each task, minutes
cpus_per_task: 4          # [--cpus-per-task] pass the same number as threads=
gpus_per_node: null       # [--gpus-per-node] e.g. 1 with device=cuda sim.device=cuda
mem_gb: 8                 # [--mem] memory per node, GB
# --- the rest of SlurmQueueConf
tasks_per_node: 1         # a training job is one process
nodes: 1
name: ${hydra.job.name}   # [--job-name]
stderr_to_stdout: false
qos: null
comment: null
constraint: null
exclude: null
gres: null                # e.g. gpu:1 where the cluster wants --gres instead of --gpus-per-node
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null         # a string such as 2G; set mem_gb=null if you use it
account: null             # [--account]
# SLURM sends SIGUSR2 this long before timeout_min; submitit then calls the launcher's
# checkpoint(), which requeues the same job (same overrides, same job dir). A requeued
# training job resumes from the checkpoints in its stage dir (runs_dir/stages/<name>-<hash>/).
signal_delay_s: 120
max_num_timeout: 0        # requeues allowed after a timeout (preemptions are always requeued)
additional_parameters: {} # any other sbatch option, e.g. {mail-type: END, mail-user: me@lab}
array_parallelism: 256    # [--array=...%N] tasks of the array running at once
setup: null               # shell lines run before srun, e.g. ["source .venv/bin/activate"]
