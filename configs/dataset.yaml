# Training set of the inverse throwing map (Sec. 4.1.2, R1 of paper-results.md):
# n_positions relative landing points x eta.count values of eta, minimum-speed solutions.
# python experiments/make_shooting_dataset.py [key=value ...]
defaults:
  - shooting: default
  - _self_

n_positions: 100000
reach: [0.05, 2.5]          # m, throwing reach (distance from the release point)
cone_half_angle: 1.3089969  # rad (5 pi / 12) around +x
radial_sampling: uniform    # "uniform" in reach, or "volume" (uniform in the sector's volume)
eta: {low: 0.0, high: 0.3, count: 20}
seed: 0
chunk_size: 65536           # points per jitted solve
x64: false
out_dir: data/shooting      # per-eta chunk files (resumable) and the merged dataset.npz

hydra:
  run:
    dir: ${out_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
