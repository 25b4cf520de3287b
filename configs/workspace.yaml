# Tossable workspace (Sec. 5, jaxtoss.planning.workspace): sample -> label with the release-state
# solver (resumable chunks) -> GMM with BIC over K -> delta_toss -> held-out validation -> figures.
# python experiments/make_workspace.py [n=... key=value ...]
# The defaults of every setting live in the code and reach Hydra as structured configs
# (jaxtoss.config): workspace = jaxtoss.planning.workspace.WorkspaceConfig (the sector, chunk
# size, held-out fraction, K candidates, pass fraction: workspace.sampling.z_range=[null,null],
# workspace.chunk_size=1000, ...), release = ReleaseConfig, object = jaxtoss.OBJECTS,
# mixture = EMConfig. This file holds only the app's own choices.
defaults:
  - workspace: default        # WorkspaceConfig
  - release: default          # ReleaseConfig of the labelling solver (Algorithm 1)
  - object: paper_box         # the object (eta of Eq. 8): paper_box | sim_box | small_box | ...
  - mixture: default          # jaxtoss.learning.mixture.EMConfig of the fit
  - _self_

mode: workspace               # workspace | reach_bound (rebuild assets/reach_bound.npz)
reach_spins: [0.1, 1.0]       # rad/s: one reach table per spin bound (mode=reach_bound)
reach_seed: 0                 # of the configurations' keys, jax.random.key(reach_seed + i)
reach_check: 3000             # fresh configurations of the coverage check
reach_out: assets/reach_bound.npz
n: 100000                     # sampled positions (the paper: 1e5); the first n are the same for any n
seed: 0                       # of the sampling key, jax.random.key(seed)
split_seed: 0                 # of the held-out split's key
fit_seed: 0                   # of EM's k-means++ key
eta: null                     # 1/m; null: the object's (one model per eta)
backend: null                 # QP backend of the labelling solver; null: solve_release_batch's
method: null                  # solve_release_batch's method (vmap | loop | queue); null: its
                              # default for the device
devices: null                 # split each chunk, and the EM fit's data, over this many local
                              # devices (vmap solves; jaxtoss.parallel); null: the default device
x64: false
out_dir: data/workspace       # chunks/ (resumable), labels.npz, the model, metrics.json, figures
mixture:
  n_init: 2                   # k-means++ restarts per K (the library's default is 1)

model_name: tossable_workspace.npz
note: ""                      # stored in the model's info, e.g. "provisional: ..."
figures:
  samples: workspace_fig12_samples.png      # Fig. 12: samples, feasible red / infeasible blue
  contours: workspace_fig13_contours.png    # Fig. 13: projections and likelihood contours
  tray_plane: workspace_tray_plane.png      # likelihood at the tray surface z = tray_z
  roc: workspace_roc.png                    # held-out ROC curve, delta marked
  n_samples: 4000                           # points drawn in Fig. 12 (the paper: 4000)
  tray_z: 0.25                              # m, the conveyor tray surface (setup.md)
copy_figures_to: docs/figures   # null: figures stay in out_dir only
copy_model_to: null             # e.g. assets/tossable_workspace.npz to ship the model

hydra:
  run:
    dir: ${out_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
