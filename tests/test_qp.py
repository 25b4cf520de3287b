"""Tests of jaxtoss.planning.qp: both backends against Clarabel called directly (the reference).

The reference builds Clarabel's problem from the dense data here, independently of the
module's CSC pattern code.
"""


import clarabel  # a core dependency (the reference backend): never skipped
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from jaxtoss.planning import qp as Q

BACKENDS = ("jax", "clarabel")
N, M, PI = 14, 12, 3  # one problem shape for (almost) every test: one compilation per dtype


def pad(qp, m=M, p=PI):
    """Pad to m equality rows (zero rows, b = 0: redundant) and p inequality rows (zero
    rows, infinite sides: absent). Keeps the tests to one compiled shape; exercises both."""
    n = qp.q.shape[0]
    dm, dp = m - qp.b_eq.shape[0], p - qp.l_ineq.shape[0]
    def z(*shape):
        return jnp.zeros(shape, qp.q.dtype)

    return qp._replace(
        A_eq=jnp.concatenate([qp.A_eq, z(dm, n)]), b_eq=jnp.concatenate([qp.b_eq, z(dm)]),
        A_ineq=jnp.concatenate([qp.A_ineq, z(dp, n)]),
        l_ineq=jnp.concatenate([qp.l_ineq, z(dp) - jnp.inf]),
        u_ineq=jnp.concatenate([qp.u_ineq, z(dp) + jnp.inf]),
    )


# ------------------------------------------------------------------------------------------
# problem generators and the reference
# ------------------------------------------------------------------------------------------


def random_qp(rng, n=N, m=M, rank=6, p=PI, psd=False, inf_bounds=True):
    """Feasible QP: x0 strictly inside the box satisfies every constraint."""
    if psd:
        M = rng.standard_normal((n, n // 2))
        P = M @ M.T
    else:
        M = rng.standard_normal((n, n))
        P = M @ M.T / n + 0.1 * np.eye(n)
    q = 3.0 * rng.standard_normal(n)
    x0 = rng.uniform(-0.5, 0.5, n)
    A = rng.standard_normal((m, rank)) @ rng.standard_normal((rank, n)) if m else np.zeros((0, n))
    lo, hi = -np.ones(n), np.ones(n)
    if inf_bounds:
        lo[0], hi[1] = -np.inf, np.inf
    G = rng.standard_normal((p, n))
    gx = G @ x0
    gl, gu = gx - rng.uniform(0.05, 0.5, p), gx + rng.uniform(0.05, 0.5, p)
    if p:
        gl[0] = -np.inf
    return pad(Q.make_qp(P, q, A_eq=A, b_eq=A @ x0, lower=lo, upper=hi, A_ineq=G, l_ineq=gl,
                         u_ineq=gu))


def grasp_qp(rng, dt=0.05):
    """A QP shaped like the release-state SQP's (Eq. 22-25): n = 14 joint accelerations,
    12 grasp-constraint rows J_c of rank 6, bounds from position and velocity limits."""

    def skew(r):
        return np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])

    r1, r2 = rng.normal(size=3) * 0.15, rng.normal(size=3) * 0.15
    Gi = [np.block([[np.eye(3), np.zeros((3, 3))], [skew(r), np.eye(3)]]) for r in (r1, r2)]
    Go = np.hstack(Gi)  # (6, 12)
    Je = np.zeros((12, 14))
    Je[:6, :7], Je[6:, 7:] = rng.standard_normal((6, 7)), rng.standard_normal((6, 7))
    Jc = (np.eye(12) - np.linalg.pinv(Go) @ Go).T @ Je  # (12, 14), rank 6
    assert np.linalg.matrix_rank(Jc) == 6
    Jp, Jo = rng.standard_normal((3, 14)), rng.standard_normal((3, 14))
    P1, q1 = Q.least_squares(Jp, rng.normal(size=3) * 5.0, jnp.full(3, 1.0))
    P2, q2 = Q.least_squares(Jo, rng.normal(size=3), jnp.full(3, 0.5))
    P, q = P1 + P2 + 1e-3 * jnp.eye(14), q1 + q2
    qmin, qmax = -np.full(14, 2.9), np.full(14, 2.9)
    dqmax = np.full(14, 1.7)
    qk = rng.uniform(-2.0, 2.0, 14)
    dqk = rng.uniform(-1.0, 1.0, 14)
    pos = ((qmin - qk - dt * dqk) / dt**2, (qmax - qk - dt * dqk) / dt**2)
    vel = ((-dqmax - dqk) / dt, (dqmax - dqk) / dt)
    lo, hi = Q.intersect_bounds(pos, vel)
    ddq0 = np.asarray(lo) + rng.uniform(0.2, 0.8, 14) * (np.asarray(hi) - np.asarray(lo))
    return pad(Q.make_qp(P, q, A_eq=Jc, b_eq=Jc @ ddq0, lower=lo, upper=hi))


def reference(qp):
    """Clarabel on the dense data, tight tolerances; returns (status name, x, objective)."""
    P, q, A, b, lo, hi, G, gl, gu = (np.asarray(a, np.float64) for a in qp)
    n, m = q.shape[0], b.shape[0]
    eye = np.eye(n)
    rows = [A, -eye[np.isfinite(lo)], eye[np.isfinite(hi)], -G[np.isfinite(gl)],
            G[np.isfinite(gu)]]
    rhs = [b, -lo[np.isfinite(lo)], hi[np.isfinite(hi)], -gl[np.isfinite(gl)], gu[np.isfinite(gu)]]
    Am, bm = np.vstack(rows), np.concatenate(rhs)
    cones = ([clarabel.ZeroConeT(m)] if m else []) + [clarabel.NonnegativeConeT(len(bm) - m)]
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_feas = st.tol_gap_abs = st.tol_gap_rel = 1e-11
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(0.5 * (P + P.T))), q, sp.csc_matrix(Am),
                                 bm, cones, st).solve()
    x = np.asarray(sol.x)
    return str(sol.status), x, 0.5 * x @ P @ x + q @ x


def violation(qp, x):
    _P, _q, A, b, lo, hi, G, gl, gu = (np.asarray(a, np.float64) for a in qp)
    x = np.asarray(x, np.float64)
    gx = G @ x
    return max(np.max(np.abs(A @ x - b), initial=0.0), np.max(lo - x), np.max(x - hi),
               np.max(gl - gx, initial=0.0), np.max(gx - gu, initial=0.0), 0.0)


def check_against_reference(qp, sol, unique, obj_tol=1e-6, viol_tol=1e-7):
    status, x_ref, f_ref = reference(qp)
    # On a degenerate problem (psd P with equalities) Clarabel may stop at AlmostSolved on its
    # gap test with the solution feasible to round-off (seen 2026-12-21 on a new machine: one
    # psd trial, 4.7e-15, at every tolerance from 1e-11 to 1e-9); the objective comparison
    # below still binds the solver under test to it.
    assert status == "Solved" or (status == "AlmostSolved" and violation(qp, x_ref) <= 1e-12), \
        (status, violation(qp, x_ref))
    assert int(sol.status) == Q.QPStatus.SOLVED, Q.status_message(sol.status)
    assert bool(sol.converged)
    assert abs(float(sol.objective) - f_ref) <= obj_tol * max(1.0, abs(f_ref))
    assert violation(qp, sol.x) <= viol_tol
    assert float(sol.primal_residual) <= viol_tol
    if unique:
        np.testing.assert_allclose(np.asarray(sol.x), x_ref,
                                   atol=1e-5 * max(1.0, np.max(np.abs(x_ref))))


# ------------------------------------------------------------------------------------------
# agreement on feasible problems (float64)
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("psd", [False, True], ids=["strict", "psd"])
def test_random_feasible_matches_clarabel(x64, backend, psd):
    rng = np.random.default_rng(1 + psd)
    for trial in range(6):
        qp = random_qp(rng, psd=psd, p=PI if trial % 2 else 0)
        sol = Q.solve(qp, backend=backend)
        check_against_reference(qp, sol, unique=not psd)
        # stationarity with the documented sign convention
        assert float(sol.dual_residual) <= 1e-6 * (1.0 + float(jnp.max(jnp.abs(qp.q))))


@pytest.mark.parametrize("backend", BACKENDS)
def test_sqp_shaped_qps(x64, backend):
    rng = np.random.default_rng(7)
    for _ in range(6):
        qp = grasp_qp(rng)
        check_against_reference(qp, Q.solve(qp, backend=backend), unique=True)


def test_backends_agree_and_multiplier_signs(x64):
    rng = np.random.default_rng(3)
    qp = random_qp(rng, m=4, rank=4, p=2, inf_bounds=False)
    assert qp.A_eq.shape == (M, N)
    sj, sc = (Q.solve(qp, backend=b) for b in BACKENDS)
    np.testing.assert_allclose(sj.x, sc.x, atol=1e-6)
    np.testing.assert_allclose(sj.z, sc.z, atol=1e-5)
    np.testing.assert_allclose(sj.y_eq[:4], sc.y_eq[:4], atol=1e-5)  # full-rank rows: unique
    np.testing.assert_allclose(sj.y_eq[4:], 0.0, atol=1e-12)  # padding rows: minimum norm
    x, z = np.asarray(sj.x), np.asarray(sj.z)
    active_hi, active_lo = x > 1 - 1e-6, x < -1 + 1e-6
    assert active_hi.any() or active_lo.any()
    assert np.all(z[active_hi] > 0) and np.all(z[active_lo] < 0)
    assert np.all(np.abs(z[~(active_hi | active_lo)]) < 1e-6)


def test_redundant_rows_multipliers(x64):
    """Rank-deficient equalities: the y differ between backends, A'y does not."""
    qp = grasp_qp(np.random.default_rng(11))
    sj, sc = (Q.solve(qp, backend=b) for b in BACKENDS)
    np.testing.assert_allclose(qp.A_eq.T @ sj.y_eq, qp.A_eq.T @ sc.y_eq, rtol=1e-5, atol=1e-6)


def test_clarabel_float64_survives_x64_context(x64):
    """Under a ``jax.enable_x64`` context (thread-local) the callback may run on an XLA thread
    without it; float64 data must still arrive unrounded (they travel as uint32 pairs).
    Rounded to float32, J_c's dependent rows look independent and the multipliers explode."""
    qp = grasp_qp(np.random.default_rng(11))
    for _ in range(8):
        sj, sc = Q.solve(qp), Q.solve(qp, backend="clarabel")
        assert bool(sj.converged) and bool(sc.converged)
        np.testing.assert_allclose(float(sc.objective), float(sj.objective), rtol=1e-6)
        assert float(sc.dual_residual) <= 1e-8
        assert float(jnp.max(jnp.abs(sc.y_eq))) < 1e3


# ------------------------------------------------------------------------------------------
# infeasible, unbounded, invalid
# ------------------------------------------------------------------------------------------


def infeasible_qps(rng):
    yield from map(pad, _infeasible_qps(rng))


def _infeasible_qps(rng):
    n = N
    P, q = np.eye(n), np.zeros(n)
    box = {"lower": np.zeros(n), "upper": np.full(n, 0.1)}
    # equalities contradict the bounds
    yield Q.make_qp(P, q, A_eq=np.ones((1, n)), b_eq=[10.0], **box)
    # random rank-deficient equalities whose solutions all lie outside the box
    A = rng.standard_normal((12, 6)) @ rng.standard_normal((6, n))
    yield Q.make_qp(P, q, A_eq=A, b_eq=A @ np.full(n, 5.0), lower=-np.ones(n), upper=np.ones(n))
    # inconsistent redundant rows
    A2 = np.vstack([A[:1], A[:1]])
    yield Q.make_qp(P, q, A_eq=A2, b_eq=[0.0, 1.0])
    # general rows contradicting the bounds (no equalities)
    yield Q.make_qp(P, q, A_ineq=np.ones((1, n)), l_ineq=[5.0], u_ineq=[np.inf], **box)
    # lower above upper
    yield Q.make_qp(P, q, lower=np.ones(n), upper=np.zeros(n))


@pytest.mark.parametrize("backend", BACKENDS)
def test_infeasible_reported(x64, backend):
    for i, qp in enumerate(infeasible_qps(np.random.default_rng(0))):
        assert reference(qp)[0] == "PrimalInfeasible", i
        sol = Q.solve(qp, backend=backend)
        assert int(sol.status) == Q.QPStatus.PRIMAL_INFEASIBLE, (i, Q.status_message(sol.status))
        assert bool(Q.is_infeasible(sol.status)) and not bool(sol.converged)


@pytest.mark.parametrize("backend", BACKENDS)
def test_unbounded_reported(x64, backend):
    qp = pad(Q.make_qp(np.zeros((N, N)), -np.ones(N), lower=np.zeros(N)))
    sol = Q.solve(qp, backend=backend)
    assert int(sol.status) == Q.QPStatus.DUAL_INFEASIBLE, Q.status_message(sol.status)
    assert not bool(sol.converged)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("field", ["P", "q", "A_eq", "b_eq", "lower"])
def test_nonfinite_input_is_invalid(x64, backend, field):
    qp = random_qp(np.random.default_rng(0))
    qp = qp._replace(**{field: getattr(qp, field).at[(0,) * getattr(qp, field).ndim].set(jnp.nan)})
    sol = Q.solve(qp, backend=backend)
    assert int(sol.status) == Q.QPStatus.INVALID_INPUT
    assert not bool(sol.converged)
    # Never NaN: zeros for the point and multipliers, inf for what does not exist.
    for leaf in (sol.x, sol.y_eq, sol.z, sol.z_ineq):
        np.testing.assert_array_equal(np.asarray(leaf), 0.0)
    for leaf in (sol.objective, sol.primal_residual, sol.dual_residual):
        assert float(leaf) == np.inf
    batched = jax.vmap(lambda a: Q.solve(a, backend=backend))(batch_of([qp, random_qp(
        np.random.default_rng(1))]))
    assert not any(np.isnan(np.asarray(leaf, float)).any() for leaf in batched)
    assert bool(batched.converged[1]) and not bool(batched.converged[0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_inconsistent_equalities_give_finite_output(x64, backend):
    qp = random_qp(np.random.default_rng(3))
    qp = qp._replace(A_eq=qp.A_eq.at[1].set(qp.A_eq[0]),
                     b_eq=qp.b_eq.at[1].set(qp.b_eq[0] + 1.0))  # two rows, two values
    sol = Q.solve(qp, backend=backend)
    assert int(sol.status) == Q.QPStatus.PRIMAL_INFEASIBLE and not bool(sol.converged)
    assert all(np.all(np.isfinite(np.asarray(leaf, float))) for leaf in sol)


# ------------------------------------------------------------------------------------------
# jit / vmap
# ------------------------------------------------------------------------------------------


def batch_of(qps):
    return jax.tree.map(lambda *a: jnp.stack(a), *qps)


@pytest.mark.parametrize("backend", BACKENDS)
def test_vmap_and_jit_match_eager(x64, backend):
    rng = np.random.default_rng(5)
    qps = [random_qp(rng) for _ in range(4)] + list(infeasible_qps(rng))
    eager = [Q.solve(qp, backend=backend) for qp in qps]
    batched = jax.jit(jax.vmap(lambda qp: Q.solve(qp, backend=backend)))(batch_of(qps))
    for i, e in enumerate(eager):
        assert int(batched.status[i]) == int(e.status)
        if bool(e.converged):
            np.testing.assert_allclose(batched.x[i], e.x, atol=1e-9)
            np.testing.assert_allclose(batched.objective[i], e.objective, rtol=1e-10)


def test_clarabel_nested_vmap_and_unbatched_args(x64):
    rng = np.random.default_rng(6)
    qps = [random_qp(rng) for _ in range(6)]
    b = jax.tree.map(lambda a: a.reshape((2, 3) + a.shape[1:]), batch_of(qps))
    out = jax.jit(jax.vmap(jax.vmap(lambda qp: Q.solve(qp, backend="clarabel"))))(b)
    for i, qp in enumerate(qps):
        np.testing.assert_allclose(out.x[i // 3, i % 3], Q.solve(qp, backend="clarabel").x,
                                   atol=1e-12)
    # only q batched: the other leaves are broadcast to the batch (vmap_method="broadcast_all")
    qp = qps[0]
    qs = jnp.stack([qp.q, 2 * qp.q])
    out = jax.vmap(lambda q: Q.solve(qp._replace(q=q), backend="clarabel"))(qs)
    np.testing.assert_allclose(out.x[1], Q.solve(qp._replace(q=qs[1]), backend="clarabel").x,
                               atol=1e-12)


def test_no_recompile_and_dtypes():
    rng = np.random.default_rng(8)
    qp32 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), random_qp(rng))
    f = jax.jit(Q.solve)
    sol = f(qp32)
    size = f._cache_size()
    sol2 = f(jax.tree.map(lambda a: a * 1.0, qp32._replace(q=qp32.q + 1)))
    assert f._cache_size() == size
    assert sol.x.dtype == sol2.x.dtype == jnp.float32
    assert sol.status.dtype == jnp.int32 and sol.converged.dtype == jnp.bool_


# ------------------------------------------------------------------------------------------
# float32
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_float32_converges_to_looser_tolerance(backend):
    rng = np.random.default_rng(9)
    for make in (lambda: random_qp(rng), lambda: grasp_qp(rng)):
        with jax.enable_x64(True):
            qp64 = Q.QP(*(np.asarray(a, np.float64) for a in make()))
        qp = Q.QP(*(jnp.asarray(a, jnp.float32) for a in qp64))
        assert qp.q.dtype == jnp.float32
        sol = Q.solve(qp, backend=backend)
        assert sol.x.dtype == jnp.float32
        assert bool(sol.converged), Q.status_message(sol.status)
        # the reference solves the float64 problem (rounding the rank-deficient rows to
        # float32 makes them nearly inconsistent, which a float64 solver takes literally)
        status, x_ref, f_ref = reference(qp64)
        assert status == "Solved"
        assert abs(float(sol.objective) - f_ref) <= 1e-4 * max(1.0, abs(f_ref))
        scale = 1.0 + float(np.max(np.abs(x_ref)))
        assert violation(qp64, sol.x) <= 1e-5 * scale


# ------------------------------------------------------------------------------------------
# status mapping
# ------------------------------------------------------------------------------------------


def test_status_mapping_covers_clarabel():
    expect = {
        "Solved": Q.QPStatus.SOLVED, "AlmostSolved": Q.QPStatus.ALMOST_SOLVED,
        "PrimalInfeasible": Q.QPStatus.PRIMAL_INFEASIBLE,
        "DualInfeasible": Q.QPStatus.DUAL_INFEASIBLE,
        "AlmostPrimalInfeasible": Q.QPStatus.ALMOST_PRIMAL_INFEASIBLE,
        "AlmostDualInfeasible": Q.QPStatus.ALMOST_DUAL_INFEASIBLE,
        "MaxIterations": Q.QPStatus.MAX_ITERATIONS, "MaxTime": Q.QPStatus.MAX_TIME,
        "InsufficientProgress": Q.QPStatus.INSUFFICIENT_PROGRESS,
        "NumericalError": Q.QPStatus.NUMERICAL_ERROR, "Unsolved": Q.QPStatus.UNSOLVED,
    }
    for name, code in expect.items():
        assert Q.status_from_clarabel(getattr(clarabel.SolverStatus, name)) == code
    assert Q.status_from_clarabel("SomethingNew") == Q.QPStatus.NUMERICAL_ERROR
    from jaxtoss.status import status_name

    for code in Q.QPStatus:  # every code has a message and a name, OK (SOLVED) is 0
        assert Q.status_message(code) and status_name(code) in (code.name, "OK")
    assert int(Q.QPStatus.SOLVED) == 0
    with pytest.raises(ValueError, match="unknown status code 99"):
        Q.status_message(99)


@pytest.mark.parametrize("backend", BACKENDS)
def test_iteration_budget_reported(x64, backend):
    qp = random_qp(np.random.default_rng(4))
    s = Q.QPSettings(max_iterations=1, clarabel_max_iterations=1, reduced_tol_factor=1.0)
    sol = Q.solve(qp, backend=backend, settings=s)
    assert int(sol.status) == Q.QPStatus.MAX_ITERATIONS
    assert not bool(sol.converged) and int(sol.iterations) == 1


def test_injected_clarabel_status_reaches_solution(x64, monkeypatch):
    from jaxtoss.planning import qp_clarabel  # where the Clarabel backend looks it up

    qp = random_qp(np.random.default_rng(4))
    real = qp_clarabel._clarabel_one

    def fake(*args):
        out, _, its = real(*args)
        return out, int(Q.QPStatus.INSUFFICIENT_PROGRESS), its

    monkeypatch.setattr(qp_clarabel, "_clarabel_one", fake)
    sol = Q.solve(qp, backend="clarabel", settings=Q.QPSettings(clarabel_max_iterations=77))
    assert int(sol.status) == Q.QPStatus.INSUFFICIENT_PROGRESS and not bool(sol.converged)


# ------------------------------------------------------------------------------------------
# building pieces, validation, settings
# ------------------------------------------------------------------------------------------


def test_least_squares_and_bounds(x64):
    rng = np.random.default_rng(2)
    J, t, w = rng.standard_normal((3, 5)), rng.standard_normal(3), rng.uniform(0.5, 2, 3)
    P, q = Q.least_squares(J, t, w)
    x = rng.standard_normal(5)
    lhs = 0.5 * x @ P @ x + q @ x
    np.testing.assert_allclose(lhs, np.sum(w * (J @ x - t) ** 2) - np.sum(w * t * t), rtol=1e-12)
    lo, hi = Q.intersect_bounds((jnp.array([-1.0, -3.0]), jnp.array([2.0, 1.0])),
                                (jnp.array([-2.0, -1.0]), jnp.array([1.0, jnp.inf])))
    np.testing.assert_array_equal(lo, [-1.0, -1.0])
    np.testing.assert_array_equal(hi, [1.0, 1.0])
    qp = Q.make_qp(np.eye(3), np.zeros(3))
    assert qp.A_eq.shape == (0, 3) and qp.A_ineq.shape == (0, 3)
    assert np.all(np.isinf(qp.lower)) and np.all(qp.upper > 0)


def test_unconstrained_and_no_equalities(x64):
    rng = np.random.default_rng(12)
    R = rng.standard_normal((N, N))
    P, q = R @ R.T + np.eye(N), rng.standard_normal(N)
    for backend in BACKENDS:
        sol = Q.solve(pad(Q.make_qp(P, q)), backend=backend)
        np.testing.assert_allclose(sol.x, np.linalg.solve(P, -q), atol=1e-8)


@pytest.mark.parametrize(
    "field, value, name",
    [("P", np.eye(3), "P"), ("A_eq", np.zeros((2, 3)), "A_eq"), ("lower", np.zeros(3), "lower"),
     ("upper", np.zeros((4, 1)), "upper"), ("A_ineq", np.zeros((1, 4)), "A_ineq"),
     ("u_ineq", np.zeros(2), "u_ineq")],
)
def test_bad_shapes_raise(field, value, name):
    qp = Q.make_qp(np.eye(4), np.zeros(4), A_eq=np.zeros((2, 4)), b_eq=np.zeros(2))
    with pytest.raises(ValueError, match=name):
        Q.solve(qp._replace(**{field: jnp.asarray(value)}))


def test_bad_backend_and_type():
    qp = Q.make_qp(np.eye(2), np.zeros(2))
    with pytest.raises(ValueError, match="backend"):
        Q.solve(qp, backend="osqp")
    with pytest.raises(ValueError, match="qp"):
        Q.solve(tuple(qp))


def test_settings_names_and_deprecated_spellings():
    import dataclasses

    names = [f.name for f in dataclasses.fields(Q.QPSettings)]
    assert "max_iterations" in names and "clarabel_max_iterations" in names
    assert "max_iter" not in names and "clarabel_max_iter" not in names  # not in Hydra
    with pytest.warns(DeprecationWarning, match="max_iterations"):
        old = Q.QPSettings(max_iter=7, clarabel_max_iter=9)
    assert old == Q.QPSettings(max_iterations=7, clarabel_max_iterations=9)
    assert hash(old) == hash(Q.QPSettings(max_iterations=7, clarabel_max_iterations=9))
    with pytest.raises(ValueError, match="max_iterations"):
        Q.QPSettings(max_iterations=-1)
    assert Q.QPSettings().resolved(jnp.float32).tol == Q.DTYPE_DEFAULTS["float32"]["tol"]


def test_public_names():
    for name in Q.__all__:
        assert hasattr(Q, name), name
