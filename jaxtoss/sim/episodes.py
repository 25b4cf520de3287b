"""Episodes: what a simulated toss gives (``Episodes``), its status, and its statistics.

A simulator (``simulate``, kinematic or physics) returns one ``Episodes``: a NamedTuple of
arrays whose leading dimension is the episode, the same for every backend. Quantities that
do not exist in an episode (nothing was released, the box never landed, the robot never came
back) are ``inf``, never NaN (``docs/conventions.md``); ``in_tray`` is then False.

Statuses (``EpisodeStatus``, codes 601-699, registered with ``jaxtoss.status``): ``OK`` (the
box landed in the tray), ``MISSED_TRAY`` (it landed outside), ``NO_PLAN``, ``RETREATED``,
``TIMEOUT``, ``INVALID_INPUT``, ``SIM_DIVERGED``. An episode has one status; where several
apply, the first of ``STATUS_PRECEDENCE`` is given (a bad input or a diverged simulation
says nothing of the rest, and an episode that never threw did not miss).

The tray test (``in_tray``) works in the tray frame of ``jaxtoss.sim.scenario`` (x across the
belt, y along it), on the landing point of the box's centre relative to the tray's centre:
by default only the centre must be over the tray (``|e_x| <= W / 2`` and ``|e_y| <= L / 2``,
the paper's error measure); with ``box_size`` the box's footprint must lie inside too
(``|e_x| + b_x / 2 <= W / 2``, ...), the box's axes taken along the tray's (a box released
with the identity orientation over the default belt). The paper's 0.26 m box in the 0.30 m
width leaves 2 cm each side for the footprint test.

``summarize`` gives the numbers of the paper's Sec. 7 (Fig. 18, 22; the constant-speed
accuracy "within a radius of 0.05 m ... 77%", the perturbed "within 0.10 m ... 90%"):
landing-error statistics, fractions within radii and in the tray with Wilson score
intervals, the status counts and the release accuracy (actual release state against the
plan), in numpy; Student-t intervals for means (the t quantile computed here: numpy only).
"""

from __future__ import annotations

import enum
import math
import statistics
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss import status as _status

__all__ = [
    "PHYSICS_FIELDS",
    "STATUS_PRECEDENCE",
    "EpisodeStatus",
    "Episodes",
    "ReleaseAccuracy",
    "Trace",
    "as_columns",
    "concatenate_episodes",
    "in_tray",
    "release_accuracy",
    "summarize",
    "t_interval",
    "wilson_interval",
]


@_status.register({
    "MISSED_TRAY": "episode: the box landed outside the tray",
    "NO_PLAN": "episode: the planner found no feasible toss onto the tray's path; nothing was "
               "thrown",
    "RETREATED": "episode: the target reversed for good; the robot went back to standby and "
                 "threw nothing",
    "TIMEOUT": "episode: the episode's duration ran out before the box landed",
    "INVALID_INPUT": "episode: invalid input (a non-finite or out-of-range scenario value, "
                     "robot state or plan); the robot stayed in standby",
    "SIM_DIVERGED": "episode: the simulation diverged (non-finite state, simulator warning or "
                    "penetration beyond the bound); the episode was stopped",
})
class EpisodeStatus(enum.IntEnum):
    """How an episode ended (``Episodes.status``, codes 601-699)."""

    OK = 0  # the box landed in the tray
    MISSED_TRAY = 601  # landed, outside the tray
    NO_PLAN = 602  # the planner found no toss; nothing thrown
    RETREATED = 603  # the target reversed for good: back to standby, nothing thrown
    TIMEOUT = 604  # the episode ended before the box landed
    INVALID_INPUT = 605  # bad input: the robot stayed in standby
    SIM_DIVERGED = 606  # the simulation blew up (physics backends)


#: Which status an episode gets when several apply: the first of these.
STATUS_PRECEDENCE = (EpisodeStatus.INVALID_INPUT, EpisodeStatus.SIM_DIVERGED,
                     EpisodeStatus.NO_PLAN, EpisodeStatus.RETREATED, EpisodeStatus.TIMEOUT,
                     EpisodeStatus.MISSED_TRAY, EpisodeStatus.OK)


class Trace(NamedTuple):
    """Time series of a few episodes, for figures (K traced episodes, T samples each).

    Attributes:
      episode: (K,) int32 index of each traced episode in its ``Episodes``.
      time: (K, T) time since the episode's start (s).
      q: (K, T, 14) joint positions, left arm first (rad).
      dq: (K, T, 14) joint velocities (rad/s).
      object_position: (K, T, 3) the box's centre (m, world frame).
      object_velocity: (K, T, 3) its velocity (m/s).
      target_position: (K, T, 3) the tray's true surface centre (m).
      target_velocity: (K, T, 3) its true velocity (m/s).
      target_estimate: (K, T, 3) the estimator's tray position (m).
      beta: (K, T) the velocity modulation (Eq. 38-39).
      alpha: (K, T) the attractor adaptation (Eq. 40-41).
      phase: (K, T) int32 the controller's phase.

    The end-effector paths (Fig. 17) and speeds (Fig. 20-21) follow from ``q`` and ``dq``
    through the robot's kinematics (``jaxtoss.robot``).
    """

    episode: jax.Array
    time: jax.Array
    q: jax.Array
    dq: jax.Array
    object_position: jax.Array
    object_velocity: jax.Array
    target_position: jax.Array
    target_velocity: jax.Array
    target_estimate: jax.Array
    beta: jax.Array
    alpha: jax.Array
    phase: jax.Array


class Episodes(NamedTuple):
    """The outcome of E simulated episodes (leading dimension E; ``inf``: does not exist).

    Attributes:
      status: (E,) int32 ``EpisodeStatus`` (0 = OK).
      landing_position: (E, 3) the box's centre when it first reaches the landing plane (the
        tray surface plus half the box's height; ``Scenario.landing_height``) (m).
      tray_position_at_landing: (E, 3) the tray's surface centre at that moment (m).
      landing_error: (E, 2) landing point minus tray centre in the tray frame: x across the
        belt, y along it (m; ``scenario.tray_plane_coordinates``).
      in_tray: (E,) bool, the landing point is inside the tray (``in_tray``).
      release_position: (E, 3) the box's centre at the release, actual (m).
      release_velocity: (E, 3) its velocity at the release, actual (m/s).
      planned_release_position: (E, 3) the release position of the plan in force at the
        release (m).
      planned_release_velocity: (E, 3) its release velocity (m/s).
      release_time: (E,) time of the release since the episode's start (s).
      landing_time: (E,) time of the landing (s).
      cycle_time: (E,) from the robot leaving standby to its return there (s).
      trace: None, or a ``Trace`` of a few episodes.
      replans: (E,) int32 the re-plans the agent adopted (every backend fills it; None only
        in ``Episodes`` made by hand).

    Physics outcomes (``backend="mujoco"`` / ``"mjx"``; None on the kinematic backend, which
    has no contact, no torque and no rest):
      rests_in_tray: (E,) bool, the box at rest inside the tray at the episode's end: its
        centre over the tray, lying on the tray's floor (not on a rim), slow relative to the
        tray (``PhysicsConfig``): the task's real success.
      impact_speed: (E,) the box's speed relative to the tray just before the landing (m/s).
      landing_gap: (E, 3) the simulated landing point minus the planner's flight model's
        (Eq. 8, ``jaxtoss.flight.projectile.landing``) from the same actual release state (m).
      energy: (E,) Eq. 42: the sum over the 14 joints of the integral of |dq_i| |tau_i| over
        the cycle (standby to standby; J).
      sim_time: (E,) the simulated time of the episode, to its end (s; for the simulators'
        step rates).
      grasp_slip: (E,) how far the box moved in the left pad's frame between the grasp and
        the release (m): the weld's compliance, or the contact grasp's slip
        (``PhysicsConfig.grasp``); inf without a release.
    """

    status: jax.Array
    landing_position: jax.Array
    tray_position_at_landing: jax.Array
    landing_error: jax.Array
    in_tray: jax.Array
    release_position: jax.Array
    release_velocity: jax.Array
    planned_release_position: jax.Array
    planned_release_velocity: jax.Array
    release_time: jax.Array
    landing_time: jax.Array
    cycle_time: jax.Array
    trace: Trace | None = None
    rests_in_tray: jax.Array | None = None
    impact_speed: jax.Array | None = None
    landing_gap: jax.Array | None = None
    energy: jax.Array | None = None
    sim_time: jax.Array | None = None
    grasp_slip: jax.Array | None = None
    replans: jax.Array | None = None


#: The fields only the physics backends fill (None on the kinematic one).
PHYSICS_FIELDS = ("rests_in_tray", "impact_speed", "landing_gap", "energy", "sim_time",
                  "grasp_slip")


def in_tray(landing_error, tray_size, box_size=None) -> jax.Array:
    """Whether a landing point lies inside the tray (module docstring).

    Elementwise over leading dimensions (plain ``jnp`` broadcasting; jit/vmap-safe).

    Args:
      landing_error: (..., 2) landing point minus the tray's centre in the tray frame (x
        across the belt, y along it) (m).
      tray_size: (2,) the tray's extents along the same axes (m; ``Scenario.tray_size``,
        (0.30, 0.40)).
      box_size: None: only the box's centre must lie over the tray (the default); (2,): the
        box's footprint along the tray's x and y must lie inside it too.

    Returns:
      (...,) bool; False for a non-finite error (a box that never landed). The tray's edge
      counts as inside.
    """
    e = jnp.asarray(landing_error)
    if e.shape[-1:] != (2,):
        raise ValueError(f"landing_error: expected shape (..., 2), got {e.shape}")
    dtype = jnp.result_type(e, float)
    half = 0.5 * jnp.asarray(tray_size, dtype)
    if half.shape != (2,):
        raise ValueError(f"tray_size: expected shape (2,), got {half.shape}")
    if box_size is not None:
        box = jnp.asarray(box_size, dtype)
        if box.shape != (2,):
            raise ValueError(f"box_size: expected shape (2,), got {box.shape}")
        half = half - 0.5 * box
    return jnp.all(jnp.abs(e.astype(dtype)) <= half, axis=-1)


# --------------------------------------------------------------------------------------------
# Statistics (numpy, eager).


def _normal_quantile(p: float) -> float:
    return statistics.NormalDist().inv_cdf(p)


def _check_confidence(confidence) -> float:
    if not (isinstance(confidence, int | float) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence: expected a number in (0, 1), got {confidence!r}")
    return float(confidence)


#: Gauss-Legendre nodes of the t quantile's integral; bisection steps (to below 1e-15 rad).
_T_NODES = 64
_T_BISECTIONS = 60


def _t_two_sided(theta: float, dof: int) -> float:
    """P(|T| <= sqrt(dof) tan(theta)) of Student's t with ``dof`` degrees of freedom.

    With ``t = sqrt(dof) tan(u)`` the density becomes ``K cos^(dof-1)(u)``, ``K =
    Gamma((dof+1)/2) / (sqrt(pi) Gamma(dof/2))``: smooth on [0, pi/2), integrated by
    Gauss-Legendre.
    """
    x, w = np.polynomial.legendre.leggauss(_T_NODES)
    u = 0.5 * theta * (x + 1.0)
    log_k = math.lgamma(0.5 * (dof + 1)) - math.lgamma(0.5 * dof) - 0.5 * math.log(math.pi)
    integrand = np.exp(log_k + (dof - 1) * np.log(np.cos(u)))
    return float(2.0 * 0.5 * theta * np.dot(w, integrand))


def _t_quantile(p: float, dof: int) -> float:
    """The p-quantile (p in [0.5, 1)) of Student's t with ``dof >= 1`` degrees of freedom."""
    target = 2.0 * p - 1.0
    lo, hi = 0.0, 0.5 * math.pi
    for _ in range(_T_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if _t_two_sided(mid, dof) < target:
            lo = mid
        else:
            hi = mid
    return math.sqrt(dof) * math.tan(0.5 * (lo + hi))


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial fraction ``successes / n``.

    ``(p + z^2 / 2n -+ z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n)``, ``p =
    successes / n``, ``z`` the normal quantile of ``(1 + confidence) / 2``: unlike the normal
    approximation it stays in [0, 1] and is not empty at 0 or n successes.

    Raises:
      ValueError: ``n < 1`` or ``successes`` outside ``[0, n]``.
    """
    confidence = _check_confidence(confidence)
    if n < 1:
        raise ValueError(f"n: expected at least one trial, got {n!r}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes: expected 0..{n}, got {successes!r}")
    z = _normal_quantile(0.5 * (1.0 + confidence))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denom
    # The bounds at 0 and n successes are 0 and 1 exactly (not their rounding).
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def t_interval(values, confidence: float = 0.95) -> tuple[float, float]:
    """Student-t confidence interval of the mean of ``values`` (1-D, finite):
    ``mean -+ t_{(1+c)/2, n-1} s / sqrt(n)`` with the sample standard deviation ``s``;
    ``(-inf, inf)`` for a single value.

    Raises:
      ValueError: no values, or a non-finite one.
    """
    confidence = _check_confidence(confidence)
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        raise ValueError("values: expected at least one value")
    if not np.all(np.isfinite(x)):
        raise ValueError("values: non-finite value(s)")
    if x.size == 1:
        return -math.inf, math.inf
    mean = float(np.mean(x))
    half = _t_quantile(0.5 * (1.0 + confidence), x.size - 1) * float(np.std(x, ddof=1)) \
        / math.sqrt(x.size)
    return mean - half, mean + half


class ReleaseAccuracy(NamedTuple):
    """The actual release state against the plan, per episode ((E,) numpy arrays).

    Attributes:
      position_error: |x_r - x_r*| (m); ``inf`` where either position is missing.
      speed_error_percent: 100 (|v_r| - |v_r*|) / |v_r*| (signed, %); ``inf`` where either
        velocity is missing or the planned speed is 0.
      direction_error_deg: the angle between v_r and v_r* (degrees); ``inf`` likewise.
    """

    position_error: np.ndarray
    speed_error_percent: np.ndarray
    direction_error_deg: np.ndarray


def release_accuracy(episodes: Episodes) -> ReleaseAccuracy:
    """The release accuracy of each episode (``ReleaseAccuracy``; numpy, eager)."""
    x, v, xp, vp = (np.asarray(a, dtype=float) for a in (
        episodes.release_position, episodes.release_velocity,
        episodes.planned_release_position, episodes.planned_release_velocity))
    has_x = np.all(np.isfinite(x) & np.isfinite(xp), axis=-1)
    has_v = np.all(np.isfinite(v) & np.isfinite(vp), axis=-1)
    x, xp = (np.where(has_x[..., None], a, 0.0) for a in (x, xp))
    v, vp = (np.where(has_v[..., None], a, 0.0) for a in (v, vp))
    speed_p = np.linalg.norm(vp, axis=-1)
    has_v &= speed_p > 0
    speed_p = np.where(has_v, speed_p, 1.0)
    pos = np.linalg.norm(x - xp, axis=-1)
    speed = 100.0 * (np.linalg.norm(v, axis=-1) - speed_p) / speed_p
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(v, vp), axis=-1),
                                  np.sum(v * vp, axis=-1)))
    return ReleaseAccuracy(np.where(has_x, pos, np.inf), np.where(has_v, speed, np.inf),
                           np.where(has_v, angle, np.inf))


def _distribution(values, confidence) -> dict:
    """n, mean (and its t interval), std, median, p90, max of finite 1-D values."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return {"n": 0, "mean": None, "mean_ci": None, "std": None, "median": None,
                "p90": None, "max": None}
    return {
        "n": int(x.size),
        "mean": float(np.mean(x)),
        "mean_ci": t_interval(x, confidence),
        "std": float(np.std(x, ddof=1)) if x.size > 1 else 0.0,
        "median": float(np.median(x)),
        "p90": float(np.percentile(x, 90)),
        "max": float(np.max(x)),
    }


def _fraction(successes: int, n: int, confidence) -> dict:
    return {"count": int(successes), "fraction": successes / n,
            "ci": wilson_interval(int(successes), n, confidence)}


def _status_name(code: int) -> str:
    try:
        return _status.status_name(code)
    except ValueError:
        return f"code {code}"


def summarize(episodes: Episodes, *, radii: Sequence[float] = (0.05, 0.10),
              confidence: float = 0.95) -> dict:
    """The statistics of Sec. 7 of a set of episodes (numpy, eager; JSON-friendly).

    Fractions (within a radius, in the tray) count every episode in the denominator: an
    episode that never landed is a failure. Error statistics are over the landed episodes
    (finite ``landing_error``); release statistics over the episodes with both an actual and a
    planned release.

    Args:
      episodes: ``Episodes`` (or several joined by ``concatenate_episodes``).
      radii: landing-error radii (m) of the "within" fractions (the paper's 0.05 and 0.10).
      confidence: level of every interval.

    Returns:
      dict with ``count``; ``status_counts`` (name -> count: every ``EpisodeStatus`` member,
      and any other code seen); ``landed``; ``landing_error`` (distribution of the error norm:
      ``n``, ``mean``, ``mean_ci`` (Student t), ``std``, ``median``, ``p90``, ``max``);
      ``landing_error_x``, ``landing_error_y`` (the same of the signed components, across
      and along the belt); ``within`` (radius -> ``count``, ``fraction``, ``ci`` (Wilson),
      an error norm ``<=`` the radius); ``in_tray`` (the same of ``episodes.in_tray``);
      ``cycle_time`` (distribution over the episodes that went back to standby);
      ``release`` (None when no episode has both an actual and a planned release position,
      else ``n`` and the distributions of ``position_error`` (m), ``speed_error_percent``
      and ``direction_error_deg``, all as absolute values, each over the episodes where it
      exists (``ReleaseAccuracy``)); with the physics fields (else None):
      ``rests_in_tray`` (``count``, ``fraction``, ``ci``), ``impact_speed``, ``landing_gap``
      (distribution of its norm), ``energy``, ``sim_time`` and ``grasp_slip``
      (distributions over the episodes where they are finite); ``replans`` (distribution
      of the re-plans adopted per episode; None without the field); ``confidence``.

    Raises:
      ValueError: no episodes, bad shapes, or a confidence outside (0, 1).
    """
    confidence = _check_confidence(confidence)
    status = np.asarray(episodes.status).astype(np.int64).ravel()
    n = status.size
    if n == 0:
        raise ValueError("episodes: no episodes to summarize")
    err = np.asarray(episodes.landing_error, dtype=float)
    if err.shape != (n, 2):
        raise ValueError(f"episodes.landing_error: expected shape ({n}, 2), got {err.shape}")
    tray = np.asarray(episodes.in_tray).astype(bool).ravel()
    if tray.shape != (n,):
        raise ValueError(f"episodes.in_tray: expected shape ({n},), got {tray.shape}")
    for r in radii:
        if not (isinstance(r, int | float) and r > 0 and math.isfinite(r)):
            raise ValueError(f"radii: expected positive finite radii, got {radii!r}")

    counts = {m.name: 0 for m in EpisodeStatus}
    for code, k in zip(*np.unique(status, return_counts=True), strict=True):
        name = _status_name(int(code))
        counts[name] = counts.get(name, 0) + int(k)

    landed = np.all(np.isfinite(err), axis=-1)
    norm = np.linalg.norm(np.where(landed[:, None], err, 0.0), axis=-1)
    norm = np.where(landed, norm, np.inf)

    cycle = np.asarray(episodes.cycle_time, dtype=float).ravel()
    acc = release_accuracy(episodes)
    released = np.isfinite(acc.position_error)
    velocity = np.isfinite(acc.speed_error_percent)
    release = None
    if released.any():
        release = {
            "n": int(released.sum()),
            "position_error": _distribution(acc.position_error[released], confidence),
            "speed_error_percent": _distribution(np.abs(acc.speed_error_percent[velocity]),
                                                 confidence),
            "direction_error_deg": _distribution(acc.direction_error_deg[velocity],
                                                 confidence),
        }
    physics = {name: None for name in PHYSICS_FIELDS}
    if episodes.rests_in_tray is not None:
        rests = np.asarray(episodes.rests_in_tray).astype(bool).ravel()
        physics["rests_in_tray"] = _fraction(int(rests.sum()), n, confidence)
        gap = np.asarray(episodes.landing_gap, dtype=float).reshape(n, 3)
        gap_ok = np.all(np.isfinite(gap), axis=-1)
        physics["landing_gap"] = _distribution(np.linalg.norm(gap[gap_ok], axis=-1),
                                               confidence)
        for name in ("impact_speed", "energy", "sim_time", "grasp_slip"):
            if getattr(episodes, name) is None:
                continue
            x = np.asarray(getattr(episodes, name), dtype=float).ravel()
            physics[name] = _distribution(x[np.isfinite(x)], confidence)
    replans = None
    if episodes.replans is not None:
        replans = _distribution(np.asarray(episodes.replans, dtype=float).ravel(), confidence)
    return {
        **physics,
        "replans": replans,
        "count": n,
        "status_counts": counts,
        "landed": int(landed.sum()),
        "landing_error": _distribution(norm[landed], confidence),
        "landing_error_x": _distribution(err[landed, 0], confidence),
        "landing_error_y": _distribution(err[landed, 1], confidence),
        "within": {float(r): _fraction(int(np.sum(norm <= r)), n, confidence) for r in radii},
        "in_tray": _fraction(int(tray.sum()), n, confidence),
        "cycle_time": _distribution(cycle[np.isfinite(cycle)], confidence),
        "release": release,
        "confidence": confidence,
    }


# --------------------------------------------------------------------------------------------
# Joining and tabulating.


def concatenate_episodes(parts: Sequence[Episodes]) -> Episodes:
    """Join the ``Episodes`` of several calls into one (along the episode axis).

    The traces are joined too, their ``episode`` indices shifted to the joined numbering; a
    part without a trace adds none (the result's trace is None when no part has one).

    Raises:
      ValueError: no parts, or parts whose fields (or traces) do not join.
    """
    parts = list(parts)
    if not parts:
        raise ValueError("parts: expected at least one Episodes")
    for i, p in enumerate(parts):
        if not isinstance(p, Episodes):
            raise ValueError(f"parts[{i}]: expected Episodes, got {type(p).__name__}")
    fields = {}
    for name in Episodes._fields:
        if name == "trace":
            continue
        present = [getattr(p, name) is not None for p in parts]
        if (name in PHYSICS_FIELDS or name == "replans") and not any(present):
            fields[name] = None
            continue
        if not all(present):
            raise ValueError(f"{name}: present in some parts only")
        try:
            fields[name] = jnp.concatenate([jnp.asarray(getattr(p, name)) for p in parts])
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}: the parts do not join ({e})") from None
    traces, offset = [], 0
    for p in parts:
        if p.trace is not None:
            traces.append(p.trace._replace(episode=jnp.asarray(p.trace.episode) + offset))
        offset += int(jnp.shape(p.status)[0])
    trace = None
    if traces:
        try:
            trace = Trace(*(jnp.concatenate([jnp.asarray(t[i]) for t in traces])
                            for i in range(len(Trace._fields))))
        except (TypeError, ValueError) as e:
            raise ValueError(f"trace: the parts' traces do not join ({e})") from None
    return Episodes(**fields, trace=trace)


def as_columns(episodes: Episodes) -> dict[str, np.ndarray]:
    """One numpy column per scalar of an episode, for a table (one row per episode).

    ``status`` (int) and ``status_name``; each (E, 3) field as ``<name>_x``, ``_y``, ``_z``
    (world frame), ``landing_error_x`` / ``_y`` (tray frame) and ``landing_error_norm``; the
    (E,) fields as they are. The trace is left out.
    """
    out = {}
    status = np.asarray(episodes.status).astype(np.int64)
    out["status"] = status
    out["status_name"] = np.asarray([_status_name(int(c)) for c in status], dtype=object)
    for name in Episodes._fields:
        if name in ("status", "trace") or getattr(episodes, name) is None:
            continue
        a = np.asarray(getattr(episodes, name))
        if a.ndim == 2:
            for i in range(a.shape[1]):
                out[f"{name}_{'xyz'[i]}"] = a[:, i]
        else:
            out[name] = a
    err = np.asarray(episodes.landing_error, dtype=float)
    finite = np.all(np.isfinite(err), axis=-1)
    out["landing_error_norm"] = np.where(
        finite, np.linalg.norm(np.where(finite[:, None], err, 0.0), axis=-1), np.inf)
    return out
