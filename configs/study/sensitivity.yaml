# Beyond the paper: one factor at a time around the constant 0.30 m/s trial. Each factor's
# levels include the default (so each factor's row set has its own baseline):
#   python experiments/study.py -m +study=sensitivity \
#     study.factor=scenario.measurement_noise,scenario.measurement_rate,kinematic.estimator.noise_std \
#     study.level=0,1,2,3
defaults:
  - schema
  - _self_
name: sensitivity
title: one factor at a time around the constant 0.30 m/s trial
factors:
  scenario.measurement_noise: [0.0, 0.001, 0.005, 0.02]      # m, the motion capture's noise
  scenario.measurement_rate: [30.0, 60.0, 120.0, 240.0]      # Hz (the estimator assumes 120)
  kinematic.estimator.noise_std: [0.0001, 0.001, 0.01, 0.05] # m, what the estimator assumes
factor: scenario.measurement_noise
level: 1
awaiting:
  eta_mismatch: the kinematic backend flies the box with the planner's own eta (Models.eta)
  mass: the kinematic backend carries the box rigidly (mass acts only through eta, and the shipped workspace is trained for one eta)
  release_jitter: needs the physics backends' release (the kinematic release is exact)
  drag_law: the kinematic backend flies the box by the planner's exact drag model (Eq. 8)
  map_refine: needs a throwing map shipped without refine (only the refined map is shipped)
  qp_backend: the episode runs inside jit, where only the jax QP runs (clarabel is a host call)
