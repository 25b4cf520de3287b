# Interception (jaxtoss.interception; Sec. 5 end, Sec. 6.2). Keys mirror the keyword defaults of
# select_intercept and linear_ds_motion (tests/test_interception.py checks they agree).
select:
  horizon: 10.0            # s, latest intercept time searched (the default tray reaches y = -1 m)
  min_time: 0.0            # s, earliest intercept time searched
  n_samples: 201           # path samples before the golden-section refinement
  refine_iterations: 30    # golden-section iterations on the best sample's bracket
  newton_iterations: 2     # Newton steps on the likelihood's time derivative (autodiff) after that
  stationary_speed: 0.001  # m/s, slower counts as standing still
  robot_origin: [0.0, 0.0, 0.0]   # the target recedes when its horizontal distance to this grows
ds:                        # linear DS xdot = -K (x - x_r) estimating the robot path (Sec. 6.2 items 2-3)
  gain: 1.5                # 1/s, the authors' absolute-motion DS gain (reference setup)
  max_speed: 1.15          # m/s, the authors' maximum end-effector speed; null for no saturation
  tolerance: 0.01          # m, distance to the release position counted as arrived
  max_time: 10.0           # s, longest motion integrated
