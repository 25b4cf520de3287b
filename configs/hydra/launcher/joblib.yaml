# Local parallel jobs: python experiments/study.py -m hydra/launcher=joblib ...
# (pip install "jaxtoss[cluster]"). Each job is a process with its own JAX (and compile).
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: 2                     # jobs at once (-1: one per CPU; each JAX process uses several)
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
