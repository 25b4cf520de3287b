# Beyond the paper: one factor at a time around the constant 0.30 m/s trial. Each factor's
# levels include the default (so each factor's row set has its own baseline):
#   python experiments/study.py -m +study=sensitivity \
#     study.factor=scenario.measurement_noise,scenario.measurement_rate,kinematic.estimator.noise_std \
#     study.level=0,1,2,3
# and on a physics backend (eta mismatch, mass, release timing; the drag law, three):
#   python experiments/study.py -m +study=sensitivity backend=mujoco \
#     study.factor=physics.perturb.eta,physics.perturb.mass,physics.perturb.release_jitter \
#     study.level=0,1,2,3
#   python experiments/study.py -m +study=sensitivity backend=mujoco \
#     study.factor=physics.drag study.level=0,1,2
#   python experiments/study.py -m +study=sensitivity backend=mujoco \
#     study.factor=physics.grasp study.level=0,1
#   python experiments/study.py -m +study=sensitivity backend=mujoco study.physics.grasp=contact \
#     study.factor=kinematic.controller.follow_through study.level=0,1
# and the planner's own choices (any backend; each sets both planners, factor_paths):
#   python experiments/study.py -m +study=sensitivity \
#     study.factor=map_refine,qp_backend study.level=0,1
defaults:
  - schema
  - _self_
name: sensitivity
title: one factor at a time around the constant 0.30 m/s trial
factors:
  scenario.measurement_noise: [0.0, 0.001, 0.005, 0.02]      # m, the motion capture's noise
  scenario.measurement_rate: [30.0, 60.0, 120.0, 240.0]      # Hz (the estimator assumes 120)
  kinematic.estimator.noise_std: [0.0001, 0.001, 0.01, 0.05] # m, what the estimator assumes
  # Physics backends only (backend=mujoco or mjx; the kinematic backend refuses them):
  physics.perturb.eta: [0.0, 0.1, 0.2, 0.3]                  # half-range of the eta mismatch
  physics.perturb.mass: [0.0, 0.05, 0.1, 0.2]                # half-range of the mass factor
  physics.perturb.release_jitter: [0.0, 0.0025, 0.005, 0.01] # s, half-range of the release
  physics.drag: [paper, mujoco, none]  # the drag law: Eq. 7 as a force, MuJoCo's fluid, none
  physics.grasp: [weld, contact]       # the weld, or the pads' friction (MuJoCo C only)
  # s, the hands' follow-through after the release (what the contact grasp needs, with
  # study.physics.grasp=contact; docs/simulation.md)
  kinematic.controller.follow_through: [0.0, 0.08]
  # The planner (both of the agent's planners, through factor_paths):
  map_refine: [0, 2]         # Gauss-Newton steps of the release on the exact landing error
                             # (0: the throwing map's velocity as it is, Eq. 9; 2: the default)
  qp_backend: [jax, clarabel]  # the release QPs: the pure-JAX interior point, or Clarabel
                               # (a host callback from inside the jitted episode)
factor_paths:
  map_refine: [kinematic.planner.release.polish_iterations,
               kinematic.carry_planner.release.polish_iterations]
  qp_backend: [kinematic.planner.backend, kinematic.carry_planner.backend]
factor: scenario.measurement_noise
level: 1
