"""Joint-space tracking: from the controller's joint-velocity commands to motor torques.

The controller (``jaxtoss.motion.controller``) commands joint velocities at 200 Hz, as the real
robot's joint interface takes them; the physics plants turn them into the 14 motor torques at
every physics step (2.5 ms; two per control tick) by **computed torque plus PD** on a
commanded-position reference:

    dq_ref(s)  = dq_prev + s (dq_cmd - dq_prev),  s in [0, 1) through the tick
    ddq_ref    = (dq_cmd - dq_prev) / dt                      (the ramp's acceleration)
    q_ref     += integral of dq_ref over the physics step     (exact for the ramp)
    tau        = clip(M(q) (ddq_ref + k_p (q_ref - q) + k_d (dq_ref - dq)) + c(q, dq) - tau_p,
                      -tau_max, tau_max)

with ``M`` the arms' joint-space inertia (armature included), ``c`` MuJoCo's bias forces
(gravity, Coriolis), ``tau_p`` the passive joint damping and ``tau_max`` the effort limits of
``reference/setup.md`` (the scene's actuator ``ctrlrange``). The ramp spreads each velocity step
over its tick (the command is reached at the tick's end: half a tick of delay against the
kinematic plant's ``q += dt dq``), so the reference is smooth enough for a feedforward
acceleration. The gains give the joint error the dynamics ``e'' + k_d e' + k_p e = 0``:
``k_p = omega^2``, ``k_d = 2 zeta omega`` (``TrackingConfig``). The box's load while welded
to the left pad is not modelled by ``M`` and ``c`` (the constraint carries it): the PD takes it.
The reference is moved to the measured joints when it lags by more than ``max_lag`` (a
saturated motor), so that no error winds up.

Both plants call these functions: with numpy arrays (MuJoCo C on the host) or jax arrays
(MJX, inside jit), through the ``xp`` argument. Single instance.

References:
  M. Bombile, A. Billard, Sec. 6 (the velocity-controlled arms); reference/setup.md (effort
  limits).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

__all__ = ["TrackingConfig", "reference_step", "tracking_torque"]


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """Gains of the joint tracking law (hashable settings).

    Attributes:
      omega: natural frequency of the joint error (rad/s): ``k_p = omega^2``; 50 rad/s keeps
        ``k_d h`` = 0.25 at the 2.5 ms physics step (explicit PD: stable below 2).
      damping_ratio: ``zeta``: ``k_d = 2 zeta omega`` (1: critically damped).
      max_lag: the reference is re-anchored to the measured joints beyond this error (rad).
    """

    omega: float = 50.0
    damping_ratio: float = 1.0
    max_lag: float = 0.1

    def __post_init__(self):
        for name in ("omega", "damping_ratio", "max_lag"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v <= 0:
                raise ValueError(f"{name}: expected a positive number, got {v!r}")

    @property
    def kp(self) -> float:
        return float(self.omega) ** 2

    @property
    def kd(self) -> float:
        return 2.0 * float(self.damping_ratio) * float(self.omega)


def reference_step(q_ref, dq_prev, dq_cmd, s0, s1, dt, xp=jnp):
    """The reference moved over the tick fraction ``[s0, s1]`` of the ramp.

    Args:
      q_ref: (14,) reference joints at ``s0``.
      dq_prev, dq_cmd: (14,) the previous tick's command and this tick's.
      s0, s1: tick fractions (0 <= s0 <= s1 <= 1).
      dt: the control period (s).
      xp: ``numpy`` or ``jax.numpy``.

    Returns:
      (14,) ``q_ref + dt integral_{s0}^{s1} dq_ref(s) ds``.
    """
    mean = dq_prev + 0.5 * (s0 + s1) * (dq_cmd - dq_prev)
    return q_ref + (s1 - s0) * dt * mean


def tracking_torque(mass_matrix, bias, q, dq, q_ref, dq_prev, dq_cmd, s, dt, effort,
                    cfg: TrackingConfig, xp=jnp):
    """The motor torques of the tracking law (module docstring) and the reference used.

    Args:
      mass_matrix: (14, 14) the arms' joint-space inertia.
      bias: (14,) bias minus passive forces of the arm joints (``qfrc_bias - qfrc_passive``).
      q, dq: (14,) measured joints.
      q_ref: (14,) commanded-position reference at this instant.
      dq_prev, dq_cmd: (14,) the previous and the current velocity command.
      s: () the fraction of the tick elapsed.
      dt: the control period (s).
      effort: (14,) the effort limits (N m).
      cfg: ``TrackingConfig``.
      xp: ``numpy`` or ``jax.numpy``.

    Returns:
      ``(tau, q_ref)``: (14,) torques within ``+-effort``; the reference (re-anchored to ``q``
      when it lagged by more than ``cfg.max_lag``).
    """
    lagging = xp.max(xp.abs(q_ref - q)) > cfg.max_lag
    q_ref = xp.where(lagging, q, q_ref)
    dq_ref = dq_prev + s * (dq_cmd - dq_prev)
    ddq_ref = (dq_cmd - dq_prev) / dt
    acc = ddq_ref + cfg.kp * (q_ref - q) + cfg.kd * (dq_ref - dq)
    tau = mass_matrix @ acc + bias
    return xp.clip(tau, -effort, effort), q_ref
