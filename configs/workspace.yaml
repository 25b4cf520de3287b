# Tossable workspace (Sec. 5, jaxtoss.planning.workspace): sample -> label with the release-state solver
# (resumable chunks) -> GMM with BIC over K -> delta_toss -> held-out validation -> Fig. 12-13.
# python experiments/make_workspace.py [n=... chunk=... key=value ...]
defaults:
  - release: default        # ReleaseConfig of the labelling solver (Algorithm 1)
  - mixture: default        # EM options (max_iter, tol, reg_covar, n_init, kmeans_iter, ...)
  - _self_

n: 100000                   # sampled positions (the paper: 1e5); the first n are the same for any n
seed: 0                     # sampling seed
chunk: 256                  # points per solver call (and per resumable chunk file)
sampling:                   # the sector of Sec. 5, world frame
  reach: [0.2, 1.75]        # m from the center
  half_angle: 1.0471975512  # rad (pi / 3) about +x
  center: [0.0, 0.0, 0.0]   # the dual-arm frame's origin, midway between the bases
  z_range: [-0.75, null]    # m: above the floor (setup.md); [null, null]: the paper's whole cone
object:                     # the paper's box (setup.md); eta from Eq. 8
  mass: 1.9
  size: 0.26
  drag_coefficient: 1.05
  air_density: 1.2
eta: null                   # 1/m; null: computed from the object (one model per eta)
backend: jax                # QP backend of the labelling solver
x64: false
out_dir: data/workspace     # chunks/ (resumable), labels.npz, the model, metrics.json, figures

heldout_fraction: 0.2       # of the labelled points, kept out of the fit for validation
split_seed: 0
n_components: [8, 12, 13, 16, 20, 24, 28, 32, 40]   # K candidates of the BIC sweep (paper: 13)
fit_seed: 0                 # EM's k-means++ seed
pass_fraction: 0.995        # of the feasible training points pass delta_toss (paper: 0.99; see
                            # jaxtoss.planning.workspace.PASS_FRACTION: 0.99 gives held-out recall 0.988)
mixture:
  n_init: 2                 # k-means++ restarts per K

model_name: tossable_workspace.npz
note: ""                    # stored in the model's info, e.g. "provisional: ..."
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
