# Dense QP solver defaults (jaxtoss.qp.QPSettings; the test suite checks they agree).
# null = the per-dtype default: float64 / float32.
max_iter: 30              # interior-point iterations of the jax backend (typically 6-12 used)
tol: null                 # optimality tolerance: 1e-9 / 1e-5 (also Clarabel's tol_feas, tol_gap_*)
infeas_tol: null          # infeasibility-certificate tolerance: 1e-8 / 1e-4
reg: null                 # static regularisation of the reduced Hessian: 1e-11 / 1e-7
rank_tol: null            # relative singular value of a redundant equality: 1e-10 / 1e-5
reduced_tol_factor: 1000.0  # ALMOST_SOLVED: the tests pass with tol * this factor
step_fraction: 0.99       # fraction to the boundary
min_step: 1.0e-10         # shorter steps end with INSUFFICIENT_PROGRESS
clarabel_max_iter: 100    # Clarabel's max_iter
