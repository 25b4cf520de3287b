# A SLURM cluster: python experiments/study.py -m hydra/launcher=submitit_slurm
#   hydra.launcher.partition=gpu hydra.launcher.gpus_per_node=1 hydra.launcher.timeout_min=60 ...
# (pip install "jaxtoss[cluster]"; one job per setting, one GPU each, as an array job).
# One study over several GPUs or nodes: hydra.launcher.nodes=N hydra.launcher.tasks_per_node=G
#   hydra.launcher.gpus_per_node=G: one process per GPU, jax.distributed started from the
#   job's environment; each process runs its slice of the episodes and writes its shard, the
#   last one merges them (jaxtoss.studies.shards).
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
partition: null               # the cluster's partition (sbatch --partition)
gpus_per_node: 1              # GPUs per job (one job runs on one node)
timeout_min: 60               # time limit per job (minutes)
cpus_per_task: 8
tasks_per_node: 1
mem_gb: 32
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
qos: null
comment: null
constraint: null
exclude: null
gres: null
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null
account: null
signal_delay_s: 120
max_num_timeout: 0            # no re-submission on timeout (a job does not checkpoint)
additional_parameters: {}
array_parallelism: 64         # jobs running at once
setup: null                   # shell lines before srun (module load ..., source venv)
