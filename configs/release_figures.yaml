# Fig. 10-11 of the paper (Sec. 4.4): ten feasible release states of the dual arm.
# python experiments/release_figures.py [key=value ...]
#   e.g. backend=jax, 'landing_points=[[0.7,0.0,0.25],[0.8,0.2,0.25]]', release.max_iterations=100
defaults:
  - release: default          # ReleaseConfig of the SQP (Algorithm 1)
  - robot: default            # the dual arm (DualArm.from_config)
  - _self_

# Landing points on the conveyor's tray surface (z = 0.25 m), x 0.70-0.85 m, |y| <= 0.4 m, each
# feasible with the shipped throwing map and the default release settings (the app prints the
# check). On a 3 x 9 grid over x 0.7-0.9 m, |y| <= 0.4 m, 24 of 27 points are feasible; the
# misses are the corners x = 0.9 m, y = -0.4, -0.3, +0.4 m (NO_FEASIBLE_VELOCITY / NOT_CONVERGED).
landing_points:
  - [0.70, -0.40, 0.25]
  - [0.75, -0.30, 0.25]
  - [0.75, -0.20, 0.25]
  - [0.80, -0.10, 0.25]
  - [0.70, 0.00, 0.25]
  - [0.85, 0.00, 0.25]
  - [0.85, 0.10, 0.25]
  - [0.75, 0.20, 0.25]
  - [0.80, 0.30, 0.25]
  - [0.70, 0.40, 0.25]
object:                       # the paper's box (setup.md); eta from Eq. 8
  mass: 1.9
  size: 0.26
  drag_coefficient: 1.05
  air_density: 1.2
eta: null                     # 1/m; null: computed from the object
backend: clarabel             # QP backend of solve_release: clarabel | jax
x64: false
tolerance_radius: 0.05        # m, the magenta circle of Fig. 10 (the solver's landing_tol)
fig10: release_fig10.png      # written into the Hydra run directory
fig11: release_fig11.png
docs_dir: docs/figures        # copies of the PNGs (relative to the checkout); null: none

hydra:
  run:
    dir: outputs/release_figures/${now:%Y-%m-%d_%H-%M-%S}
