"""The target's Kalman filter: constant-velocity prediction, update and line-fit restart.

Model (Sec. 6.2 and 7: the tray's position ``x^t`` and velocity ``xdot^t`` of Eq. 36-37 from
positions only). Per axis, a constant-velocity state (position, velocity) driven by white
acceleration of spectral density ``q``: over ``dt``, ``F = [[1, dt], [0, 1]]`` and
``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``; the measurement is the position with variance
``r``. The axes are independent under this model, so the covariance is kept as three 2x2
blocks (exactly the (6, 6) one without its zeros) and every update is closed-form (Joseph
form, no matrix inverse). ``_reacquire`` restarts the filter from N frames fitted by a
straight line (the order-1 Savitzky-Golay fit of those frames, in closed form). The estimator
that drives these kernels (gate, buffers, statuses) is ``jaxtoss.motion.estimation``.

Single-instance kernels on arrays: ``mean`` (6,) position then velocity, ``cov`` (3, 2, 2).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.2 (Eq. 36-37), Sec. 7 (sensing). R. E. Kalman, "A new approach to linear
  filtering and prediction problems", J. Basic Eng. 82 (1960).
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = []


def _predict(mean, cov, dt, q):
    """Constant-velocity prediction by ``dt`` (either sign) under white acceleration ``q``."""
    p, v = mean[:3], mean[3:]
    a = jnp.abs(dt)
    p00, p01, p11 = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    n00 = p00 + 2.0 * dt * p01 + dt * dt * p11 + q * a ** 3 / 3.0
    n01 = p01 + dt * p11 + q * dt * a / 2.0
    n11 = p11 + q * a
    return jnp.concatenate([p + v * dt, v]), _pack(n00, n01, n11)


def _pack(c00, c01, c11):
    """(3, 2, 2) per-axis covariance from its three entries."""
    return jnp.stack([jnp.stack([c00, c01], -1), jnp.stack([c01, c11], -1)], -2)


def _kf_update(mean_p, cov_p, y, r):
    """Kalman update with a position measurement (innovation ``y``), Joseph form per axis."""
    p00, p01, p11 = cov_p[:, 0, 0], cov_p[:, 0, 1], cov_p[:, 1, 1]
    s = p00 + r
    k0, k1 = p00 / s, p01 / s
    mean = mean_p + jnp.concatenate([k0 * y, k1 * y])
    a = 1.0 - k0
    n00 = a * a * p00 + k0 * k0 * r
    n01 = a * (p01 - k1 * p00) + k0 * k1 * r
    n11 = k1 * k1 * p00 - 2.0 * k1 * p01 + p11 + k1 * k1 * r
    return mean, _pack(n00, n01, n11)


def _reacquire(times, positions, t, mean_p, cov_p, r, gate):
    """Restart from N consecutive gated frames, if they lie on one line within the gate.

    The frames are fitted twice: a free straight line (position and velocity), and a
    position offset with the filter's velocity kept (a jump of the tray along the belt leaves
    the belt's speed alone). They are *consistent* when each frame lies within the gate of
    the free line; the filter's velocity is kept when the free line's velocity differs from
    it by less than the gate (Mahalanobis, 3 dof), else the free line is taken.

    Returns:
      ``(mean (6,), covariance (3, 2, 2), consistent (), kept_velocity ())`` at time ``t``.
    """
    tau = times - t  # (N,) <= 0
    tau_bar = jnp.mean(tau)
    dtau = tau - tau_bar
    s_tt = jnp.maximum(jnp.sum(dtau * dtau), jnp.finfo(tau.dtype).tiny)
    z_bar = jnp.mean(positions, axis=0)  # (3,)
    n = tau.shape[0]
    v1 = jnp.sum(dtau[:, None] * (positions - z_bar), axis=0) / s_tt  # (3,)
    p1 = z_bar - v1 * tau_bar
    resid = positions - p1 - tau[:, None] * v1
    consistent = jnp.all(jnp.sum(resid * resid, axis=1) / r <= gate)
    v_kf = mean_p[3:]
    p11 = cov_p[:, 1, 1]
    d = v1 - v_kf
    keep = jnp.sum(d * d / (r / s_tt + p11)) <= gate
    # Free line: least-squares covariance.
    var_v1 = r / s_tt
    free_cov = _pack(jnp.full(3, r / n) + tau_bar ** 2 * var_v1, jnp.full(3, -tau_bar * var_v1),
                     jnp.full(3, var_v1))
    # Jump: offset with the filter's velocity (and its variance).
    p0 = z_bar - v_kf * tau_bar
    jump_cov = _pack(r / n + tau_bar ** 2 * p11, -tau_bar * p11, p11)
    mean = jnp.where(keep, jnp.concatenate([p0, v_kf]), jnp.concatenate([p1, v1]))
    cov = jnp.where(keep, jump_cov, free_cov)
    return mean, cov, consistent, keep
