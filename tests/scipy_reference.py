"""Independent float64 references built on scipy (used by tests and benchmarks only).

Nothing here imports jaxtoss: flights are integrated by ``scipy.integrate.solve_ivp`` (DOP853,
tight tolerances, terminal events) and shooting is solved one problem at a time with a scalar
root finder (``brentq``) inside a bounded scalar minimisation over the release angle: what a
user would write without jaxtoss.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

G = 9.81
RTOL = 1e-11
ATOL = 1e-12


def _rhs(eta, dim):
    def f(_, s):
        v = s[dim:]
        a = -eta * math.sqrt(float(v @ v)) * v
        a[-1] -= G
        return np.concatenate([v, a])

    return f


def landing(x0, v0, eta, height, t_max=10.0, rtol=RTOL, atol=ATOL):
    """First downward crossing of z = height: (position (3,), time) or (None, None)."""
    def event(_, s):
        return s[2] - height

    event.terminal, event.direction = True, -1
    s0 = np.concatenate([np.asarray(x0, float), np.asarray(v0, float)])
    sol = solve_ivp(_rhs(eta, 3), (0.0, t_max), s0, method="DOP853", rtol=rtol, atol=atol,
                    events=event)
    if len(sol.t_events[0]) == 0:
        return None, None
    return sol.y_events[0][0][:3], float(sol.t_events[0][0])


def trajectory(x0, v0, eta, times):
    """Positions (T, 3) at the given times."""
    s0 = np.concatenate([np.asarray(x0, float), np.asarray(v0, float)])
    sol = solve_ivp(_rhs(eta, 3), (0.0, float(times[-1])), s0, method="DOP853", rtol=RTOL,
                    atol=ATOL, t_eval=np.asarray(times, float))
    return sol.y[:3].T


def crossing_height(speed, theta, r, eta, rtol=1e-10, atol=1e-12):
    """Planar flight: (z, v_z) where it crosses the vertical line at r, or (nan, nan)."""
    def event(_, s):
        return s[0] - r

    event.terminal, event.direction = True, 1
    s0 = np.array([0.0, 0.0, speed * math.cos(theta), speed * math.sin(theta)])
    sol = solve_ivp(_rhs(eta, 2), (0.0, 30.0), s0, method="DOP853", rtol=rtol, atol=atol,
                    events=event)
    if len(sol.t_events[0]) == 0:
        return math.nan, math.nan
    y = sol.y_events[0][0]
    return float(y[1]), float(y[3])


def speed_for_angle(theta, r, z, eta, v_max=30.0, **kw):
    """Least speed at angle theta whose flight descends through (r, z), or inf."""
    def f(v):
        return crossing_height(v, theta, r, eta, **kw)[0] - z

    lo = 1e-3
    f_hi = f(v_max)
    if not f_hi > 0:
        return math.inf
    # Bisect the bracket down to where the sign changes first, then refine.
    v = brentq(lambda v: f(v) if math.isfinite(f(v)) else -1.0, lo, v_max, xtol=1e-13,
               rtol=1e-13)
    _, vz = crossing_height(v, theta, r, eta, **kw)
    return v if vz < 0 else math.inf


def min_speed_release(relative_landing, eta, n_grid=24, **kw):
    """Minimal release speed and angle by an exhaustive angle scan plus bounded refinement.

    Returns:
      (speed, theta).
    """
    x, y, z = (float(c) for c in relative_landing)
    r = math.hypot(x, y)
    lim = 0.5 * math.pi - 1e-4
    grid = np.linspace(-lim, lim, n_grid)
    speeds = np.array([speed_for_angle(t, r, z, eta, **kw) for t in grid])
    k = int(np.argmin(speeds))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    res = minimize_scalar(lambda t: speed_for_angle(t, r, z, eta, **kw), bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-9})
    return float(res.fun), float(res.x)
