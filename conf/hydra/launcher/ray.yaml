# @package hydra.launcher
# Ray (hydra-ray-launcher, `pip install -e .[ray]`): each job is a Ray task.
#   local Ray runtime, started and stopped by the sweep:
#     python -m usv_marl.train -m +experiment=pf_target seed=0,1,2 threads=1 hydra/launcher=ray
#   an existing cluster (started with `ray start --head` on a machine with this repo and env):
#     ... hydra/launcher=ray hydra.launcher.ray.init.address=auto      # on the head node
#     ... hydra.launcher.ray.init.address=ray://HEAD:10001             # Ray client, elsewhere
# This file shadows the plugin's `ray` entry (Hydra validates it against that schema).
# docs/sweeps.md.
_target_: hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher
ray:
  init:                   # keyword arguments of ray.init()
    address: null         # null: start a local Ray runtime; auto | HOST:6379 | ray://HOST:10001
    # The plugin fills in object_store_memory=75 MB when the key is missing, which ray.init()
    # refuses when it connects to an existing cluster: null here lets Ray choose (local) and
    # works with an address. Local-only keys (num_cpus, include_dashboard, ...) can be added
    # with +hydra.launcher.ray.init.KEY=VALUE; leave them out when address is set.
    object_store_memory: null
  remote:                 # keyword arguments of ray.remote() for each job
    num_cpus: 1           # CPUs Ray reserves per job: jobs at once = cluster CPUs / num_cpus;
                          # pass the same number as threads=
    num_gpus: 0           # 1 with device=cuda sim.device=cuda
    max_retries: 0        # a job that crashed is not retried
