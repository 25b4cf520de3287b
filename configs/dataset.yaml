# Training set of the inverse throwing map (Sec. 4.1.2, R1 of paper-results.md): n_positions
# relative landing points x eta.count values of eta, minimum-speed solutions, written in the
# format of jaxtoss.flight.dataset. The defaults of the solver and of the sampled domain live in
# the code (jaxtoss.flight.shooting.ShootingConfig, jaxtoss.flight.dataset.Domain) and reach
# Hydra as structured configs (jaxtoss.config); this file holds only the app's own choices.
# python experiments/make_shooting_dataset.py [key=value ...]
#   e.g. n_positions=20000 eta.count=5 domain.reach=[0.1,2.0] shooting.max_speed=12
defaults:
  - shooting: default       # ShootingConfig: max_speed, max_iterations, landing_tol, step, max_time
  - domain: default         # Domain: reach, cone_half_angle, eta_range, radial
  - _self_

n_positions: 100000
eta:
  count: 20                 # values of eta, evenly spaced over domain.eta_range (ends included)
seed: 0                     # of the sampled positions (a JAX PRNG key)
chunk_size: null            # points per jitted solve; null: jaxtoss.flight.dataset.CHUNK_SIZE
x64: false
out_dir: data/shooting      # per-eta part files (resumable) and the merged dataset.npz

hydra:
  run:
    dir: ${out_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
