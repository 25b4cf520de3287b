"""Every matrix product of the solver kernels is traced at HIGHEST precision (jaxtoss._precision).

On NVIDIA GPUs a float32 ``dot_general`` without a precision runs in TF32 (10-bit mantissa),
which the interior-point QP, EM and the release SQP cannot live with. The kernels state the
precision themselves; this file checks it on the CPU from the jaxprs: every ``dot_general``,
in every sub-jaxpr (jit, while, cond, scan, custom_jvp/custom_vjp, linear solves, ...), must
carry ``precision=(HIGHEST, HIGHEST)``, also when the caller has set another default. The
kernels are traced (``jax.make_jaxpr``), not compiled, on tiny inputs: the file runs in seconds.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax
from jax.extend import core as jcore

from jaxtoss._precision import highest_precision, kernel_precision, precision_override
from jaxtoss.flight import shooting
from jaxtoss.learning import mixture, throwing_map
from jaxtoss.motion import periodic
from jaxtoss.planning import interception, qp, workspace
from jaxtoss.robot import DualArm, dual_grasp_kinematics
from jaxtoss.robot.grasp import grasp_jacobians, grasp_pinv, object_pose_from_tools

HIGHEST = (lax.Precision.HIGHEST, lax.Precision.HIGHEST)

# What a caller may have set: nothing, or JAX's "default" (TF32 on such GPUs). TF32 by name
# ("tensorfloat32", traced as Precision.HIGH) is checked once, on the QP.
CALLER = [None, "default"]


# --------------------------------------------------------------------------------------------
# The jaxpr walk


def _sub_jaxprs(value):
    """The jaxprs inside one equation parameter (a Jaxpr, a ClosedJaxpr, or lists/tuples)."""
    if isinstance(value, jcore.ClosedJaxpr):
        yield value.jaxpr
    elif isinstance(value, jcore.Jaxpr):
        yield value
    elif isinstance(value, list | tuple):  # cond branches, linear_solve's named tuple, ...
        for v in value:
            yield from _sub_jaxprs(v)


def dot_generals(jaxpr):
    """Every ``dot_general`` equation of ``jaxpr`` and of all jaxprs nested in it."""
    found, seen, todo = [], set(), [jaxpr.jaxpr if isinstance(jaxpr, jcore.ClosedJaxpr) else jaxpr]
    while todo:
        j = todo.pop()
        if id(j) in seen:
            continue
        seen.add(id(j))
        for eqn in j.eqns:
            if eqn.primitive.name == "dot_general":
                found.append(eqn)
            for value in eqn.params.values():
                todo.extend(_sub_jaxprs(value))
    return found


def assert_highest(fn, *args, min_dots=1, **kwargs):
    """Trace ``fn(*args, **kwargs)`` and assert HIGHEST on both operands of every product.

    ``min_dots``: at least this many products must be found, so that a kernel whose products
    moved out of sight (a host callback, an unrolled loop) does not pass by accident.
    Returns the number of products found.
    """
    eqns = dot_generals(jax.make_jaxpr(functools.partial(fn, **kwargs))(*args))
    bad = [e for e in eqns if e.params.get("precision") != HIGHEST]
    if bad:
        where = "; ".join(f"{e.params.get('precision')} at {_where(e)}" for e in bad[:3])
        pytest.fail(f"{len(bad)} of {len(eqns)} dot_general not HIGHEST, e.g. {where}")
    assert len(eqns) >= min_dots, f"only {len(eqns)} dot_general found, expected >= {min_dots}"
    return len(eqns)


def _where(eqn):
    """The innermost jaxtoss frame that recorded an equation (for the failure message)."""
    frames = [f for f in eqn.source_info.traceback.frames if "/jaxtoss/" in f.file_name]
    return f"{frames[0].file_name}:{frames[0].line_num} ({frames[0].function_name})" if frames \
        else "?"


@pytest.fixture(params=CALLER, ids=lambda p: f"caller={p}")
def caller(request):
    """Run the test under the caller's ``jax.default_matmul_precision`` (None: unset)."""
    if request.param is None:
        yield
    else:
        with jax.default_matmul_precision(request.param):
            yield


# --------------------------------------------------------------------------------------------
# Inputs (tiny, built once)


def _float():
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


@functools.cache
def _qp(dtype):
    rng = np.random.default_rng(0)
    n, m, p = 6, 4, 2
    a = rng.standard_normal((n, n))
    return qp.make_qp((a @ a.T / n + 0.1 * np.eye(n)).astype(dtype),
                      rng.standard_normal(n).astype(dtype),
                      A_eq=rng.standard_normal((m, n)).astype(dtype),
                      lower=-np.ones(n, dtype), upper=np.ones(n, dtype),
                      A_ineq=rng.standard_normal((p, n)).astype(dtype),
                      l_ineq=-np.ones(p, dtype), u_ineq=np.ones(p, dtype))


def _gmm(k, d, dtype, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(k, d, d))
    cov = a @ np.swapaxes(a, -1, -2) * 0.3 + 0.2 * np.eye(d)
    return mixture.GMM(jnp.asarray(rng.dirichlet(np.ones(k)), dtype),
                       jnp.asarray(rng.normal(size=(k, d)), dtype), jnp.asarray(cov, dtype))


def _points(n, d, dtype, seed=1):
    return jnp.asarray(np.random.default_rng(seed).normal(size=(n, d)), dtype)


@functools.cache
def _map(parameterisation, dtype):
    """A throwing map from a random GMM of the right dimension (structure, not accuracy)."""
    d_in, d_out = throwing_map._N_IN[parameterisation], throwing_map._N_OUT[parameterisation]
    scaling = (np.zeros(d_in), np.ones(d_in), np.zeros(d_out), np.ones(d_out))
    return throwing_map.ThrowingMap.from_gmm(
        _gmm(3, d_in + d_out, dtype), parameterisation, scaling, eta_range=(0.0, 0.3),
        reach_range=(0.05, 2.5), cone_half_angle=5 * math.pi / 12)


def _targets(dtype, n=4):
    x = np.array([[0.8, 0.1, 0.2], [1.2, -0.3, -0.4], [0.5, 0.0, 0.3], [2.0, 0.4, 0.1]])[:n]
    return jnp.asarray(x, dtype), jnp.asarray(np.linspace(0.0, 0.2, n), dtype)


# --------------------------------------------------------------------------------------------
# The kernels


@pytest.mark.parametrize("backend", ["jax", "clarabel"])
def test_qp_solve(caller, backend):
    prob = _qp(np.dtype(_float()))
    assert_highest(lambda p: qp.solve(p, backend=backend), prob)
    if backend == "jax":  # vmapped, as the release SQP calls it
        batch = jax.tree.map(lambda a: jnp.stack([a, a]), prob)
        assert_highest(jax.vmap(lambda p: qp.solve(p, backend="jax")), batch, min_dots=10)
        with jax.default_matmul_precision("tensorfloat32"):
            assert_highest(lambda p: qp.solve(p, backend=backend), prob)


def test_qp_building_pieces(caller):
    j, t = _points(5, 6, _float()), _points(1, 5, _float())[0]
    assert_highest(qp.least_squares, j, t)
    prob = _qp(np.dtype(_float()))
    x = prob.q
    assert_highest(qp.objective, prob, x)
    assert_highest(qp.residuals, prob, x, prob.b_eq, x, prob.l_ineq * 0)


def test_mixture_em(caller):
    dt = _float()
    x, init = _points(64, 3, dt), _gmm(3, 3, dt)
    # EM from given parameters: standardisation, the E-step (scan over chunks), the M-step
    # with its Cholesky check, in the while loop.
    em = mixture.EMConfig(max_iterations=3, n_init=2, kmeans_iterations=2, chunk_size=16)
    assert_highest(lambda x: mixture._fit_from_jit(x, None, init, em), x)
    # The full fit: k-means++ seeding and Lloyd iterations before EM, over restarts.
    assert_highest(lambda x, key: mixture._fit_jit(x, None, key, 3, em), x, jax.random.key(0))


def test_mixture_densities_and_regression(caller):
    dt = _float()
    gmm, x = _gmm(4, 5, dt), _points(6, 5, dt)
    assert_highest(mixture.log_prob, gmm, x)
    assert_highest(mixture.responsibilities, gmm, x)
    assert_highest(mixture.factorize, gmm, min_dots=0)  # Cholesky and triangular solves only
    assert_highest(lambda g, key: mixture.sample(g, key, 8), gmm, jax.random.key(1))
    assert_highest(lambda g: mixture.condition(g, (0, 2, 3)), gmm)
    model = mixture.condition(gmm, (0, 2, 3))
    xi = x[:, :3]
    assert_highest(mixture.regress, model, xi)
    assert_highest(mixture.regress_with_jacobian, model, xi)
    assert_highest(mixture.regress_jacobian, model, xi)
    assert_highest(mixture.input_log_prob, model, xi)
    # Differentiated by the caller (reverse mode): the transposed products inherit HIGHEST.
    assert_highest(jax.grad(lambda x: jnp.sum(mixture.log_prob(gmm, x))), x)


@pytest.mark.parametrize("parameterisation", throwing_map.PARAMETERISATIONS)
def test_throwing_map_predict_and_jacobian(caller, parameterisation):
    dt = _float()
    tm, (x, e) = _map(parameterisation, dt), _targets(dt)
    # One weighted-sum product per query (K x 9), at HIGHEST whatever the caller's setting;
    # the chain rule is unrolled elementwise.
    assert_highest(tm.predict_and_jacobian, x, e, min_dots=0)
    assert_highest(tm.predict, x, e, min_dots=0)
    assert_highest(tm.query, x, e, min_dots=0)
    assert_highest(jax.vmap(tm.predict_and_jacobian), x, e, min_dots=0)


def test_shipped_throwing_map_and_refine(caller):
    tm = throwing_map.ThrowingMap.default()
    x, e = _targets(tm.dtype)
    assert_highest(tm.predict_and_jacobian, x, e, min_dots=0)
    v = jnp.asarray(np.tile([2.5, 0.0, 2.5], (len(x), 1)), tm.dtype)
    assert_highest(lambda x, e, v: throwing_map.refine(x, e, v, mode="least_norm",
                                                      max_iterations=2), x, e, v)
    assert_highest(lambda x, e, v: throwing_map.refine(x, e, v, max_iterations=2), x, e, v)


def test_dual_arm_kinematics(caller):
    robot = DualArm.default()
    q = jnp.asarray(np.linspace(-0.5, 0.5, 14), _float())
    assert_highest(dual_grasp_kinematics, robot, q)
    assert_highest(robot.grasp_kinematics, q)
    assert_highest(jax.vmap(lambda q: dual_grasp_kinematics(robot, q)), jnp.stack([q, -q]))
    # Jdot dq as the release SQP forms it: the tangent of the kinematics along dq.
    assert_highest(lambda q, dq: jax.jvp(lambda q: dual_grasp_kinematics(robot, q), (q,), (dq,)),
                   q, q)
    # The grasp helpers on their own (callers other than the kinematics use them).
    grasp, jac_e = jnp.eye(6, 12, dtype=_float()), jnp.ones((12, 14), _float())
    assert_highest(grasp_pinv, grasp)
    assert_highest(grasp_jacobians, grasp, jac_e)
    assert_highest(object_pose_from_tools, jnp.stack([jnp.eye(3)] * 2).astype(_float()),
                   jnp.zeros((2, 3), _float()))
    assert_highest(robot.left.link_points, q[:7])
    # The chain itself is written as broadcast products (no dot_general): nothing to miss.
    assert_highest(robot.left.tool_jacobian, q[:7], min_dots=0)


def test_shooting_min_speed_kernel():
    x, e = _targets(_float(), n=2)
    # Newton on the envelope through forward-mode derivatives of the RK4 rollout: elementwise
    # today (no product); checked so that a product added later is traced at HIGHEST. Once,
    # under the caller's "default" (its trace takes seconds).
    cfg = shooting.ShootingConfig(max_speed=10.0, max_iterations=3)
    kernel = functools.partial(shooting._min_speed_kernel, config=cfg)
    with jax.default_matmul_precision("default"):
        assert_highest(jax.vmap(kernel), x, e, min_dots=0)


def test_workspace_likelihood_and_interception(caller):
    ws = workspace.TossableWorkspace.default()
    x = jnp.asarray([[0.8, 0.1, 0.2], [0.6, -0.2, 0.4]], ws.dtype)
    # Eq. 30 is an unrolled, elementwise evaluation (no GEMM by design).
    assert_highest(ws.log_likelihood, x, min_dots=0)
    assert_highest(ws.is_tossable, x, min_dots=0)
    p = jnp.asarray([1.0, -0.6, 0.2], ws.dtype)
    v = jnp.asarray([0.0, 0.3, 0.0], ws.dtype)
    assert_highest(lambda p, v: interception.select_intercept(ws, p, v), p, v)


def test_periodic_fit(caller):
    cfg = periodic.PeriodicConfig(enabled=True)
    dt = _float()
    t = jnp.linspace(0.0, cfg.window, cfg.samples, dtype=dt)
    st = periodic.init_periodic(cfg, dt)
    st = st._replace(samples=jnp.concatenate([t[:, None], _points(cfg.samples, 3, dt)], 1),
                     count=jnp.int32(cfg.samples))
    assert_highest(lambda s: periodic.fit_periodic(s, cfg), st)


def test_release_kernel(caller):
    # Imported here: a release.py being rewritten must not take the other tests down with it.
    from jaxtoss.planning import release

    x, e = _targets(_float(), n=2)
    cfg = release.ReleaseConfig(max_iterations=2)
    q0 = np.asarray(release.default_start())  # eagerly: the grasp IK runs, it is not traced
    # The public entries trace release_sqp.guarded_kernel (jit of one solve, and vmapped as the
    # batched labelling runs it) with everything it calls: kinematics, map, both QP levels.
    assert_highest(lambda x, e: release.solve_release(x[0], e[0], q0=q0, backend="jax",
                                                      config=cfg), x, e, min_dots=20)
    assert_highest(lambda x, e: release.solve_release_batch(x, e, q0=q0, backend="jax",
                                                            method="vmap", config=cfg),
                   x, e, min_dots=20)
    # The independent check of a release state (forward kinematics and the exact landing).
    q0, dq = jnp.asarray(q0, _float()), jnp.full(14, 0.1, _float())
    assert_highest(lambda q, dq, x: release.check_release(q, dq, x, 0.0224), q0, dq, x[0])


# --------------------------------------------------------------------------------------------
# The decorator and the benchmark's override


def test_decorator_keeps_the_function_and_works_under_jit():
    @functools.partial(jax.jit, static_argnames=("k",))
    @highest_precision
    def f(a, b, *, k=1):
        """doc"""
        return k * (a @ b)

    assert f.__name__ == "f" and f.__doc__ == "doc"
    a = jnp.ones((3, 3), _float())
    assert_highest(functools.partial(f, k=2), a, a)
    with jax.default_matmul_precision("default"):
        assert_highest(f, a, a)
    np.testing.assert_allclose(f(a, a, k=2), 6.0)


def test_precision_override_reaches_the_kernels_and_is_undone():
    prob = _qp(np.dtype(_float()))
    solve = functools.partial(qp.solve, backend="jax")
    default = (lax.Precision.DEFAULT, lax.Precision.DEFAULT)
    assert_highest(solve, prob)
    with precision_override("default"):
        assert kernel_precision() == "default"
        eqns = dot_generals(jax.make_jaxpr(solve)(prob))
        assert eqns and all(e.params["precision"] == default for e in eqns)
    with precision_override(None):  # no scope: the caller's setting (here: none)
        eqns = dot_generals(jax.make_jaxpr(solve)(prob))
        assert eqns and all(e.params["precision"] is None for e in eqns)
    assert kernel_precision() == "highest"
    assert_highest(solve, prob)
    with pytest.raises(ValueError, match="value"), precision_override("fastest"):
        pass
