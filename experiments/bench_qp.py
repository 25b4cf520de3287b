"""Timing of jaxtoss.planning.qp: jitted single-solve latency per backend, batched throughput.

QPs shaped like the release-state SQP's: n = 14 joint accelerations, m = 12 grasp rows of
rank 6, box bounds. Compile time (first call) and run time (median of repeats) are reported
apart. The Clarabel column is skipped where clarabel is not installed (e.g. a GPU machine).

    python experiments/bench_qp.py [--x64] [--batches 1000 10000 100000] [--repeats 200]
"""

from __future__ import annotations

import argparse
import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name, timed, use_x64

N, M, RANK = 14, 12, 6
"""The release SQP's QP: 14 joint accelerations, 12 grasp rows J_c of rank 6."""

BOX = 1.0
"""Box bounds +-BOX on every variable; the feasible point is drawn inside half of it."""

REGULARISATION = 1e-3
"""Added to the Hessian's diagonal (the SQP's damping makes its P strictly convex)."""


def make_qps(count, n=N, m=M, rank=RANK, seed=0):
    """A batch of feasible SQP-shaped QPs as numpy arrays (leading dim ``count``)."""
    from jaxtoss.planning import qp as Q

    rng = np.random.default_rng(seed)
    J = rng.standard_normal((count, 6, n))
    P = 2 * np.einsum("bki,bkj->bij", J, J) + REGULARISATION * np.eye(n)
    q = -2 * np.einsum("bki,bk->bi", J, rng.standard_normal((count, 6)))
    A = rng.standard_normal((count, m, rank)) @ rng.standard_normal((count, rank, n))
    x0 = rng.uniform(-0.5 * BOX, 0.5 * BOX, (count, n))
    b = np.einsum("bij,bj->bi", A, x0)
    lo, hi = -BOX * np.ones((count, n)), BOX * np.ones((count, n))
    z = np.zeros((count, 0, n))
    e = np.zeros((count, 0))
    return Q.QP(P, q, A, b, lo, hi, z, e, e)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--x64", action="store_true", help="float64 (default float32)")
    ap.add_argument("--batches", type=int, nargs="*", default=[1000, 10000, 100000])
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args(argv)
    use_x64(args.x64)
    from jaxtoss.planning import qp as Q

    dtype = jnp.float64 if args.x64 else jnp.float32
    print(f"device: {device_name()}, dtype: {jnp.dtype(dtype).name}")
    one = jax.tree.map(lambda a: jnp.asarray(a[0], dtype), make_qps(1))
    backends = ["jax"] + (["clarabel"] if importlib.util.find_spec("clarabel") else [])
    print("| backend | compile (s) | median single solve (us) | iterations | status |")
    print("|---|---|---|---|---|")
    for backend in backends:
        f = jax.jit(lambda qp, b=backend: Q.solve(qp, backend=b))
        c, t = timed(f, one, repeats=args.repeats)
        sol = f(one)
        print(f"| {backend} | {c:.2f} | {t * 1e6:.0f} | {int(sol.iterations)} | "
              f"{Q.QPStatus(int(sol.status)).name} |")
    if "clarabel" not in backends:
        print("| clarabel | - | skipped (not installed) | - | - |")
    print()
    print("| batch (jax backend, vmap) | compile (s) | median time (s) | solves/s | converged |")
    print("|---|---|---|---|---|")
    f = jax.jit(jax.vmap(Q.solve))
    for count in args.batches:
        batch = jax.tree.map(lambda a: jnp.asarray(a, dtype), make_qps(count, seed=count))
        c, t = timed(f, batch, repeats=max(3, min(args.repeats, 20)))
        ok = float(jnp.mean(f(batch).converged))
        print(f"| {count} | {c:.2f} | {t:.4f} | {count / t:.3g} | {ok:.4f} |")


if __name__ == "__main__":
    main()
