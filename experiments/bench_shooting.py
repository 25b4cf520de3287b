"""Benchmark: batched minimum-speed shooting vs what a user would write instead.

Baseline (same process, same machine): the same TPBVPs solved one at a time with
``scipy.integrate.solve_ivp`` (DOP853, terminal events) and a scalar root finder (``brentq``)
inside a bounded scalar minimisation over the angle (``tests/scipy_reference.py``).

Rows: scipy one-at-a-time; jaxtoss ``min_speed_release`` (Newton, batched); the paper's
two-stage method (batched); with ``--full``, the whole 1e5 x 20 training set in chunks, with the
converged fraction, and the achieved fraction of the device's fp32 rate from an operation count
(XLA's cost analysis of one RK4 step with the solver's tangents, times steps and iterations).

    python experiments/bench_shooting.py                 # CPU quick table
    python experiments/bench_shooting.py --full          # + the 2e6-solution set (GPU)

The points are drawn from the dataset's domain (``jaxtoss.flight.dataset.Domain``); ``--full``
takes its sizes from the dataset app's configuration (``configs/dataset.yaml``, composed).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name, timed

from jaxtoss.flight import projectile, shooting
from jaxtoss.flight.dataset import Domain

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))

# fp32 non-tensor-core peak (TFLOP/s) by device kind, from the vendors' datasheets.
FP32_PEAK = {"H100": 67.0, "H200": 67.0}

COST_ETA = 0.1
"""eta of the RK4 step whose operations are counted (the count does not depend on it)."""


def domain(n, seed):
    """(n, 3) float32 points of the dataset's domain and (n,) eta uniform in its range."""
    d = Domain()
    x = np.asarray(d.sample(jax.random.key(seed), n, dtype=np.float32))
    eta = np.random.default_rng(seed).uniform(*d.eta_range, n).astype(np.float32)
    return x, eta


def flops_per_solution(mean_iterations, step=projectile.DEFAULT_STEP,
                       max_time=projectile.DEFAULT_MAX_TIME):
    """Operation count: scan steps x (flops of one RK4 step with the Newton solver's tangents)."""
    n_steps = math.ceil(max_time / step)
    s = jnp.ones((2, 2), jnp.float32)

    def with_tangents(p):  # the second-order forward tangents the Newton iteration carries
        def f(p):
            return projectile.rk4_step(s * p[0] + p[1], COST_ETA, step)[0, 1]

        def slope(p):
            return jax.jvp(f, (p,), (jnp.array([0.0, 1.0]),))

        return jax.jacfwd(slope)(p)

    def cost(fn, *args):
        c = jax.jit(fn).lower(*args).compile().cost_analysis()
        c = c[0] if isinstance(c, (list, tuple)) else c
        return float(c.get("flops", 0.0))

    p = jnp.ones(2, jnp.float32)
    per_iter = n_steps * cost(with_tangents, p)
    plain = n_steps * cost(lambda p: projectile.rk4_step(s * p[0] + p[1], COST_ETA, step), p)
    return (mean_iterations + 1) * per_iter + plain  # + 1: the derivatives of the last iterate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scipy", type=int, default=4, help="problems for the scipy baseline")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--full", action="store_true", help="also the 1e5 x 20 training set")
    ap.add_argument("--chunk", type=int, default=1 << 17)
    args = ap.parse_args()
    import scipy_reference as ref

    dev = device_name()
    print(f"device: {dev}, jax {jax.__version__}")
    rows = []
    x, eta = domain(args.batch, 0)

    t0 = time.perf_counter()
    for i in range(args.scipy):
        ref.min_speed_release(x[i].astype(float), float(eta[i]))
    t_scipy = (time.perf_counter() - t0) / args.scipy
    rows.append(("scipy solve_ivp+brentq, one at a time", 1, None, t_scipy, 1.0 / t_scipy))

    one = jax.jit(lambda x, e: shooting.min_speed_release(x, e))
    c1, r1 = timed(one, x[:1], eta[:1], repeats=5)
    rows.append(("jaxtoss min_speed_release, single", 1, c1, r1, 1.0 / r1))
    first, run = timed(one, x, eta, repeats=3)
    res = one(x, eta)
    rows.append(("jaxtoss min_speed_release, batch", args.batch, first, run, args.batch / run))
    two = jax.jit(lambda x, e: shooting.two_stage_release(x, e))
    f2, r2 = timed(two, x, eta, repeats=1)
    base = two(x, eta)
    rows.append(("paper two-stage (batched)", args.batch, f2, r2, args.batch / r2))

    ok = np.asarray(res.converged)
    ok2 = np.asarray(base.converged) & ok
    excess = np.asarray(base.speed)[ok2] / np.asarray(res.speed)[ok2] - 1
    print(f"\nNewton: converged {ok.mean():.5f}, iterations mean "
          f"{np.asarray(res.iterations).mean():.2f} max {np.asarray(res.iterations).max()}, "
          f"max landing error (converged) {np.max(np.asarray(res.landing_error)[ok]):.2e} m")
    print(f"two-stage: converged {np.asarray(base.converged).mean():.4f}; excess speed over "
          f"the minimum: median {np.median(excess):.2e}, max {excess.max():.2e}")

    if args.full:
        from hydra import compose, initialize_config_module

        from jaxtoss import config

        config.register()
        with initialize_config_module("jaxtoss.configs", version_base="1.3"):
            cfg = compose("dataset")
        dom = config.build(Domain, cfg.domain, where="domain")
        pos = np.asarray(dom.sample(jax.random.key(cfg.seed), int(cfg.n_positions)))
        etas = dom.etas(int(cfg.eta.count))
        xs = np.repeat(pos[None], len(etas), 0).reshape(-1, 3).astype(np.float32)
        es = np.repeat(etas, len(pos)).astype(np.float32)
        n = len(es)
        jax.block_until_ready(one(xs[:args.chunk], es[:args.chunk]))  # compile
        t0 = time.perf_counter()
        conv, its, errs = [], [], []
        for s in range(0, n, args.chunk):
            r = one(xs[s:s + args.chunk], es[s:s + args.chunk])
            conv.append(r.converged)
            its.append(r.iterations)
            errs.append(r.landing_error)
        conv, its = np.concatenate(jax.device_get(conv)), np.concatenate(jax.device_get(its))
        errs = np.concatenate(jax.device_get(errs))
        t_full = time.perf_counter() - t0
        rows.append((f"full set {len(pos)} x {len(etas)}", n, None, t_full, n / t_full))
        flops = flops_per_solution(float(its.mean()))
        rate = flops * n / t_full / 1e12
        peak = next((v for k, v in FP32_PEAK.items() if k in dev), None)
        print(f"\nfull set: {n} solutions in {t_full:.2f} s, converged {conv.mean():.5f}, "
              f"landing error max (converged) {np.max(errs[conv]):.2e} m (<= 1e-3 m: "
              f"{np.mean(errs[conv] <= 1e-3):.5f}), iterations mean {its.mean():.2f}")
        print(f"operations: {flops / 1e6:.2f} MFLOP per solution, {rate:.2f} TFLOP/s achieved"
              + (f" = {100 * rate / peak:.1f}% of the {peak} TFLOP/s fp32 peak" if peak else ""))

    print("\n| method | batch | compile+first (s) | run (s) | solutions/s | vs scipy |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, b, c, r, rate in rows:
        cs = "" if c is None else f"{c:.2f}"
        print(f"| {name} | {b} | {cs} | {r:.4g} | {rate:,.1f} | {rate * t_scipy:,.0f}x |")


if __name__ == "__main__":
    main()
