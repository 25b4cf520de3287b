"""Gains and limits of the task-space DS of Eq. 31 (``DSConfig``), their one source of defaults.

Shared by the coordinated DS (``jaxtoss.motion.ds``: reach, retract) and the toss DS
(``jaxtoss.motion.toss_ds``), with the synchronised orientation gain that
``DSConfig.orientation_sync`` defines (``_sync_gain``: the orientation error shrinks at least
as fast as the position error, so the pads arrive aligned).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.1 (Eq. 31) and Sec. 6.3 (Eq. 38, 40). [4]: M. Bombile, A. Billard,
  "Dual-arm control for coordinated fast grabbing and tossing of an object", RA-L 2022.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

__all__ = ["DSConfig"]


@dataclasses.dataclass(frozen=True)
class DSConfig:
    """Gains and limits of the task-space DS (hashable: static under jit); the one source of
    defaults (``reference/motion.md``: the authors' ``parameters.yaml`` and ``ThrowingDS``).

    Attributes:
      abs_position_gain: absolute (mid-point) position gain (1/s).
      abs_orientation_gain: absolute orientation gain (1/s).
      rel_position_gain: relative (right minus left) position gain (1/s).
      rel_orientation_gain: relative orientation gain (1/s).
      v_max: end-effector linear speed saturation (m/s).
      w_max: end-effector angular speed saturation (rad/s).
      orientation_sync: the orientation gains are at least ``orientation_sync * speed /
        distance-to-go`` (capped at ``orientation_gain_max``), so the orientation error shrinks
        at least as fast as the position error (as ``distance ** orientation_sync``) and the
        pads arrive aligned (the authors couple the orientation to the position the same way,
        by slerp on the position error); 0 switches it off.
      orientation_gain_max: cap of that synchronised gain (1/s); below 1 / (5 ms) so one
        explicit 200 Hz step never overshoots.
      reach_speed: desired reaching speed, the upper speed bound of the reach (m/s).
      contact_speed: desired impact speed of each pad on its face (m/s).
      approach_distance: the pre-grasp points lie this far outside the faces (m).
      align_tol: lateral misalignment of a pad with its grasp point (across the face normal)
        at which the relative motion switches from pre-grasp to grasp, the centre of a tanh
        switch (m).
      align_slope: slope of that switch (1/m).
      contact_tol: pads within this distance of their grasp points are in contact; within it
        the reach's speed floor fades linearly to zero (m).
      toss_gain: first-order stiffness of the toss DS far from the release line (1/s; the
        authors' settling time of 1 s gives sqrt(16) = 4).
      toss_orientation_gain: orientation gain of the toss (1/s).
      toss_min_speed: lower bound of the speed along the release line (m/s); only a degenerate
        (zero) release velocity reaches it.
      rho: radius of the modulation region around the release point (m).
      toss_backoff: approach point ``x_B`` behind the release point (units of rho).
      toss_stop: stop point ``x_E`` beyond the release point (units of rho).
      toss_hold: distance past the release point still travelled at the full release speed
        (units of rho; 6 mm, one 5 ms tick at 1.2 m/s), so a release triggered on the tick
        after the crossing still gets the planned speed.
      tube_radius: radius of the tube around the release line where the flow follows the line
        (m; the authors' normal range).
      tube_slope: slope of the tube's tanh switch (1/m).
      lookahead: convergence length onto the release line (m): in the tube the offset decays
        as ``exp(-travel / lookahead)``.
      pass_radius: beyond the release point only states this close to the line (those that
        passed through it) keep following the line; others go back to ``x_B`` (m).
      pass_slope: slope of that switch (1/m); steep enough that the line flow is untouched on
        the line (tanh(10) = 1 - 4e-9).
      ahead_slope: slope of the tanh switch at the release plane (1/m; the authors' proximity
        slope).
      stop_range: ``stop_activation`` is 1/2 at this distance from ``x_E`` (m; the authors'
        tangential range).
      stop_slope: slope of ``stop_activation`` (1/m).
    """

    abs_position_gain: float = 1.5
    abs_orientation_gain: float = 1.0
    rel_position_gain: float = 2.0
    rel_orientation_gain: float = 1.0
    v_max: float = 1.15
    w_max: float = 4.0
    orientation_sync: float = 3.0
    orientation_gain_max: float = 50.0
    reach_speed: float = 0.85
    contact_speed: float = 0.45
    approach_distance: float = 0.05
    align_tol: float = 0.02
    align_slope: float = 200.0
    contact_tol: float = 0.005
    toss_gain: float = 4.0
    toss_orientation_gain: float = 4.0
    toss_min_speed: float = 0.05
    rho: float = 0.12
    toss_backoff: float = 0.4
    toss_stop: float = 0.2
    toss_hold: float = 0.05
    tube_radius: float = 0.05
    tube_slope: float = 300.0
    lookahead: float = 0.04
    pass_radius: float = 0.01
    pass_slope: float = 1000.0
    ahead_slope: float = 300.0
    stop_range: float = 0.02
    stop_slope: float = 150.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"DSConfig.{f.name}: expected a finite number, got {value!r}")
            if f.name == "orientation_sync":
                if value < 0:
                    raise ValueError(f"DSConfig.{f.name}: must be >= 0, got {value}")
            elif value <= 0:
                raise ValueError(f"DSConfig.{f.name}: must be > 0, got {value}")
        if self.contact_speed > self.reach_speed:
            raise ValueError("DSConfig.contact_speed: must not exceed reach_speed")
        if self.toss_hold >= self.toss_stop:
            raise ValueError("DSConfig.toss_hold: must be smaller than toss_stop")
        if self.pass_radius >= self.tube_radius:
            raise ValueError("DSConfig.pass_radius: must be smaller than tube_radius")


def _sync_gain(cfg, speed, distance):
    """Orientation gain that keeps pace with the position: ``sync * speed / distance``."""
    g = cfg.orientation_sync * speed / jnp.maximum(distance, cfg.contact_tol)
    return jnp.minimum(g, cfg.orientation_gain_max)
