# @package hydra.launcher
# Local parallel sweeps (hydra-joblib-launcher, `pip install -e .[sweep]`):
#   python -m usv_marl.train -m +experiment=pf_target seed=0,1,2 hydra/launcher=joblib
# This file shadows the plugin's own `joblib` entry, so it carries every field of the
# plugin's JobLibLauncherConf. Give each job threads = cores / n_jobs (threads=1 on a
# 2-core machine with n_jobs=2): joblib's loky workers already cap OpenMP at that, but an
# explicit threads= is what the job records in its config. docs/sweeps.md.
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: -1                # jobs run at once; -1: one per CPU core
backend: null             # null: loky (separate processes), as chosen by prefer/require
prefer: processes         # processes | threads (threads would share the GIL: keep processes)
require: null             # null | sharedmem
verbose: 0                # > 0: joblib prints progress
timeout: null             # per-job limit (s for loky); null: none
pre_dispatch: 2*n_jobs
batch_size: auto
temp_folder: null
max_nbytes: null
mmap_mode: r
