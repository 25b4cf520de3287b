# submitit's local executor: the SLURM path run on this machine, one process per job
# (what tests/test_study.py runs). python experiments/study.py -m hydra/launcher=submitit_local ...
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 60               # time limit per job (minutes)
cpus_per_task: null
gpus_per_node: null
tasks_per_node: 1
mem_gb: null
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
