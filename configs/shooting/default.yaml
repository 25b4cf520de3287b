# Minimum-speed shooting solver (jaxtoss.flight.shooting.min_speed_release) and free-flight integration.
max_speed: 15.0      # m/s; faster releases count as unreachable
iterations: 30       # Newton iteration budget (typically 3-7 are used)
landing_tol: 1.0e-4  # m; accepted distance between the verified landing and the point
step: 0.02           # s; RK4 step of the rollouts (landing error ~1e-6 m)
max_time: 3.0        # s; longest flight considered
