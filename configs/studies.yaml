# Base config of experiments/study.py: the paper's experiments (Sec. 7) as Hydra studies.
#   python experiments/study.py +study=constant_speed backend=kinematic
#   python experiments/study.py -m +study=constant_speed study.target_speed=0.1,0.2,0.3
#   python experiments/study.py -m +study=perturbed study.adaptation=true,false hydra/launcher=joblib
# A study is a jaxtoss.studies.Study (configs/study/*.yaml); its defaults live in the code.
# Every job writes episodes.csv and summary.json into its run directory,
#   <results_dir>/<study>/<backend>/<its overrides>
# so a re-run finds it finished and skips it (force=true runs it again).
backend: kinematic            # jaxtoss.sim.simulate backend: kinematic (mujoco, mjx: physics)
simulator: jaxtoss.sim.simulate  # the simulation front, by import path (same signature)
method: null                  # simulate's batch method: null picks (map on a CPU, vmap on a GPU)
batch_size: 10                # episodes per compiled call: a progress line after each (GPU: raise it)
x64: false                    # float64
force: false                  # run finished jobs again
results_dir: outputs/studies  # experiments/collect.py gathers what is below it
compilation_cache: ${oc.env:JAXTOSS_CACHE_DIR,"~/.cache/jaxtoss/jax"}  # null: none
cpu_devices: auto             # JAX CPU devices: auto = one per core (a batch's episodes split over them); 1: one

hydra:
  run:
    dir: ${results_dir}/${oc.select:study.name,no_study}/${backend}/${hydra.job.override_dirname}
  sweep:
    dir: ${results_dir}/${oc.select:study.name,no_study}/${backend}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        # what does not decide the numbers, or names the folder above, stays out of its name
        exclude_keys: [study, backend, simulator, force, results_dir, batch_size, method, x64,
                       compilation_cache, cpu_devices, hydra/launcher, hydra.launcher.n_jobs,
                       hydra.launcher.timeout_min, hydra.launcher.partition,
                       hydra.launcher.gpus_per_node]
  callbacks:
    sweep_guard:              # a failed job fails the sweep, whatever the launcher reports
      _target_: jaxtoss.studies.sweep.SweepGuard
