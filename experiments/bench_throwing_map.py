"""Benchmark of the inverse throwing map: jitted predict + Jacobian, single query and batched.

Needs only jax, numpy (and scipy through jax); no Hydra, no matplotlib, no dataset. Loads the
shipped model (``ThrowingMap.default()``, or ``--model file.npz``) and times:

* single query: ``jax.jit`` of ``predict_and_jacobian`` for one point (value (3,) and
  Jacobian (3, 3)), the model closed over (a constant of the compiled program) and passed as
  an argument (a pytree); also the outputs packed into one (12,) array, and ``predict`` alone.
  Median of ``--repeats`` rounds of ``--calls`` calls, in microseconds; compile time apart.
* batched: value + Jacobian over ``(B, 3)`` random domain points for B in ``--batches``
  (default 1e3 .. 1e6 on a CPU, up to 1e7 on a GPU), queries per second (median of the timed
  calls), compile time apart, for both batched kernels in one table: the vmapped single-point
  kernel and the matrix-product kernel (``jaxtoss.learning.gmr_products``), with which of the
  two ``predict_and_jacobian`` takes there and their largest difference.

    python experiments/bench_throwing_map.py            # CPU or GPU, whatever jax picks
    python experiments/bench_throwing_map.py --json out.json --x64
    cd experiments && python bench_throwing_map.py --batches 1e4,1e5,1e6,1e7   # on a GPU
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name, timed, use_x64


def _parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", help="model .npz (default: the shipped asset)")
    p.add_argument("--calls", type=int, default=2000, help="calls per timing round (single)")
    p.add_argument("--repeats", type=int, default=7, help="timing rounds")
    p.add_argument("--batches", help="comma-separated batch sizes")
    p.add_argument("--x64", action="store_true", help="float64 (default float32)")
    p.add_argument("--json", help="also write the results here")
    return p.parse_args()


def _points(tm, n, seed=0, dtype=np.float32):
    from jaxtoss.flight.shooting import sample_sector

    x = sample_sector(jax.random.key(seed), n, tm.reach_range, tm.cone_half_angle, dtype=dtype)
    return np.asarray(x), np.random.default_rng(seed).uniform(*tm.eta_range, n).astype(dtype)


def _single(fn, args, calls, repeats):
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t
    rounds = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            out = fn(*args)
        jax.block_until_ready(out)
        rounds.append((time.perf_counter() - t) / calls * 1e6)
    return {"compile_s": compile_s, "median_us": statistics.median(rounds), "min_us": min(rounds)}


LARGE_BATCH = 10**6
"""Batches from this size on are timed ``LARGE_REPEATS`` times, smaller ones ``REPEATS``."""
LARGE_REPEATS = 5
REPEATS = 10


def _batched(fn, args, n, repeats):
    compile_s, med = timed(fn, *args, repeats=repeats)
    return {"batch": n, "compile_s": compile_s, "median_s": med, "queries_per_s": n / med}


def main():
    args = _parse()
    use_x64(args.x64)
    from jaxtoss.learning.throwing_map import ThrowingMap
    from jaxtoss.learning.throwing_map_queries import (
        _predict_jac_products,
        _predict_jac_single,
        _use_products,
    )

    dtype = np.float64 if args.x64 else np.float32
    tm = ThrowingMap.load(args.model) if args.model else ThrowingMap.default()
    tm = tm.astype(dtype)
    gpu = jax.default_backend() != "cpu"
    info = {"device": device_name(), "backend": jax.default_backend(), "jax": jax.__version__,
            "cpu": platform.processor() or platform.machine(), "dtype": np.dtype(dtype).name,
            "parameterisation": tm.parameterisation, "n_components": tm.n_components}
    print(json.dumps(info))
    x, e = _points(tm, 1, dtype=dtype)
    x1, e1 = jnp.asarray(x[0]), jnp.asarray(e[0])

    single = {
        "predict_and_jacobian, model closed over": jax.jit(
            lambda x, e: tm.predict_and_jacobian(x, e)),
        "predict_and_jacobian, model as argument": jax.jit(
            lambda tm, x, e: tm.predict_and_jacobian(x, e)),
        "predict_and_jacobian packed (12,), closed over": jax.jit(
            lambda x, e: jnp.concatenate([a.reshape(-1) for a in tm.predict_and_jacobian(x, e)])),
        "predict only, closed over": jax.jit(lambda x, e: tm.predict(x, e)),
        "no-op jit (dispatch floor)": jax.jit(lambda x, e: x + e),
    }
    results = {"info": info, "single": {}, "batched": []}
    print(f"\nsingle query ({args.repeats} rounds of {args.calls} calls; median, min in us)")
    for name, fn in single.items():
        a = (tm, x1, e1) if "as argument" in name else (x1, e1)
        r = _single(fn, a, args.calls, args.repeats)
        results["single"][name] = r
        print(f"  {name:52s} {r['median_us']:8.2f} {r['min_us']:8.2f}   "
              f"compile {r['compile_s']:.2f} s")

    sizes = ([int(float(s)) for s in args.batches.split(",")] if args.batches else
             [10**3, 10**4, 10**5, 10**6] + ([10**7] if gpu else []))
    # The two batched kernels side by side: the vmapped single-point kernel and the product
    # kernel (gmr_products); predict_and_jacobian takes the second from PRODUCT_MIN_BATCH
    # queries on, on accelerators only ("shipped" column).
    kernels = {"single": jax.jit(lambda x, e: _predict_jac_single(tm, x, e)),
               "products": jax.jit(lambda x, e: _predict_jac_products(tm, x, e))}
    print("\nbatched predict_and_jacobian, queries/s (median of timed calls): vmapped "
          "single-point kernel vs product kernel")
    print(f"  {'B':>10s} {'single /s':>11s} {'products /s':>11s} {'ratio':>6s} {'single ms':>10s} "
          f"{'prod. ms':>9s} {'compile s':>13s} {'shipped':>8s} {'max |dv|':>9s} "
          f"{'max |dJ|/|J|':>12s}")
    for n in sizes:
        xb, eb = _points(tm, n, seed=1, dtype=dtype)
        xb, eb = jax.device_put(xb), jax.device_put(eb)
        row = {"batch": n, "shipped": "products" if _use_products(xb, eb) else "single"}
        for name, fn in kernels.items():
            row[name] = _batched(fn, (xb, eb), n, LARGE_REPEATS if n >= LARGE_BATCH else REPEATS)
        (v0, j0), (v1, j1) = (kernels[k](xb, eb) for k in kernels)
        row["max_abs_dv"] = float(jnp.max(jnp.abs(v1 - v0)))
        row["max_rel_dj"] = float(jnp.max(jnp.abs(j1 - j0)) / jnp.max(jnp.abs(j0)))
        results["batched"].append(row)
        o, w = row["single"], row["products"]
        print(f"  {n:>10,d} {o['queries_per_s']:11.4g} {w['queries_per_s']:11.4g} "
              f"{w['queries_per_s'] / o['queries_per_s']:6.2f} {o['median_s'] * 1e3:10.3f} "
              f"{w['median_s'] * 1e3:9.3f} {o['compile_s']:6.2f}/{w['compile_s']:<6.2f} "
              f"{row['shipped']:>8s} {row['max_abs_dv']:9.2e} {row['max_rel_dj']:12.2e}",
              flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
