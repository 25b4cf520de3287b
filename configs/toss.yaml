# Main job: python -m jaxtoss [key=value ...]
# Plans a toss onto the moving target: the intercept on the target's path with the highest
# tossable likelihood (Sec. 5), the feasible release state there (Algorithm 1), the robot path
# and the target's state-to-go (Eq. 33-37); prints them and draws the plan in 3-D.
defaults:
  - release: default          # ReleaseConfig of the SQP (Algorithm 1)
  - robot: default            # the dual arm (DualArm.from_config)
  - interception: default     # select_intercept and linear_ds_motion settings
  - _self_

target:                       # the tray on the conveyor (setup.md): position and velocity estimates
  position: [0.75, 2.0, 0.25] # m, tray centre on its surface
  velocity: [0.0, -0.3, 0.0]  # m/s, along the belt towards the robot
object:                       # the paper's box (setup.md); eta from Eq. 8
  mass: 1.9
  size: 0.26
  drag_coefficient: 1.05
  air_density: 1.2
eta: null                     # 1/m; null: computed from the object
workspace: null               # tossable-workspace .npz; null: the shipped one (assets/)
backend: jax                  # QP backend of solve_release: jax | clarabel
pick_position: [0.45, 0.0, 0.35]  # m, box centre when grasped: the start of the robot's path
max_attempts: 8               # intercept candidates tried when the release there is infeasible
x64: false
figure: plan.png              # written into the Hydra run directory

hydra:
  run:
    dir: outputs/toss/${now:%Y-%m-%d_%H-%M-%S}
