"""``jaxtoss.motion.tick.ControllerTick``: the packed single call equals ``controller_step``.

Reference: the jitted ``controller_step`` on pytrees, tick by tick along the same closed loop
(the joint state integrated from the commands, ``q += dt dq``, a tray at 0.3 m/s), through the
phases STANDBY -> REACH -> GRAB and TRANSPORT, and through the stroke, RELEASE and RETRACT.
The two run the same function on the same inputs: commands and states agree to float32
rounding of a different compilation (1e-5 rad/s; flags, phases and statuses exactly), and to
1e-9 in float64.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtoss
from jaxtoss.flight.objects import TossObject
from jaxtoss.motion import controller as C
from jaxtoss.motion.estimation import EstimatorStatus, TargetEstimate
from jaxtoss.motion.tick import ControllerTick
from jaxtoss.planning.planner import PlannerConfig, PlanStatus
from jaxtoss.planning.release import _default_robot

Phase, Status = C.Phase, C.ControllerStatus
CFG = C.ControllerConfig()
TRAY = np.array([0.75, 0.6, 0.25])
TRAY_V = np.array([0.0, -0.3, 0.0])
_step = jax.jit(C.controller_step, static_argnames=("cfg",))


@pytest.fixture(scope="module")
def cell():
    robot = _default_robot()
    setup = C.controller_setup(robot, TossObject.paper_box().size, PlannerConfig().pick_position)
    plan = jaxtoss.plan_toss(TRAY, TRAY_V)
    assert int(plan.status) == PlanStatus.OK, jaxtoss.status_message(plan.status)
    mp = jax.jit(C.motion_plan, static_argnames=("cfg",))(robot, plan, setup)
    return robot, setup, mp


def _estimate(position, velocity=TRAY_V):
    v = jnp.asarray(velocity, jnp.float32)
    return TargetEstimate(jnp.asarray(position, jnp.float32), v, jnp.linalg.norm(v),
                          1e-6 * jnp.eye(6, dtype=jnp.float32), jnp.int32(EstimatorStatus.OK))


def _assert_same(cmd_ref: C.Command, cmd: C.Command, where):
    np.testing.assert_allclose(cmd.dq, np.asarray(cmd_ref.dq), atol=1e-5, err_msg=where)
    for name in ("release", "grasped", "phase", "status"):
        assert getattr(cmd, name) == np.asarray(getattr(cmd_ref, name)), (where, name)
    for name in ("beta", "alpha", "object_position", "object_velocity"):
        np.testing.assert_allclose(getattr(cmd, name), np.asarray(getattr(cmd_ref, name)),
                                   atol=1e-5, err_msg=f"{where}: {name}")
    due_ref = float(cmd_ref.release_due)
    assert (np.isinf(due_ref) and np.isinf(cmd.release_due)) or abs(
        cmd.release_due - due_ref) < 1e-4, (where, cmd.release_due, due_ref)


def _run_both(cell, state, q, tray0, t0, n):
    """``n`` ticks of both, each fed its own closed loop; the phases each passed."""
    robot, setup, mp = cell
    tick = ControllerTick(robot, setup, CFG)
    tick.init(mp, q)  # the layout
    buf = tick.pack(state)  # the same start state, packed
    q_ref = q_tick = np.asarray(q, np.float32)
    phases = set()
    for i in range(n):
        t = np.float32(t0 + i * CFG.dt)
        est = _estimate(tray0 + (t - t0) * TRAY_V)
        state, cmd_ref = _step(state, jnp.asarray(q_ref), jnp.zeros(14), est, mp,
                               jnp.asarray(t), robot, setup)
        buf, out = tick(buf, q_tick, np.zeros(14, np.float32), est, mp, t)
        cmd = tick.command(out)
        _assert_same(cmd_ref, cmd, f"tick {i}")
        phases.add(int(cmd.phase))
        q_ref = q_ref + CFG.dt * np.asarray(cmd_ref.dq)
        q_tick = q_tick + CFG.dt * cmd.dq
    unpacked = tick.state(buf)
    for path, a in jax.tree_util.tree_leaves_with_path(state):
        np.testing.assert_allclose(np.asarray(_leaf(unpacked, path)), np.asarray(a), atol=1e-4,
                                   err_msg=jax.tree_util.keystr(path))
    return phases


def _leaf(tree, path):
    for entry in path:
        tree = getattr(tree, entry.name)
    return tree


def test_packed_tick_equals_controller_step_from_standby_to_transport(cell):
    robot, setup, mp = cell
    # The tray where the release is due in 1 s, less than the robot needs: it goes at once.
    tray0 = np.asarray(mp.intercept) - (1.0 + float(mp.flight_time)) * 0.3 * np.asarray(
        mp.direction)
    state = C.init_controller(mp, setup.q_standby)
    phases = _run_both(cell, state, setup.q_standby, tray0, 0.0, 300)
    assert Phase.REACH in phases and len(phases) >= 2, phases


def test_packed_tick_equals_controller_step_through_the_stroke_and_release(cell):
    robot, setup, mp = cell
    k = int(mp.stroke.length) - 6
    state = C.init_controller(mp, setup.q_standby)._replace(
        phase=jnp.int32(Phase.TOSS), grasped=jnp.asarray(True), stroke_index=jnp.int32(k - 1),
        dq_prev=mp.stroke.dq[k - 1])
    tray0 = np.asarray(mp.intercept) - (6 * CFG.dt + float(mp.flight_time)) * 0.3 * np.asarray(
        mp.direction)
    phases = _run_both(cell, state, np.asarray(mp.stroke.q[k]), tray0, 2.0, 12)
    assert {Phase.TOSS, Phase.RELEASE, Phase.RETRACT} <= phases, phases


def test_packed_tick_flags_a_non_finite_joint_state_like_the_step(cell):
    robot, setup, mp = cell
    tick = ControllerTick(robot, setup)
    buf = tick.init(mp, setup.q_standby)
    q = np.asarray(setup.q_standby).copy()
    q[3] = np.nan
    buf, out = tick(buf, q, np.zeros(14), _estimate(TRAY), mp, 0.0)
    cmd = tick.command(out)
    assert cmd.status == Status.INVALID_STATE and np.all(cmd.dq == 0.0)
    assert int(tick.state(buf).status) == Status.INVALID_STATE


def test_packed_tick_rejects_misuse(cell):
    robot, setup, mp = cell
    tick = ControllerTick(robot, setup)
    with pytest.raises(ValueError, match="init"):
        tick(None, setup.q_standby, np.zeros(14), _estimate(TRAY), mp, 0.0)
    with pytest.raises(ValueError, match=r"q must have shape \(14,\)"):
        tick.init(mp, np.zeros(7))
    buf = tick.init(mp, setup.q_standby)
    with pytest.raises(ValueError, match=r"dq must have shape \(14,\)"):
        tick(buf, setup.q_standby, np.zeros(7), _estimate(TRAY), mp, 0.0)
    short = mp._replace(stroke=mp.stroke._replace(q=mp.stroke.q[:10], dq=mp.stroke.dq[:10]))
    with pytest.raises(ValueError, match="other shapes"):
        tick.init(short, setup.q_standby)
    with pytest.raises(ValueError, match=r"\(27,\)"):
        tick.command(np.zeros(14))


def _as(dtype, tree):
    return jax.tree.map(lambda a: jnp.asarray(a, dtype) if jnp.issubdtype(
        jnp.asarray(a).dtype, jnp.floating) else a, tree)


def test_packed_tick_in_float64_equals_controller_step(cell, x64):
    """The same comparison in float64 (``jax_enable_x64``): the packed state and command keep
    float64, and agree with the pytree step to 1e-9 through the stroke and release."""
    robot, setup, mp = (_as(jnp.float64, t) for t in cell)
    tick = ControllerTick(robot, setup, CFG)
    assert tick.dtype == jnp.float64
    k = int(mp.stroke.length) - 4
    state = C.init_controller(mp, setup.q_standby)._replace(
        phase=jnp.int32(Phase.TOSS), grasped=jnp.asarray(True), stroke_index=jnp.int32(k - 1),
        dq_prev=mp.stroke.dq[k - 1])
    tick.init(mp, setup.q_standby)
    buf = tick.pack(state)
    assert all(b.dtype != jnp.float32 for b in buf)
    q = np.asarray(mp.stroke.q[k], np.float64)
    est = _as(jnp.float64, _estimate(np.asarray(mp.intercept) - 0.5 * np.asarray(mp.direction)))
    for i in range(6):
        t = 2.0 + i * CFG.dt
        state, ref = _step(state, jnp.asarray(q), jnp.zeros(14), est, mp, jnp.asarray(t),
                           robot, setup)
        buf, out = tick(buf, q, np.zeros(14), est, mp, t)
        assert out.dtype == jnp.float64
        cmd = tick.command(out)
        np.testing.assert_allclose(cmd.dq, np.asarray(ref.dq), atol=1e-9, err_msg=f"tick {i}")
        assert cmd.phase == int(ref.phase) and cmd.release == bool(ref.release)
        q = q + CFG.dt * cmd.dq
