# Fig. 10-11 of the paper (Sec. 4.4): ten feasible release states of the dual arm.
# python experiments/release_figures.py [key=value ...]
#   e.g. backend=jax, 'landing_points=[[0.7,0.0,0.25],[0.8,0.2,0.25]]', release.max_iterations=100
# The defaults of every setting live in the code and reach Hydra as structured configs
# (jaxtoss.config); this file holds only the app's own choices.
defaults:
  - release: default          # ReleaseConfig of the SQP (Algorithm 1); landing_tol is the circle
  - robot: default            # jaxtoss.robot.RobotConfig (DualArm.from_config)
  - object: paper_box         # the box held and tossed (eta of Eq. 8): jaxtoss.OBJECTS
  - _self_

# Landing points on the conveyor's tray surface (z = 0.25 m), x 0.70-0.85 m, |y| <= 0.4 m, each
# feasible with the shipped throwing map and the default release settings (the app prints the
# check; docs/release.md has the feasibility of a wider grid).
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
eta: null                     # 1/m; null: the object's
backend: null                 # QP backend of solve_release: jax | clarabel; null: its default
x64: false
fig10: release_fig10.png      # written into the Hydra run directory
fig11: release_fig11.png
docs_dir: docs/figures        # copies of the PNGs (relative to the checkout); null: none

hydra:
  run:
    dir: outputs/release_figures/${now:%Y-%m-%d_%H-%M-%S}
