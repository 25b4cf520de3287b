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
factor: scenario.measurement_noise
level: 1
awaiting:
  map_refine: needs a throwing map shipped without refine (only the refined map is shipped)
  qp_backend: the episode runs inside jit, where only the jax QP runs (clarabel is a host call)
