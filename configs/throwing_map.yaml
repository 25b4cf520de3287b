# Inverse throwing map (Sec. 4.1, jaxtoss.learning.throwing_map): train on 2/3 of the shooting
# dataset, validate on 1/3 (split by position index, the same split for every eta).
# The defaults of EM live in jaxtoss.learning.mixture.EMConfig (group "mixture", a structured
# config of jaxtoss.config) and those of the map in jaxtoss.learning.throwing_map; this file
# holds only the app's choices (null: the library's default).
# python experiments/train_throwing_map.py [key=value ...]   e.g. mixture.max_iterations=100
defaults:
  - mixture: default        # EMConfig: max_iterations, tol, reg_covar, n_init, kmeans_iterations, chunk_size
  - _self_

dataset: data/shooting/dataset.npz   # from experiments/make_shooting_dataset.py
train_fraction: 0.6666667   # of the positions; the rest is the held-out set
split_seed: 0
seed: 0                     # EM seeding (a JAX PRNG key)
x64: false
devices: null               # split EM's data over this many local devices; null: the default

parameterisation: null      # similarity | planar | cartesian; null: throwing_map.DEFAULT_PARAMETERISATION
# K: the candidates are fitted on sweep_rows training rows and scored on a validation slice
# carved out of the *training* positions (validation_fraction); the held-out 1/3 is only used
# for the final report. selection: "heldout" (the smallest K whose validation velocity RMSE
# is within selection_slack of the lowest one) or "bic" (lowest BIC).
n_components: [20, 40, 60, 80, 120]
selection: heldout
selection_slack: 0.25
validation_fraction: 0.1
sweep_rows: 300000
validation_rows: 20000

# Parameterisation comparison at equal K (trained on sweep_rows, scored on compare.rows of the
# held-out set); an empty list skips it.
compare:
  parameterisations: [similarity, planar, cartesian]
  n_components: null        # K of the comparison; null: throwing_map.DEFAULT_N_COMPONENTS
  rows: 20000

# Final model: all training rows at the selected K (max_train_rows caps them; null = all).
max_train_rows: null
offgrid_rows: 20000         # fresh points, eta uniform in range, solved by min_speed_release
figures: true
model_name: throwing_map.npz

hydra:
  run:
    dir: outputs/throwing_map/${now:%Y-%m-%d_%H-%M-%S}
