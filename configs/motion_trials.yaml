# The closed-loop trials of the motion issue (Sec. 7 of the paper), kinematic backend.
# python experiments/motion_trials.py [run=[constant]] [trials.constant.n_episodes=20] ...
# Every default of the controller, planner and estimator lives in the code
# (jaxtoss.sim.KinematicConfig); this file holds only the trials' own choices.
run: [constant, sinusoid, pull_back, jump, reverse]   # trials to run, in order
seed: 0                       # jax.random.key(seed), split per trial and speed
backend: kinematic
radii: [0.05, 0.10]           # m, the paper's "within" radii
trials:
  constant:                   # Sec. 7.1: constant belt speeds, 1 mm measurement noise
    kind: constant
    speeds: [0.10, 0.15, 0.20, 0.25, 0.30, 0.35, 0.40, 0.45]
    adaptation: [true]
    n_episodes: 100
    profile: {}
  sinusoid:                   # Sec. 7.2: v = v_nom + a_pert sin(omega_e t), the paper's values
    kind: sinusoid
    speeds: [0.30]
    adaptation: [true, false]
    n_episodes: 100
    profile: {amplitude: 0.15}
  pull_back:                  # Sec. 7.2: the tray pulled back for 1 s at a random moment
    kind: pull_back
    speeds: [0.30]
    adaptation: [true]
    n_episodes: 100
    profile: {pull_back_speed: -0.15, pull_back_duration: 1.0, event_window: [4.0, 6.0]}
  jump:                       # the tray displaced +-0.1 m along the belt at a random moment
    kind: jump
    speeds: [0.30]
    adaptation: [true]
    n_episodes: 100
    profile: {jump_distance: 0.1, event_window: [4.0, 6.0]}
  reverse:                    # the belt reverses for good before the robot could toss
    kind: reverse
    speeds: [0.30]
    adaptation: [true]
    n_episodes: 20
    profile: {reverse_speed: -0.30, event_window: [2.0, 3.0]}
results: motion_trials.json   # written into the Hydra run directory

hydra:
  run:
    dir: outputs/motion_trials/${now:%Y-%m-%d_%H-%M-%S}
