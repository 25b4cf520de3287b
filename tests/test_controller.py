"""The dual-arm toss controller (``jaxtoss.motion.controller``): its stroke, IK and single ticks.

One plan for a tray at (0.75, 0.6, 0.25) moving (0, -0.3, 0) m/s (``plan_toss``), executed as
a ``MotionPlan``; single ticks of the jitted ``controller_step`` (the closed-loop episodes are
``tests/test_simulate.py``). References, independent of the code under test:

* the stroke against the arm's limits (``Arm.q_min``, ``q_max``, ``dq_max``, ``ddq_max``), the
  explicit integration ``q_{k+1} = q_k + dt dq_k`` and the grasp error along it;
* the transport's predicted duration against a ``solve_ivp`` integration of the saturated
  linear DS;
* the state-to-go threshold (Eq. 36) against the robot's predicted time written out from the
  controller's docstrings (reach at the contact speed, transport, stroke);
* the IK's QP (``jaxtoss.motion.ik``, data in its docstring) against a float64 solve of the
  same problem: scipy's bounded least squares when free, Clarabel with the grasp equality.

Tolerances are float32's and stated where used.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.integrate import solve_ivp
from scipy.optimize import lsq_linear

import jaxtoss
from jaxtoss.flight.objects import TossObject
from jaxtoss.motion import controller as C
from jaxtoss.motion import ik as IK
from jaxtoss.motion.estimation import EstimatorStatus, TargetEstimate
from jaxtoss.motion.stroke import STROKE_ACCELERATION_FRACTION
from jaxtoss.planning.planner import PlannerConfig, PlanStatus
from jaxtoss.planning.release import _default_robot
from jaxtoss.robot import dual_tool_kinematics
from jaxtoss.robot.closure import grasp_error, relative_jacobian

Phase, Status = C.Phase, C.ControllerStatus
CFG = C.ControllerConfig()
DT = CFG.dt
TRAY = np.array([0.75, 0.6, 0.25])
TRAY_V = np.array([0.0, -0.3, 0.0])
SPEED = 0.3

_step = jax.jit(C.controller_step, static_argnames=("cfg",))
_motion_plan = jax.jit(C.motion_plan, static_argnames=("cfg",))


class Cell(NamedTuple):
    robot: object
    setup: C.ControllerSetup
    plan: object  # TossPlan, OK
    mp: C.MotionPlan
    bad_plan: object  # TossPlan, not OK
    bad_mp: C.MotionPlan
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray


@pytest.fixture(scope="module")
def cell() -> Cell:
    robot = _default_robot()
    setup = C.controller_setup(robot, TossObject.paper_box().size, PlannerConfig().pick_position)
    plan = jaxtoss.plan_toss(TRAY, TRAY_V)
    assert int(plan.status) == PlanStatus.OK, jaxtoss.status_message(plan.status)
    # Far outside the workspace: the tray passes 5 m in front of the robot.
    bad_plan = jaxtoss.plan_toss(np.array([5.0, 0.6, 0.25]), TRAY_V)
    assert int(bad_plan.status) != PlanStatus.OK
    limits = [np.concatenate([np.asarray(getattr(a, n), float) for a in robot.arms])
              for n in ("q_min", "q_max", "dq_max", "ddq_max")]
    return Cell(robot, setup, plan, _motion_plan(robot, plan, setup), bad_plan,
                _motion_plan(robot, bad_plan, setup), *limits)


def _estimate(position, velocity=TRAY_V, status=EstimatorStatus.OK, speed=None):
    v = jnp.asarray(velocity, jnp.float32)
    avg = jnp.linalg.norm(v) if speed is None else jnp.float32(speed)
    return TargetEstimate(jnp.asarray(position, jnp.float32), v, avg,
                          1e-6 * jnp.eye(6, dtype=jnp.float32), jnp.int32(status))


def _target_due_in(cell: Cell, due):
    """Where the tray is when the release is due in ``due`` s (the tray at 0.3 m/s along the
    plan's direction; the flight comes after the release)."""
    mp = cell.mp
    to_go = (due + float(mp.flight_time)) * SPEED
    return np.asarray(mp.intercept, float) - to_go * np.asarray(mp.direction, float)


def _tick(cell: Cell, state, q, estimate, mp=None, time=0.0):
    mp = cell.mp if mp is None else mp
    return _step(state, jnp.asarray(q, jnp.float32), jnp.zeros(14, jnp.float32), estimate, mp,
                 jnp.float32(time), cell.robot, cell.setup)


def _standby(cell: Cell, mp=None):
    return C.init_controller(cell.mp if mp is None else mp, cell.setup.q_standby)


def _assert_no_nan(tree, what):
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.floating):
            assert not np.any(np.isnan(a)), f"{what}{jax.tree_util.keystr(path)} has NaN"


def _assert_zero_command(cmd):
    dq = np.asarray(cmd.dq)
    assert np.all(np.isfinite(dq)) and np.all(dq == 0.0), dq
    assert not bool(cmd.release)


def _robot_time(cell: Cell):
    """The robot's predicted time from standby to the release (the module docstring's Eq. 36
    terms): the reach DS at the contact speed over the distance from the pads' midpoint to the
    box plus the approach distance, then the transport and the stroke."""
    pads = np.asarray(dual_tool_kinematics(cell.robot, cell.setup.q_standby).position, float)
    mid = 0.5 * (pads[0] + pads[1])
    t_reach = ((np.linalg.norm(mid - np.asarray(cell.setup.box_position, float))
                + CFG.ds.approach_distance) / CFG.ds.contact_speed)
    return t_reach + float(cell.mp.transport_time) + float(cell.mp.stroke.duration)


# --------------------------------------------------------------------------------------------
# The motion plan: stroke and transport.


def test_stroke_ends_exactly_in_the_release_state(cell):
    s, r = cell.mp.stroke, cell.plan.release
    assert bool(cell.mp.ok) and bool(s.ok)
    n = int(s.length)
    assert 2 < n <= s.q.shape[0]
    # Bit-exact: the stroke is integrated backwards from the release state.
    np.testing.assert_array_equal(np.asarray(s.q[n - 1]), np.asarray(r.q))
    np.testing.assert_array_equal(np.asarray(s.dq[n - 1]), np.asarray(r.dq))
    # Padded with the release state; at rest at the start; duration = (length - 1) ticks.
    np.testing.assert_array_equal(np.asarray(s.q[n:]), np.broadcast_to(r.q, s.q[n:].shape))
    np.testing.assert_array_equal(np.asarray(s.dq[n:]), np.broadcast_to(r.dq, s.dq[n:].shape))
    assert float(np.abs(np.asarray(s.dq[0])).max()) == 0.0
    assert float(s.duration) == pytest.approx((n - 1) * DT, abs=1e-6)
    # Played forwards by explicit integration, q_{k+1} = q_k + dt dq_k (float32: 1e-5 rad).
    q, dq = np.asarray(s.q, float)[:n], np.asarray(s.dq, float)[:n]
    np.testing.assert_allclose(q[:-1] + DT * dq[:-1], q[1:], atol=1e-5)
    # The box's start is the pads' midpoint at the first configuration (float32: 1e-6 m).
    pads = np.asarray(dual_tool_kinematics(cell.robot, s.q[0]).position, float)
    np.testing.assert_allclose(np.asarray(s.start_position), pads.mean(axis=0), atol=1e-6)
    # The planned release state is the plan's.
    np.testing.assert_array_equal(np.asarray(cell.mp.q_release), np.asarray(r.q))
    np.testing.assert_array_equal(np.asarray(cell.mp.release_velocity), np.asarray(r.velocity))


def test_stroke_within_the_arm_limits_and_holding_the_box(cell):
    s = cell.mp.stroke
    n = int(s.length)
    q, dq = np.asarray(s.q, float)[:n], np.asarray(s.dq, float)[:n]
    assert np.all(q >= cell.q_min) and np.all(q <= cell.q_max)
    # The release joint velocities sit at their limits (float32 rounding: 1e-5 relative).
    assert np.all(np.abs(dq) <= cell.v_max * (1 + 1e-5))
    assert np.max(np.abs(dq[-1]) / cell.v_max) > 0.9
    # Accelerations of the commands (from rest before the first tick): within the limits,
    # and within the stroke's documented fraction of them (plus 1 % for the projection).
    acc = np.diff(np.concatenate([np.zeros((1, 14)), dq]), axis=0) / DT
    ratio = np.max(np.abs(acc) / cell.a_max)
    assert ratio <= 1.0
    assert ratio <= 1.01 * STROKE_ACCELERATION_FRACTION
    assert ratio >= 0.5 * STROKE_ACCELERATION_FRACTION  # it brakes at the limits, not slower

    # The grasp holds along the whole stroke (float32: measured 1.3e-6; 1e-4 asked).
    def err(qk):
        t = dual_tool_kinematics(cell.robot, qk)
        return grasp_error(t.rotation, t.position, cell.setup.box_width)

    e = np.asarray(jax.jit(jax.vmap(err))(s.q[:n]), float)
    assert np.max(np.linalg.norm(e, axis=-1)) < 1e-4


def test_transport_time_is_the_saturated_linear_ds_time(cell):
    """``transport_time``: the box from the pallet to the stroke's start under ``xdot =
    min(k d, v_max)`` towards it, until within ``arrive_tol`` (integrated by solve_ivp)."""
    d0 = float(np.linalg.norm(np.asarray(cell.mp.stroke.start_position, float)
                              - np.asarray(cell.setup.box_position, float)))
    assert d0 > 10 * CFG.arrive_tol

    def arrived(_, d):
        return d[0] - CFG.arrive_tol

    arrived.terminal, arrived.direction = True, -1
    sol = solve_ivp(lambda _, d: [-min(CFG.transport_gain * d[0], CFG.transport_speed)],
                    (0.0, 30.0), [d0], events=arrived, rtol=1e-10, atol=1e-12, max_step=1e-3)
    # float32 of a 1 s duration: 1e-4 s.
    assert float(cell.mp.transport_time) == pytest.approx(float(sol.t_events[0][0]), abs=1e-4)


# --------------------------------------------------------------------------------------------
# Standby: when the robot goes.


def test_release_due_is_the_targets_time_to_the_intercept_minus_the_flight(cell):
    x = np.asarray(cell.mp.intercept, float) + np.array([0.0, 3.0, 0.0])  # 3 m upstream
    state, cmd = _tick(cell, _standby(cell), cell.setup.q_standby, _estimate(x))
    # Hand: 3 m at 0.3 m/s, less the planned flight (float32: 1e-5 s).
    due = 3.0 / SPEED - float(cell.plan.flight_time)
    assert float(cmd.release_due) == pytest.approx(due, abs=1e-5)
    assert int(cmd.phase) == Phase.STANDBY == int(state.phase)
    assert int(cmd.status) == Status.OK
    _assert_zero_command(cmd)
    assert float(cmd.alpha) == pytest.approx(1.0, abs=1e-6)  # approaching: alpha = 1


@pytest.mark.parametrize("offset, phase", [(0.03, Phase.STANDBY), (-0.03, Phase.REACH)],
                         ids=["before", "after"])
def test_goes_at_the_state_to_go(cell, offset, phase):
    """The robot leaves standby once the release is due within its predicted time plus the
    start margin (Eq. 36), not earlier."""
    due = _robot_time(cell) + CFG.start_margin + offset
    state, cmd = _tick(cell, _standby(cell), cell.setup.q_standby,
                       _estimate(_target_due_in(cell, due)))
    assert float(cmd.release_due) == pytest.approx(due, abs=1e-4)
    assert int(cmd.phase) == phase == int(state.phase)
    assert int(cmd.status) == Status.OK
    dq = np.asarray(cmd.dq, float)
    assert np.all(np.isfinite(dq))
    if phase == Phase.STANDBY:
        _assert_zero_command(cmd)
    else:
        # The first tick of the reach: moving, from rest within the acceleration limits
        # (float32: 1e-6 rad/s).
        assert np.max(np.abs(dq)) > 0.01
        assert np.all(np.abs(dq) <= cell.a_max * DT + 1e-6)
        assert not bool(cmd.grasped)


def test_goes_at_the_plans_own_state_to_go(cell):
    st = cell.plan.state_to_go
    assert int(st.status) == 0
    state, cmd = _tick(cell, _standby(cell), cell.setup.q_standby, _estimate(st.position))
    assert int(cmd.phase) == Phase.REACH
    # Upstream of it by far more than the margin: still waiting.
    far = np.asarray(st.position, float) - 2.0 * np.asarray(cell.mp.direction, float)
    _, cmd = _tick(cell, _standby(cell), cell.setup.q_standby, _estimate(far))
    assert int(cmd.phase) == Phase.STANDBY


def test_does_not_go_for_a_target_past_the_release_or_receding(cell):
    # The release was due 0.1 s ago.
    _, cmd = _tick(cell, _standby(cell), cell.setup.q_standby,
                   _estimate(_target_due_in(cell, -0.1)))
    assert int(cmd.phase) == Phase.STANDBY
    _assert_zero_command(cmd)
    # At the state-to-go but moving away from the intercept.
    x = _target_due_in(cell, _robot_time(cell))
    _, cmd = _tick(cell, _standby(cell), cell.setup.q_standby, _estimate(x, -TRAY_V))
    assert int(cmd.phase) == Phase.STANDBY
    assert float(cmd.release_due) == math.inf  # not approaching: "not reached" is inf
    _assert_zero_command(cmd)


# --------------------------------------------------------------------------------------------
# Bad input: a status and a finite, zero command.


def test_non_finite_joint_state_is_invalid(cell):
    for bad in (np.nan, np.inf):
        q = np.asarray(cell.setup.q_standby).copy()
        q[4] = bad
        state, cmd = _tick(cell, _standby(cell), q, _estimate(_target_due_in(cell, 1.0)))
        assert int(cmd.status) == Status.INVALID_STATE == int(state.status)
        _assert_zero_command(cmd)
        _assert_no_nan(cmd, "Command")
        _assert_no_nan(state, "ControllerState")


def test_joint_state_beyond_the_limits_is_invalid(cell):
    tol = C.ControllerConfig().limit_tol
    for joint, side in ((3, "q_max"), (9, "q_min")):
        q = np.asarray(cell.setup.q_standby).copy()
        sign = 1.0 if side == "q_max" else -1.0
        q[joint] = getattr(cell, side)[joint] + sign * (tol + 0.01)
        state, cmd = _tick(cell, _standby(cell), q, _estimate(_target_due_in(cell, 1.0)))
        assert int(cmd.status) == Status.INVALID_STATE
        _assert_zero_command(cmd)
        _assert_no_nan(cmd, "Command")
        # An overshoot within the tolerance is no fault: the command brings the joint back.
        q[joint] = getattr(cell, side)[joint] + sign * 0.5 * tol
        moving, _ = _tick(cell, _standby(cell), cell.setup.q_standby,
                          _estimate(_target_due_in(cell, _robot_time(cell))))
        state, cmd = _tick(cell, moving, q,
                           _estimate(_target_due_in(cell, _robot_time(cell))), time=DT)
        assert int(cmd.status) != Status.INVALID_STATE
        assert -sign * float(cmd.dq[joint]) > 0


def test_invalid_joint_state_while_moving_gives_zero_command(cell):
    moving, cmd = _tick(cell, _standby(cell), cell.setup.q_standby,
                        _estimate(_target_due_in(cell, _robot_time(cell))))
    assert int(moving.phase) == Phase.REACH and np.max(np.abs(np.asarray(cmd.dq))) > 0
    q = np.asarray(cell.setup.q_standby).copy()
    q[0] = np.nan
    state, cmd = _tick(cell, moving, q, _estimate(_target_due_in(cell, _robot_time(cell))),
                       time=DT)
    assert int(cmd.status) == Status.INVALID_STATE
    _assert_zero_command(cmd)
    _assert_no_nan(cmd, "Command")
    _assert_no_nan(state, "ControllerState")
    # Back to a valid state: the robot moves again.
    _, cmd = _tick(cell, state, cell.setup.q_standby,
                   _estimate(_target_due_in(cell, _robot_time(cell))), time=2 * DT)
    assert int(cmd.phase) == Phase.REACH and np.max(np.abs(np.asarray(cmd.dq))) > 0


@pytest.mark.parametrize("moving", [False, True], ids=["standby", "moving"])
def test_invalid_state_status_clears_with_a_valid_state(cell, moving):
    est = _estimate(_target_due_in(cell, _robot_time(cell) + (0 if moving else 3.0)))
    state = _standby(cell)
    if moving:
        state, _ = _tick(cell, state, cell.setup.q_standby, est)
        assert int(state.phase) == Phase.REACH
    q = np.asarray(cell.setup.q_standby).copy()
    q[0] = np.nan
    state, cmd = _tick(cell, state, q, est, time=DT)
    assert int(cmd.status) == Status.INVALID_STATE
    _, cmd = _tick(cell, state, cell.setup.q_standby, est, time=2 * DT)
    assert int(cmd.status) == Status.OK


def test_stale_estimate_in_standby_is_target_lost(cell):
    x = _target_due_in(cell, _robot_time(cell))  # would go, were the estimate usable
    state, cmd = _tick(cell, _standby(cell), cell.setup.q_standby,
                       _estimate(x, status=EstimatorStatus.STALE))
    assert int(cmd.status) == Status.TARGET_LOST == int(state.status)
    assert int(cmd.phase) == Phase.STANDBY == int(state.phase)
    _assert_zero_command(cmd)
    _assert_no_nan(cmd, "Command")
    assert float(cmd.release_due) == math.inf
    # A usable estimate again: the status clears and the robot goes.
    state, cmd = _tick(cell, state, cell.setup.q_standby, _estimate(x), time=DT)
    assert int(cmd.status) == Status.OK and int(cmd.phase) == Phase.REACH


def test_non_finite_estimate_keeps_standby_with_zero_command(cell):
    x = _target_due_in(cell, _robot_time(cell))
    for est in (_estimate(np.full(3, np.nan)), _estimate(x, np.full(3, np.inf)),
                _estimate(np.full(3, np.nan), np.full(3, np.nan),
                          status=EstimatorStatus.INVALID_INPUT, speed=np.nan)):
        state, cmd = _tick(cell, _standby(cell), cell.setup.q_standby, est)
        assert int(cmd.phase) == Phase.STANDBY == int(state.phase)
        _assert_zero_command(cmd)
        _assert_no_nan(cmd, "Command")
        assert float(cmd.release_due) == math.inf


def test_invalid_estimate_in_standby_is_target_lost(cell):
    est = _estimate(np.full(3, np.nan), np.full(3, np.nan),
                    status=EstimatorStatus.INVALID_INPUT, speed=np.nan)
    _, cmd = _tick(cell, _standby(cell), cell.setup.q_standby, est)
    assert int(cmd.status) == Status.TARGET_LOST


def test_plan_not_ok_is_no_plan(cell):
    assert not bool(cell.bad_mp.ok)
    x = _target_due_in(cell, _robot_time(cell))
    state, cmd = _tick(cell, C.init_controller(cell.bad_mp, cell.setup.q_standby),
                       cell.setup.q_standby, _estimate(x), mp=cell.bad_mp)
    assert int(cmd.status) == Status.NO_PLAN == int(state.status)
    assert int(cmd.phase) == Phase.STANDBY == int(state.phase)
    _assert_zero_command(cmd)
    _assert_no_nan(cmd, "Command")
    assert float(cmd.release_due) == math.inf
    # An OK plan next: the status clears and the robot goes.
    state, cmd = _tick(cell, state, cell.setup.q_standby, _estimate(x), time=DT)
    assert int(cmd.status) == Status.OK and int(cmd.phase) == Phase.REACH


def test_a_failed_stroke_makes_the_plan_not_ok(cell):
    """An OK plan whose release state cannot be reached from rest within the stroke's ticks
    (joint velocities far beyond their limits) is not executable."""
    r = cell.plan.release
    fast = cell.plan._replace(release=r._replace(dq=r.dq * 50.0))
    mp = _motion_plan(cell.robot, fast, cell.setup)
    assert int(mp.status) == PlanStatus.OK and not bool(mp.stroke.ok) and not bool(mp.ok)
    _, cmd = _tick(cell, _standby(cell, mp), cell.setup.q_standby,
                   _estimate(_target_due_in(cell, _robot_time(cell))), mp=mp)
    assert int(cmd.status) == Status.NO_PLAN and int(cmd.phase) == Phase.STANDBY
    _assert_zero_command(cmd)


# --------------------------------------------------------------------------------------------
# The IK (one QP per tick).


def _stack_jacobian(tools):
    j = np.zeros((12, 14))
    j[:6, :7], j[6:, 7:] = np.asarray(tools.jacobian[0]), np.asarray(tools.jacobian[1])
    return j


def _bounds_numpy(cell: Cell, q, dq_prev, dt=DT):
    """The tick's joint-velocity bounds written out from ``ik.joint_bounds``'s docstring."""
    pos_lo, pos_hi = (cell.q_min - q) / dt, (cell.q_max - q) / dt
    lo = np.maximum.reduce([-cell.v_max, pos_lo, dq_prev - cell.a_max * dt])
    hi = np.minimum.reduce([cell.v_max, pos_hi, dq_prev + cell.a_max * dt])
    bad = lo > hi  # contradiction: the position side wins, the acceleration is dropped
    lo = np.where(bad, np.maximum(-cell.v_max, pos_lo), lo)
    hi = np.where(bad, np.minimum(cell.v_max, pos_hi), hi)
    bad = lo > hi  # beyond a limit by more than a tick at full speed
    mid = np.clip(0.5 * (pos_lo + pos_hi), -cell.v_max, cell.v_max)
    return np.where(bad, mid, lo), np.where(bad, mid, hi)


def _ik_reference(cell: Cell, q, dq_prev, twist, q_ref, dq_ref, grasped, cfg=IK.IKConfig()):
    """The QP of ``jaxtoss.motion.ik`` solved in float64 (kinematics at the float32 ``q``):
    ``min |J dq - t|^2_W + w_null |dq - dq_null|^2 + eps |dq|^2`` in the bounds, with
    ``J_rel dq = clip(-k e, -c, c)`` when grasped. Returns (dq, objective function)."""
    tools = dual_tool_kinematics(cell.robot, jnp.asarray(q, jnp.float32))
    j = _stack_jacobian(tools)
    w = np.concatenate([np.ones(3), np.full(3, cfg.w_angular)] * 2)
    dq_null = dq_ref + cfg.null_gain * (q_ref - q)
    a = np.vstack([np.sqrt(w)[:, None] * j, math.sqrt(cfg.w_null) * np.eye(14),
                   math.sqrt(cfg.damping) * np.eye(14)])
    b = np.concatenate([np.sqrt(w) * twist, math.sqrt(cfg.w_null) * dq_null, np.zeros(14)])
    lo, hi = _bounds_numpy(cell, q, dq_prev, cfg.dt)

    def objective(x):
        return float(np.sum((a @ x - b) ** 2))

    if not grasped:
        # Bounded least squares; joints whose bounds pin them (lo = hi: sent back inside at
        # full speed) are substituted out (lsq_linear wants lo < hi).
        fixed = hi <= lo
        x = np.where(fixed, lo, 0.0)
        free = ~fixed
        res = lsq_linear(a[:, free], b - a[:, fixed] @ x[fixed],
                         bounds=(lo[free], hi[free]), method="bvls", tol=1e-14)
        assert res.success
        x[free] = res.x
        return x, objective
    jr = np.asarray(relative_jacobian(tools, cell.setup.box_width), float)
    e = np.asarray(grasp_error(tools.rotation, tools.position, cell.setup.box_width), float)
    rhs = np.clip(-cfg.grasp_gain * e, -cfg.max_correction, cfg.max_correction)
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_feas = st.tol_gap_abs = st.tol_gap_rel = 1e-11
    sol = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(2.0 * a.T @ a)), -2.0 * a.T @ b,
        sp.csc_matrix(np.vstack([jr, -np.eye(14), np.eye(14)])),
        np.concatenate([rhs, -lo, hi]),
        [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(28)], st).solve()
    assert str(sol.status) == "Solved"
    return np.asarray(sol.x), objective


@jax.jit
def _ik_batch(robot, box_width, q, dq_prev, twist, q_ref, dq_ref, grasped):
    def one(q, dq_prev, twist, q_ref, dq_ref):
        tools = dual_tool_kinematics(robot, q)
        return IK.ik_step(robot, tools, q, dq_prev, twist, q_ref, grasped, box_width,
                          dq_ref=dq_ref)

    return jax.vmap(one)(q, dq_prev, twist, q_ref, dq_ref)


def _random_ik_problems(cell: Cell, grasped, n=12, seed=0):
    rng = np.random.default_rng(seed)
    if grasped:
        # At the grasp on the pallet (holds the box to float32 rounding); the previous command
        # a rigid motion of the box (in the null space of J_rel), else the acceleration box
        # around it may not meet the grasp equality.
        q0 = np.asarray(cell.setup.q_grasp, float)
        tools = dual_tool_kinematics(cell.robot, cell.setup.q_grasp)
        jr = np.asarray(relative_jacobian(tools, cell.setup.box_width), float)
        null = np.linalg.svd(jr)[2][6:].T
        q = np.broadcast_to(q0, (n, 14)).copy()
        dq_prev = (null @ rng.normal(0.0, 0.3, (8, n))).T
    else:
        q0 = np.asarray(cell.setup.q_standby, float)
        q = q0 + rng.normal(0.0, 0.05, (n, 14))
        dq_prev = rng.uniform(-0.5, 0.5, (n, 14)) * cell.v_max
        # Some joints at, near and beyond their limits (the position bounds bite).
        q[0, 3] = cell.q_max[3] - 1e-3
        q[1, 10] = cell.q_min[10] + 2e-4
        q[2, 5] = cell.q_max[5] + 0.05  # beyond: must be sent back
        q[3, 12] = cell.q_min[12] - 1e-3
    twist = rng.normal(0.0, 0.5, (n, 12))
    q_ref = q + rng.normal(0.0, 0.1, (n, 14))
    dq_ref = rng.normal(0.0, 0.2, (n, 14))
    return q, dq_prev, twist, q_ref, dq_ref


@pytest.mark.parametrize("grasped", [False, True], ids=["free", "grasped"])
def test_ik_step_is_the_qp_and_respects_the_joint_bounds(cell, grasped):
    q, dq_prev, twist, q_ref, dq_ref = _random_ik_problems(cell, grasped)
    f32 = [jnp.asarray(a, jnp.float32) for a in (q, dq_prev, twist, q_ref, dq_ref)]
    q = np.asarray(f32[0], float)  # the reference at the very configurations solved
    res = _ik_batch(cell.robot, cell.setup.box_width, *f32, jnp.asarray(grasped))
    dq_all = np.asarray(res.dq, float)
    assert np.all(np.asarray(res.ok))
    for i, dq in enumerate(dq_all):
        lo, hi = _bounds_numpy(cell, q[i], dq_prev[i])
        # The bounds (float32 interior point: 1e-6 rad/s).
        assert np.all(dq >= lo - 1e-6) and np.all(dq <= hi + 1e-6), i
        # ... hence the limits themselves: velocity; position after one tick (or moving back
        # inside); acceleration where position allows.
        assert np.all(np.abs(dq) <= cell.v_max + 1e-6)
        q_next = q[i] + DT * dq
        inside = (q[i] >= cell.q_min) & (q[i] <= cell.q_max)
        assert np.all((q_next[inside] >= cell.q_min[inside] - 1e-6)
                      & (q_next[inside] <= cell.q_max[inside] + 1e-6))
        assert np.all(dq[q[i] > cell.q_max] < 0) and np.all(dq[q[i] < cell.q_min] > 0)
        # (where the position or velocity limits leave the acceleration box, they win)
        reach_lo = (cell.q_min - q[i]) / DT <= dq_prev[i] + cell.a_max * DT
        reach_hi = (cell.q_max - q[i]) / DT >= dq_prev[i] - cell.a_max * DT
        accel_ok = inside & (np.abs(dq_prev[i]) <= cell.v_max) & reach_lo & reach_hi
        assert np.sum(accel_ok) >= 12
        assert np.all(np.abs(dq - dq_prev[i])[accel_ok]
                      <= cell.a_max[accel_ok] * DT + 1e-6)
        # The optimum: objective within 1e-5 relative of the float64 solve (float32), and the
        # point within 1e-2 rad/s (the objective's curvature is only 2 w_null = 0.02 along
        # the task's null space, so float32's objective rounding moves the point that much).
        x_ref, objective = _ik_reference(cell, q[i], dq_prev[i], twist[i], q_ref[i],
                                         dq_ref[i], grasped)
        f, f_ref = objective(dq), objective(x_ref)
        assert abs(f - f_ref) <= 1e-5 * max(1.0, f_ref), (i, f, f_ref)
        np.testing.assert_allclose(dq, x_ref, atol=1e-2)
    if grasped:
        # The grasp equality at a configuration that holds the box: the pads' relative
        # velocity |J_rel dq| vanishes (float32: measured 2.4e-6; 1e-5 asked).
        tools = dual_tool_kinematics(cell.robot, cell.setup.q_grasp)
        jr = np.asarray(relative_jacobian(tools, cell.setup.box_width), float)
        assert np.max(np.linalg.norm(dq_all @ jr.T, axis=-1)) < 1e-5
        assert np.max(np.abs(np.asarray(res.grasp_error))) < 1e-6
    else:
        np.testing.assert_array_equal(np.asarray(res.grasp_error), 0.0)


@pytest.mark.parametrize("grasped", [False, True], ids=["free", "grasped"])
def test_ik_step_without_active_bounds_is_the_exact_optimum(cell, grasped):
    """Ticks whose optimum is inside the bounds take the unconstrained minimiser (one
    Cholesky solve, the first iterate of ``ik._active_set``, outside vmap): it is
    the float64 optimum; a bound pushed onto it sends the tick back to the interior point."""
    rng = np.random.default_rng(11)
    q0 = cell.setup.q_grasp if grasped else cell.setup.q_standby
    q = np.asarray(q0, float) + (0.0 if grasped else rng.normal(0.0, 0.02, 14))
    twist = rng.normal(0.0, 0.05, 12)
    q_ref = q + rng.normal(0.0, 0.02, 14)
    dq_ref = np.zeros(14)
    f32 = [jnp.asarray(a, jnp.float32) for a in (q, twist, q_ref, dq_ref)]
    q = np.asarray(f32[0], float)
    # The previous command at the optimum: the acceleration box, centred on the last
    # solution, moves onto the unconstrained optimum (float64 reference solves).
    x_ref = np.zeros(14)
    for _ in range(20):
        x_ref, objective = _ik_reference(cell, q, x_ref, twist, q_ref, dq_ref, grasped)
    lo, hi = _bounds_numpy(cell, q, x_ref)
    assert np.all(x_ref > lo + 1e-3) and np.all(x_ref < hi - 1e-3)  # no bound active

    @jax.jit
    def one(q, dq_prev, twist, q_ref, dq_ref):
        tools = dual_tool_kinematics(cell.robot, q)
        return IK.ik_step(cell.robot, tools, q, dq_prev, twist, q_ref, jnp.asarray(grasped),
                          cell.setup.box_width, dq_ref=dq_ref)

    res = one(f32[0], jnp.asarray(x_ref, jnp.float32), *f32[1:])
    assert bool(res.ok)
    dq = np.asarray(res.dq, float)
    np.testing.assert_allclose(dq, x_ref, atol=2e-4)
    assert abs(objective(dq) - objective(x_ref)) <= 1e-5 * max(1.0, objective(x_ref))
    # A bound through the optimum: the interior point answers, within the bound.
    j = int(np.argmax(np.abs(x_ref)))
    shift = np.zeros(14)
    shift[j] = -np.sign(x_ref[j]) * (cell.a_max[j] * DT + 0.05)
    res2 = one(f32[0], jnp.asarray(x_ref + shift, jnp.float32), *f32[1:])
    lo2, hi2 = _bounds_numpy(cell, q, x_ref + shift)
    dq2 = np.asarray(res2.dq, float)
    assert bool(res2.ok) and np.all(dq2 >= lo2 - 1e-6) and np.all(dq2 <= hi2 + 1e-6)
    x2, objective2 = _ik_reference(cell, q, x_ref + shift, twist, q_ref, dq_ref, grasped)
    assert abs(objective2(dq2) - objective2(x2)) <= 1e-5 * max(1.0, objective2(x2))


def _clarabel_box_qp(P, c, lo, hi, eq=None, b=None):
    """float64 reference of min 1/2 x'Px + c'x, lo <= x <= hi (, eq x = b)."""
    n = len(c)
    rows, rhs, cones = [], [], []
    if eq is not None:
        rows.append(eq)
        rhs.append(b)
        cones.append(clarabel.ZeroConeT(len(b)))
    rows += [-np.eye(n), np.eye(n)]
    rhs += [-lo, hi]
    cones.append(clarabel.NonnegativeConeT(2 * n))
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_feas = st.tol_gap_abs = st.tol_gap_rel = 1e-12
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(P)), c, sp.csc_matrix(np.vstack(rows)),
                                 np.concatenate(rhs), cones, st).solve()
    assert str(sol.status) == "Solved"
    return np.asarray(sol.x)


@pytest.mark.parametrize("equality", [False, True], ids=["bounds", "bounds+grasp"])
def test_active_set_solves_box_qps_like_clarabel(equality):
    """The IK's active-set method (``ik._active_set``) against Clarabel in float64 on random
    QPs shaped like the tick's (14 unknowns, 6 equality rows, several bounds active): it
    settles on every one (no fall-back to the interior point) at the reference optimum."""
    rng = np.random.default_rng(21)
    n, m, count = 14, 6, 24
    solve = jax.jit(jax.vmap(lambda P, c, lo, hi, e, b: IK._active_set(
        P, c, lo, hi, e if equality else None, b if equality else None)))
    Ps, cs, los, his, es, bs = [], [], [], [], [], []
    for _ in range(count):
        a = rng.normal(size=(12, n))
        P = a.T @ a + 0.02 * np.eye(n)
        x_free = rng.normal(0.0, 1.0, n)
        lo = -rng.uniform(0.2, 1.0, n)
        hi = rng.uniform(0.2, 1.0, n)
        e = rng.normal(size=(m, n))
        b = e @ np.clip(rng.normal(0.0, 0.2, n), lo, hi)  # a feasible equality
        Ps.append(P), cs.append(-P @ x_free), los.append(lo), his.append(hi)
        es.append(e), bs.append(b)
    args = [np.asarray(v) for v in (Ps, cs, los, his, es, bs)]
    x, ok = solve(*[jnp.asarray(v, jnp.float32) for v in args])
    active = 0
    assert np.all(np.asarray(ok))
    for i in range(count):
        ref = _clarabel_box_qp(*(v[i] for v in args[:4]),
                               *((args[4][i], args[5][i]) if equality else ()))
        active += int(np.sum((ref <= args[2][i] + 1e-7) | (ref >= args[3][i] - 1e-7)))
        xi = np.asarray(x[i], float)
        # float32 against float64: the point within 2e-4, the bounds within 1e-5.
        np.testing.assert_allclose(xi, ref, atol=2e-4)
        assert np.all(xi >= args[2][i] - 1e-5) and np.all(xi <= args[3][i] + 1e-5)
        if equality:
            np.testing.assert_allclose(args[4][i] @ xi, args[5][i], atol=1e-4)
    assert active >= 2 * count  # the bounds bite: not the unconstrained case
    with jax.enable_x64(True):
        x64, ok64 = solve(*[jnp.asarray(v, jnp.float64) for v in args])
        assert np.all(np.asarray(ok64))
        for i in range(count):
            ref = _clarabel_box_qp(*(v[i] for v in args[:4]),
                                   *((args[4][i], args[5][i]) if equality else ()))
            np.testing.assert_allclose(np.asarray(x64[i]), ref, atol=1e-8)


def test_ik_step_grasped_pulls_the_pads_back_onto_the_grasp(cell):
    """Off the grasp by a millimetre: ``J_rel dq = clip(-k e, -c, c)`` (the correction)."""
    rng = np.random.default_rng(3)
    n = 12  # the batch of test_ik_step_is_the_qp...: one compiled program
    q = np.asarray(cell.setup.q_grasp, float) + rng.normal(0.0, 2e-4, (n, 14))
    q32 = jnp.asarray(q, jnp.float32)
    z = jnp.zeros((n, 14), jnp.float32)
    res = _ik_batch(cell.robot, cell.setup.box_width, q32, z,
                    jnp.zeros((n, 12), jnp.float32), q32, z, jnp.asarray(True))
    assert np.all(np.asarray(res.ok))
    cfg = IK.IKConfig()
    for i in range(n):
        tools = dual_tool_kinematics(cell.robot, q32[i])
        e = np.asarray(grasp_error(tools.rotation, tools.position, cell.setup.box_width), float)
        assert np.max(np.abs(e)) > 1e-4  # genuinely off the grasp
        np.testing.assert_allclose(np.asarray(res.grasp_error[i]), e, atol=1e-6)
        want = np.clip(-cfg.grasp_gain * e, -cfg.max_correction, cfg.max_correction)
        jr = np.asarray(relative_jacobian(tools, cell.setup.box_width), float)
        # float32: 1e-5 (m/s, rad/s) against corrections of 1e-3 to 2e-2.
        np.testing.assert_allclose(jr @ np.asarray(res.dq[i], float), want, atol=1e-5)


def test_joint_bounds_equal_the_documented_rule(cell):
    rng = np.random.default_rng(5)
    q = np.asarray(cell.setup.q_standby, float) + rng.normal(0.0, 0.1, (8, 14))
    dq_prev = rng.uniform(-1.2, 1.2, (8, 14)) * cell.v_max  # some beyond the velocity limits
    q[0, :7] = cell.q_max[:7] + 0.001  # beyond by less than a tick at full speed
    q[1, 7:] = cell.q_min[7:] - 0.5  # far beyond
    q[2] = cell.q_max - 1e-4
    q32, dq32 = jnp.asarray(q, jnp.float32), jnp.asarray(dq_prev, jnp.float32)
    lo, hi = jax.jit(jax.vmap(lambda a, b: IK.joint_bounds(cell.robot, a, b, DT)))(q32, dq32)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    for i in range(8):
        lo_ref, hi_ref = _bounds_numpy(cell, np.asarray(q32[i], float),
                                       np.asarray(dq32[i], float))
        # float32 of (q_max - q) / dt with q ~ 3 rad: 3e-7 / 5e-3 ~ 1e-4 rad/s.
        np.testing.assert_allclose(lo[i], lo_ref, atol=2e-4)
        np.testing.assert_allclose(hi[i], hi_ref, atol=2e-4)
    assert np.all(lo <= hi)
    assert np.all(hi[0, :7] < 0) and np.all(lo[1, 7:] > 0)  # sent back inside
    np.testing.assert_allclose(lo[1, 7:], cell.v_max[7:], rtol=1e-6)  # at full speed


# --------------------------------------------------------------------------------------------
# jit = eager.


def test_jit_equals_eager_for_one_tick(cell):
    x = np.asarray(cell.mp.intercept, float) + np.array([0.0, 3.0, 0.0])
    args = (_standby(cell), cell.setup.q_standby, jnp.zeros(14, jnp.float32), _estimate(x),
            cell.mp, jnp.float32(0.25), cell.robot, cell.setup)
    jitted = _step(*args)
    with jax.disable_jit():
        eager = C.controller_step(*args)
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(jitted),
                            jax.tree_util.tree_leaves(eager), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6,
                                   err_msg=jax.tree_util.keystr(path))


@pytest.mark.parametrize("follow", [0.0, 0.05])
def test_follow_through_moves_the_pads_with_the_free_box_while_they_open(cell, follow):
    """``follow_through``: for that long after the release the pads move with the free box
    (their mean velocity the planned release velocity minus ``g t``) while they move apart,
    reaching ``open_speed`` along the line between them within the acceleration limits (the
    default retract closes them on the box for the first ticks); then,
    and with the default 0 at once, the retract DS commands what it commands without a
    follow-through. Reference: the pads' velocities ``J_e dq`` of the commands, integrated
    explicitly from the release state, against the box's free fall from the plan's release
    velocity (drag left out: 0.02 m/s^2 here), and the ticks of the default controller."""
    cfg = C.ControllerConfig(follow_through=follow, open_speed=0.3)
    mp = cell.mp
    last = int(mp.stroke.length) - 1
    q = jnp.asarray(mp.stroke.q[last])
    state = _standby(cell)._replace(
        phase=jnp.int32(Phase.RETRACT), released=jnp.asarray(True), plan=mp,
        release_time=jnp.float32(1.0), dq_prev=jnp.asarray(mp.dq_release))
    far = _estimate(np.asarray(mp.intercept) + np.array([0.0, -1.0, 0.0]))
    v_box = np.asarray(mp.release_velocity, float)
    n = int(round(follow / DT))  # ticks of the follow-through
    mean_error, plain_error, opening = [], [], []
    for k in range(1, n + 4):
        tools = dual_tool_kinematics(cell.robot, q)
        pads = np.asarray(tools.position, float)
        axis = (pads[1] - pads[0]) / np.linalg.norm(pads[1] - pads[0])
        args = (q, jnp.zeros(14, jnp.float32), far, mp, jnp.float32(1.0 + k * DT), cell.robot,
                cell.setup)
        _, plain = _step(state, *args)  # the default controller: retract at once
        state, cmd = _step(state, *args, cfg)
        assert int(cmd.phase) == Phase.RETRACT and int(cmd.status) == Status.OK
        dq = np.asarray(cmd.dq, float)
        if k > n:
            np.testing.assert_allclose(dq, np.asarray(plain.dq), atol=1e-6)
        v_l = np.asarray(tools.jacobian[0][:3], float) @ dq[:7]
        v_r = np.asarray(tools.jacobian[1][:3], float) @ dq[7:]
        v_free = v_box - np.array([0.0, 0.0, 9.81 * k * DT])
        mean_error.append(np.linalg.norm(0.5 * (v_l + v_r) - v_free))
        pl = np.asarray(plain.dq, float)
        plain_error.append(np.linalg.norm(0.5 * (np.asarray(tools.jacobian[0][:3]) @ pl[:7]
                                                 + np.asarray(tools.jacobian[1][:3]) @ pl[7:])
                                          - v_free))
        opening.append((v_r - v_l) @ axis)
        q = q + DT * cmd.dq
    mean_error, plain_error, opening = map(np.array, (mean_error, plain_error, opening))
    if follow:
        # within the acceleration limits the arms follow the box within 4 cm/s (measured 1-3.5
        # over the 50 ms), less than half the default's mismatch (measured 6-13 cm/s: it
        # slows the pads and closes them on the box, by 4.5-9 cm/s)
        assert np.all(mean_error[:n] < 0.04), mean_error[:n]
        assert np.all(mean_error[:n] < 0.5 * plain_error[:n]), (mean_error, plain_error)
        assert abs(opening[n - 1] - 0.3) < 0.01, opening[:n]
        assert np.all(np.diff(opening[:n]) > -1e-3), opening[:n]  # it opens, never closes
    else:
        assert mean_error[0] > 0.02, mean_error  # the retract slows the pads at once


def test_follow_through_settings_are_checked():
    for name in ("follow_through", "open_speed"):
        with pytest.raises(ValueError, match=name):
            C.ControllerConfig(**{name: -0.1})
