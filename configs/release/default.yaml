# Release-state SQP (jaxtoss.release.ReleaseConfig; Algorithm 1). The QP settings of both levels
# are the "qp" group (configs/qp/default.yaml).
dt: 0.15                     # s, step length of Eq. 19
max_iterations: 60
plateau_iterations: 5        # stop after this many iterations of negligible cost change
plateau_tol: 0.01            # relative cost change counted as negligible
landing_tol: 0.05            # m, accepted landing error under the exact free-flight model
grasp_tol: 0.001             # largest accepted |J_c dq|_inf
grasp_distance_tol: 0.001    # m, largest accepted | |p_R - p_L| - box width |
grasp_rotation_tol: 0.008726646259971648  # rad (0.5 deg), pads' relative rotation vs the grasp's
orientation_tol: 0.03490658503988659      # rad (2 deg), box orientation vs the requested one
max_release_spin: 0.1        # rad/s, box angular speed at release (the paper: no rotation)
projection_iterations: 2     # Gauss-Newton steps back onto the grasp per SQP iteration
start_tol: 0.01              # m/rad, grasp error of q0 still counted as holding the box
gamma: 0.8                   # feasibility vs minimum-velocity task (Eq. 29)
kp: 6.0                      # Eq. 29 gains
kd: 6.0
kp_orientation: 10.0
kd_orientation: 5.0
w_position: 1.0              # bottom-level task weights (Eq. 22, 28)
w_orientation: 0.5
w_angular: 1.0               # top-level weight on the object's angular velocity
damping: 0.0001
pinv_damping: 0.01
stop_at_first_feasible: true # the paper's rule, made precise (accurate_tol, patience)
accurate_tol: 0.005          # m, a feasible candidate this accurate stops the loop at once
patience: 6                  # iterations run on after the first feasible candidate
polish_iterations: 2         # Gauss-Newton steps on the exact landing error (0: off)
polish_radius: 0.25          # m, candidates landing this close get polished
polish_tol: 0.002            # m, candidates landing this close are left as they are
polish_damping: 0.001        # proximal weight of a polish step
polish_weight: 100.0         # landing residual vs the angular-velocity term
