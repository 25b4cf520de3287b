"""Benchmark: each GPU kernel at HIGHEST matmul precision against JAX's default (TF32), one process.

The library's kernels trace their products at HIGHEST (``jaxtoss._precision``). The escape hatch
``precision_override("default")`` makes them trace at JAX's ``"default"`` instead, which on
NVIDIA GPUs means TF32 products for float32 (on a CPU both are full float32: expect equal
outputs and times there). For each kernel and each precision mode, in the same process:

* ``products``: dot_general equations in the traced program, and how many carry HIGHEST
  (a kernel without products cannot be affected: its rows must agree exactly);
* compile + first call, and the median of ``--repeats`` further calls (``block_until_ready``);
* the output difference against the first mode (max abs over the compared outputs) and, for
  the release batch, the feasible fraction, the QP_FAILED count and the label agreement.

Kernels: the release batch (``solve_release_batch(points, 0.0224, backend="jax",
method="vmap")`` on ``--n-release`` points of the wide conveyor region of
``bench_release.py``: x 0.6-1.2 m, |y| <= 0.6 m, z 0.25 m), throwing-map queries (value +
Jacobian), both arms' grasp kinematics (vmap), an EM fit, the tossable-workspace
log-likelihood, and minimum-speed shooting.

Modes (``--modes``): ``highest`` (the library as shipped, no caller setting), ``default``
(``precision_override("default")``: every kernel at JAX's default, the behaviour before the
kernels stated their precision) and ``caller-highest`` (as shipped, inside the caller's
``jax.default_matmul_precision("highest")``, i.e. ``JAX_DEFAULT_MATMUL_PRECISION=highest``: a
reference in which nothing can be left at the default; its products column shows whether the
shipped kernels miss any). JAX's caches are cleared between modes, so every mode compiles
afresh (``precision_override`` must clear them anyway: the precision is read at trace time).

    python experiments/bench_precision.py --small                 # CPU check (< 3 min)
    python experiments/bench_precision.py                         # GPU: 1e4 release targets
    python experiments/bench_precision.py --modes highest,default,caller-highest --json out.json
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name, timed
from jax import lax

from jaxtoss._precision import dot_precisions, precision_override
from jaxtoss.flight import sector, shooting
from jaxtoss.learning import mixture
from jaxtoss.learning.throwing_map import ThrowingMap
from jaxtoss.planning import release, workspace
from jaxtoss.robot import DualArm, dual_grasp_kinematics

ETA = workspace.BOX_ETA  # the paper's box
HIGHEST = (lax.Precision.HIGHEST, lax.Precision.HIGHEST)
CASES = ("release", "map", "kinematics", "em", "workspace", "shooting")
EM_TOL = 1e-3
"""EM stopping tolerance of the EM case (the library's default)."""

SHOOT_REACH, SHOOT_HALF_ANGLE, SHOOT_ETA_MAX = (0.05, 2.5), 5 * np.pi / 12, 0.3
"""Domain of the shooting case: the throwing map's training domain (reach, cone, eta)."""

WIDE_REGION = ((0.6, 1.2), (-0.6, 0.6), 0.25)
"""x range, y range and z of the release targets (bench_release.py's wide conveyor region)."""


def _parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--small", action="store_true", help="small sizes (CPU check, < 3 min)")
    p.add_argument("--modes", default="highest,default",
                   help="comma-separated: highest, default, caller-highest (first = reference)")
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated of {CASES}")
    p.add_argument("--n-release", type=int, help="release targets (default 10000; small 8)")
    p.add_argument("--n-map", type=int, help="throwing-map queries (default 1e6; small 1e3)")
    p.add_argument("--n-kin", type=int, help="kinematics configurations (1e6; small 1e3)")
    p.add_argument("--n-em", type=int, help="EM points (default 2e5; small 2000)")
    p.add_argument("--em-dim", type=int, default=None, help="EM dimension (7; small 3)")
    p.add_argument("--em-k", type=int, default=None, help="EM components (40; small 4)")
    p.add_argument("--em-iter", type=int, default=None,
                   help="EM max_iterations (100; small 20)")
    p.add_argument("--n-ws", type=int, help="workspace queries (default 1e6; small 1e3)")
    p.add_argument("--n-shoot", type=int, help="shooting targets (default 1e5; small 64)")
    p.add_argument("--repeats", type=int, help="timed calls per row (default 5; small 3)")
    p.add_argument("--json", help="also write the results here")
    args = p.parse_args()
    small = args.small
    defaults = {"n_release": (8, 10_000), "n_map": (1_000, 10**6), "n_kin": (1_000, 10**6),
                "n_em": (2_000, 200_000), "em_dim": (3, 7), "em_k": (4, 40),
                "em_iter": (20, 100), "n_ws": (1_000, 10**6), "n_shoot": (64, 100_000),
                "repeats": (3, 5)}
    for name, (s, big) in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, s if small else big)
    args.modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    args.cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for m in args.modes:
        if m not in ("highest", "default", "caller-highest"):
            p.error(f"--modes: unknown mode {m!r}")
    for c in args.cases:
        if c not in CASES:
            p.error(f"--cases: unknown case {c!r}")
    return args


# --------------------------------------------------------------------------------------------
# Precision modes and the products of a traced program


@contextlib.contextmanager
def _mode(name):
    jax.clear_caches()  # every mode compiles afresh (fair compile times, no stale programs)
    if name == "highest":
        yield
    elif name == "default":
        with precision_override("default"):
            yield
    else:  # caller-highest
        with jax.default_matmul_precision("highest"):
            yield
    jax.clear_caches()


def products(fn, *args):
    """``(HIGHEST, total)`` dot_general equations of ``fn(*args)``'s jaxpr, nested ones included;
    None when the function cannot be traced abstractly (eager checks on values)."""
    try:
        closed = jax.make_jaxpr(fn)(*args)
    except Exception:  # noqa: BLE001 - a count is a nicety, never a reason to stop
        return None
    found = dot_precisions(closed)
    return sum(p == HIGHEST for p in found), len(found)


def _max_abs(a, b, mask=None):
    """Max |a - b| over entries finite in both (and in ``mask``); NaN when there are none."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    if mask is not None:
        ok &= np.broadcast_to(np.asarray(mask).reshape(mask.shape + (1,) * (a.ndim - mask.ndim)),
                              a.shape)
    return float(np.max(np.abs(a - b)[ok])) if ok.any() else float("nan")


def _tree_max_abs(x, y):
    diffs = [_max_abs(a, b) for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y), strict=True)
             if jnp.issubdtype(jnp.asarray(a).dtype, jnp.inexact)]
    diffs = [d for d in diffs if np.isfinite(d)]
    return max(diffs) if diffs else float("nan")


# --------------------------------------------------------------------------------------------
# The kernels: each gives (size, fn, args, trace (fn, args) for the products count, compare)


def _wide_points(n, seed=2):
    rng = np.random.default_rng(seed)
    (x0, x1), (y0, y1), z = WIDE_REGION
    return np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), np.full(n, z)],
                    -1).astype(np.float32)


def case_release(args, q0):
    pts = jnp.asarray(_wide_points(args.n_release))
    qp_failed = int(release.ReleaseStatus.QP_FAILED)

    def fn(p):
        return release.solve_release_batch(p, ETA, q0=q0, backend="jax", method="vmap")

    def notes(out, ref):
        feas, status = np.asarray(out.feasible), np.asarray(out.status)
        text = f"feasible {feas.mean():.3f}, QP_FAILED {int(np.sum(status == qp_failed))}"
        if ref is not None:
            text += f", labels agree {np.mean(feas == np.asarray(ref.feasible)):.3f}"
        return text

    def diff(out, ref):  # release velocity where both modes found a feasible state
        both = np.asarray(out.feasible) & np.asarray(ref.feasible)
        return _max_abs(out.velocity, ref.velocity, both)

    return {"size": len(pts), "fn": fn, "args": (pts,), "notes": notes, "diff": diff,
                "what": "release velocity, both feasible"}


def case_map(args, _q0):
    tm = ThrowingMap.default().astype(jnp.float32)
    rng = np.random.default_rng(1)
    x = sector.sample_sector(jax.random.key(1), args.n_map, tm.reach_range, tm.cone_half_angle)
    e = rng.uniform(*tm.eta_range, args.n_map)
    x, e = jnp.asarray(x, jnp.float32), jnp.asarray(e, jnp.float32)
    fn = jax.jit(lambda x, e: tm.predict_and_jacobian(x, e))
    return {"size": args.n_map, "fn": fn, "args": (x, e), "what": "velocity and Jacobian"}


def case_kinematics(args, _q0):
    robot = DualArm.default()
    rng = np.random.default_rng(3)
    q = rng.uniform(robot.q_min, robot.q_max, (args.n_kin, 14)).astype(np.float32)
    fn = jax.jit(jax.vmap(lambda q: dual_grasp_kinematics(robot, q)))
    return {"size": args.n_kin, "fn": fn, "args": (jnp.asarray(q),),
                "what": "poses, J_e, G_o, J_o, J_c"}


def case_em(args, _q0):
    rng = np.random.default_rng(0)
    k_true, d, n = max(2, args.em_k // 2), args.em_dim, args.n_em
    means = rng.uniform(-3, 3, size=(k_true, d))
    a = rng.normal(size=(k_true, d, d)) * rng.uniform(0.05, 0.5, size=(k_true, 1, 1))
    chol = np.linalg.cholesky(a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(d))
    comp = rng.choice(k_true, size=n, p=rng.dirichlet(np.ones(k_true) * 3))
    x = jnp.asarray(means[comp] + np.einsum("nij,nj->ni", chol[comp], rng.normal(size=(n, d))),
                    jnp.float32)
    key = jax.random.key(0)
    em = mixture.EMConfig(max_iterations=args.em_iter, tol=EM_TOL, n_init=1)

    def fn(x):
        return mixture.fit(x, args.em_k, key, config=em)

    def trace(x):  # the jitted fit without the eager checks (they read values)
        return mixture._fit_jit(x, None, key, args.em_k, em)

    def notes(out, ref):
        info = out[1]
        text = f"mean ll {float(info.log_likelihood):.5f}, {int(info.n_iter)} iterations"
        if ref is not None:
            text += f", d(ll) {float(info.log_likelihood) - float(ref[1].log_likelihood):.2e}"
        return text

    return {"size": n, "fn": fn, "args": (x,), "trace": (trace, (x,)), "notes": notes,
                "diff": lambda out, ref: _tree_max_abs(out[0], ref[0]),
                "what": "weights, means, covariances"}


def case_workspace(args, _q0):
    ws = workspace.TossableWorkspace.default().astype(jnp.float32)
    x = jnp.asarray(workspace.sample_points(args.n_ws, key=jax.random.key(5)), jnp.float32)
    fn = jax.jit(lambda x: ws.log_likelihood(x))
    return {"size": args.n_ws, "fn": fn, "args": (x,), "what": "log-likelihood"}


def case_shooting(args, _q0):
    rng = np.random.default_rng(4)
    x = sector.sample_sector(jax.random.key(4), args.n_shoot, SHOOT_REACH, SHOOT_HALF_ANGLE)
    e = rng.uniform(0.0, SHOOT_ETA_MAX, args.n_shoot)
    x, e = jnp.asarray(x, jnp.float32), jnp.asarray(e, jnp.float32)

    def fn(x, e):
        return shooting.min_speed_release(x, e)

    def notes(out, ref):
        return f"converged {np.mean(np.asarray(out.converged)):.4f}"

    def diff(out, ref):
        both = np.asarray(out.converged) & np.asarray(ref.converged)
        return _max_abs(out.velocity, ref.velocity, both)

    kernel = functools.partial(shooting._min_speed_kernel, config=shooting.ShootingConfig())
    trace = (jax.vmap(kernel), (x, e))  # the kernel without the eager checks
    return {"size": args.n_shoot, "fn": fn, "args": (x, e), "trace": trace, "notes": notes,
            "diff": diff, "what": "release velocity, both converged"}


BUILDERS = {"release": case_release, "map": case_map, "kinematics": case_kinematics, "em": case_em,
                "workspace": case_workspace, "shooting": case_shooting}


# --------------------------------------------------------------------------------------------


def main():
    args = _parse()
    info = {"device": device_name(), "backend": jax.default_backend(), "jax": jax.__version__,
            "cpu": platform.processor() or platform.machine(), "dtype": "float32",
            "modes": args.modes, "date": time.strftime("%Y-%m-%d"),
            "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
            "JAX_DEFAULT_MATMUL_PRECISION": os.environ.get("JAX_DEFAULT_MATMUL_PRECISION", "")}
    print(json.dumps(info))
    t_start = time.perf_counter()
    # One start configuration for every mode, computed accurately up front (the grasp IK is
    # not part of what is compared, and its result is cached by the library).
    # A numpy q0: release caches prepared inputs only for jax arrays, and a cache filled while
    # the products are counted (under make_jaxpr) would hold tracers.
    with jax.default_matmul_precision("highest"):
        q0 = np.asarray(release.default_start(), np.float32)
    cases = {name: BUILDERS[name](args, q0) for name in args.cases}
    ref_out, rows, results = {}, [], []
    for mode in args.modes:
        with _mode(mode):
            for name, c in cases.items():
                fn, fargs = c["fn"], c["args"]
                first, med = timed(fn, *fargs, repeats=args.repeats)
                trace_fn, trace_args = c.get("trace") or (fn, fargs)
                counted = products(trace_fn, *trace_args)
                out = jax.device_get(fn(*fargs))
                ref = ref_out.get(name)
                if ref is None:
                    ref_out[name] = out
                d = (c.get("diff") or _tree_max_abs)(out, ref) if ref is not None else 0.0
                note = c["notes"](out, ref) if "notes" in c else ""
                prod = "?" if counted is None else f"{counted[0]}/{counted[1]}"
                row = {"kernel": name, "size": c["size"], "mode": mode, "products_highest": prod,
                           "first_s": first, "median_s": med, "per_s": c["size"] / med,
                           "max_abs_diff": d, "compared": c["what"], "notes": note}
                results.append(row)
                rows.append(row)
                print(f"  {mode:>14s} {name:>10s}: {med * 1e3:10.3f} ms  (first {first:6.2f} s)"
                      f"  products {prod:>7s}  diff {d:.3g}  {note}", flush=True)
                if name == "release":
                    names = {int(s): s.name for s in release.ReleaseStatus}
                    st = np.asarray(out.status)
                    codes, counts = np.unique(st, return_counts=True)
                    print("                 statuses: " + ", ".join(
                        f"{names.get(int(k), int(k))}={int(v)}" for k, v in zip(codes, counts)))
    print(f"\n{device_name()}, jax {jax.__version__}, float32, "
          f"reference mode {args.modes[0]!r}, {time.perf_counter() - t_start:.0f} s in all\n")
    print("| kernel | size | mode | products at HIGHEST | compile+first (s) | median (s) "
          "| per s | max abs diff | compared | notes |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---|---|")
    for r in rows:
        print(f"| {r['kernel']} | {r['size']} | {r['mode']} | {r['products_highest']} "
              f"| {r['first_s']:.2f} | {r['median_s']:.4g} | {r['per_s']:.3g} "
              f"| {r['max_abs_diff']:.3g} | {r['compared']} | {r['notes']} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"info": info, "rows": results}, f, indent=1)


if __name__ == "__main__":
    main()
