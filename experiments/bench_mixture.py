"""Benchmark of jaxtoss.learning.mixture EM against scikit-learn's GaussianMixture (same process).

Both run EM from the *same* initial parameters (our k-means++ + Lloyd initialisation, passed
to scikit-learn as ``weights_init``, ``means_init`` and ``precisions_init``), with the same K,
data, dtype, ``tol``, ``reg_covar`` and iteration budget (``EMConfig.max_iterations``,
scikit-learn's ``max_iter``); both stop on the change of the mean log-likelihood per sample.
The EM options default to ``jaxtoss.learning.mixture.EMConfig``'s. We report the first call
(compile + run) and a second call (run) apart, iterations, and the mean log-likelihood on the
training and held-out sets; then the time of a BIC sweep
(``select_bic``) over a list of K, first call (with compilation) and second call.

Data: ``--data file.npz`` (``--key`` names the (N, D) array; by default the only array in
the file), else a synthetic mixture of ``--true-k`` random Gaussians of size ``--n`` x
``--dim`` (default 1.3e6 x 7 on a GPU, 2e5 x 7 on the CPU). A held-out fraction
``--heldout`` is split off at random.

    python experiments/bench_mixture.py                   # CPU: 2e5 x 7, K = 50
    python experiments/bench_mixture.py --n 1300000       # the size of the real training set
    python experiments/bench_mixture.py --data train.npz --key data --k 60
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name, use_x64

from jaxtoss.learning.mixture import EMConfig

SYNTHETIC_N_ACCELERATOR = 1_300_000
"""Synthetic points on a GPU: the size of the real throwing-map training set."""
SYNTHETIC_N_CPU = 200_000
"""Synthetic points on a CPU."""
SYNTHETIC_SPREAD = 3.0
"""Synthetic component means are uniform in [-spread, spread] per dimension."""
SYNTHETIC_SCALES = (0.05, 0.5)
"""Range of the synthetic components' scales."""
SYNTHETIC_JITTER = 1e-3
"""Added to the synthetic covariances' diagonals (well conditioned)."""
SYNTHETIC_CONCENTRATION = 3.0
"""Dirichlet concentration of the synthetic weights."""
GMR_LATENCY_CALLS = 1000
"""Calls per GMR latency round (best of ``GMR_LATENCY_ROUNDS``)."""
GMR_LATENCY_ROUNDS = 5


def _parse():
    em = EMConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", help="dataset .npz (else synthetic)")
    p.add_argument("--key", help="array name in --data (default: the only one)")
    p.add_argument("--n", type=int, help=f"synthetic points (default {SYNTHETIC_N_ACCELERATOR:.1e} "
                   f"on a GPU, {SYNTHETIC_N_CPU:.0e} on a CPU)")
    p.add_argument("--dim", type=int, default=7, help="synthetic dimension")
    p.add_argument("--true-k", type=int, default=40, help="synthetic mixture components")
    p.add_argument("--heldout", type=float, default=0.1, help="held-out fraction")
    p.add_argument("--k", type=int, default=50, help="K of the EM comparison")
    p.add_argument("--tol", type=float, default=em.tol)
    p.add_argument("--reg-covar", type=float, default=em.reg_covar)
    p.add_argument("--max-iterations", type=int, default=em.max_iterations)
    p.add_argument("--kmeans-iterations", type=int, default=em.kmeans_iterations)
    p.add_argument("--chunk-size", type=int, default=em.chunk_size)
    p.add_argument("--bic", default="20,30,40", help="BIC candidates, comma separated ('' skips)")
    p.add_argument("--bic-max-iterations", type=int, default=100)
    p.add_argument("--gmr-batch", type=int, default=1_000_000, help="GMR batch (0 skips)")
    p.add_argument("--x64", action="store_true", help="float64 (default float32)")
    p.add_argument("--no-sklearn", action="store_true", help="skip scikit-learn")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the results here")
    return p.parse_args()


def _load(args, dtype):
    if args.data:
        with np.load(args.data) as f:
            key = args.key or (f.files[0] if len(f.files) == 1 else None)
            if key is None or key not in f.files:
                raise SystemExit(f"{args.data}: pass --key, one of {f.files}")
            x = np.asarray(f[key], dtype)
        return x, f"{args.data}[{key}]"
    accelerator = jax.default_backend() != "cpu"
    n = args.n or (SYNTHETIC_N_ACCELERATOR if accelerator else SYNTHETIC_N_CPU)
    rng = np.random.default_rng(args.seed)
    k, d = args.true_k, args.dim
    means = rng.uniform(-SYNTHETIC_SPREAD, SYNTHETIC_SPREAD, size=(k, d))
    a = rng.normal(size=(k, d, d)) * rng.uniform(*SYNTHETIC_SCALES, size=(k, 1, 1))
    chol = np.linalg.cholesky(a @ np.swapaxes(a, -1, -2) + SYNTHETIC_JITTER * np.eye(d))
    comp = rng.choice(k, size=n, p=rng.dirichlet(np.ones(k) * SYNTHETIC_CONCENTRATION))
    x = means[comp] + np.einsum("nij,nj->ni", chol[comp], rng.normal(size=(n, d)))
    return x.astype(dtype), f"synthetic {k}-component mixture"


def _bench_gmr(mx, gmm, args):
    """Latency of one jitted predict + closed-form Jacobian, and batched throughput."""
    d = gmm.means.shape[-1]
    d_in = max(1, d - 3)
    model = mx.condition(gmm, tuple(range(d_in)))
    f = jax.jit(mx.regress_with_jacobian)
    x1 = gmm.means[0, :d_in]
    _, t_first = _timed(lambda: f(model, x1))
    best = np.inf
    for _ in range(GMR_LATENCY_ROUNDS):
        t = time.perf_counter()
        for _ in range(GMR_LATENCY_CALLS):
            out = f(model, x1)
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - t) / GMR_LATENCY_CALLS)
    xb = jax.random.normal(jax.random.key(1), (args.gmr_batch, d_in), gmm.means.dtype)
    xb = xb + gmm.means[0, :d_in]
    _timed(lambda: f(model, xb))
    runs = [_timed(lambda: f(model, xb))[1] for _ in range(3)]
    return dict(d_in=d_in, first_s=t_first, single_us=best * 1e6,
                per_s=args.gmr_batch / min(runs))  # fmt: skip


def _timed(fn):
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t


def main():
    args = _parse()
    use_x64(args.x64)
    from jaxtoss.learning import mixture as mx

    dtype = np.float64 if args.x64 else np.float32
    x, source = _load(args, dtype)
    perm = np.random.default_rng(args.seed + 1).permutation(len(x))
    n_test = int(len(x) * args.heldout)
    test, train = x[perm[:n_test]], x[perm[n_test:]]
    print(f"device: {device_name()}, dtype {np.dtype(dtype).name}")
    print(f"data: {source}, train {train.shape}, held-out {test.shape}, K = {args.k}")

    em = mx.EMConfig(max_iterations=args.max_iterations, tol=args.tol, reg_covar=args.reg_covar,
                     kmeans_iterations=args.kmeans_iterations, chunk_size=args.chunk_size)
    key = jax.random.key(args.seed)
    train_j, test_j = jnp.asarray(train), jnp.asarray(test)
    init, t_init1 = _timed(lambda: mx.initialize(train_j, args.k, key, config=em))
    init, t_init2 = _timed(lambda: mx.initialize(train_j, args.k, key, config=em))
    (gmm, info), t_em1 = _timed(lambda: mx.fit_from(train_j, init, config=em))
    (gmm, info), t_em2 = _timed(lambda: mx.fit_from(train_j, init, config=em))
    ours = dict(
        first_s=t_em1,
        run_s=t_em2,
        n_iter=int(info.n_iter),
        converged=bool(info.converged),
        ll_train=float(np.mean(np.asarray(mx.log_prob(gmm, train_j), np.float64))),
        ll_test=float(np.mean(np.asarray(mx.log_prob(gmm, test_j), np.float64))),
    )
    rows = [("jaxtoss init (k-means++ + Lloyd)", t_init1, t_init2, "", "", "")]
    rows.append(("jaxtoss EM (fit_from)", ours["first_s"], ours["run_s"], ours["n_iter"],
                 ours["ll_train"], ours["ll_test"]))  # fmt: skip

    sk = None
    if not args.no_sklearn:
        from sklearn.mixture import GaussianMixture

        w0, m0, c0 = (np.asarray(a, np.float64) for a in init)
        p0 = np.linalg.inv(c0)
        p0 = 0.5 * (p0 + np.swapaxes(p0, -1, -2))
        model = GaussianMixture(
            args.k,
            covariance_type="full",
            init_params="random_from_data",  # overridden by the three *_init below
            weights_init=w0 / w0.sum(),
            means_init=m0,
            precisions_init=p0,
            random_state=args.seed,
            tol=em.tol,
            reg_covar=em.reg_covar,
            max_iter=em.max_iterations,
        )
        t = time.perf_counter()
        model.fit(train)
        t_sk = time.perf_counter() - t
        sk = dict(
            run_s=t_sk,
            n_iter=int(model.n_iter_),
            converged=bool(model.converged_),
            ll_train=float(model.score(train)),
            ll_test=float(model.score(test)),
        )
        rows.append(("sklearn GaussianMixture (same init)", t_sk, t_sk, sk["n_iter"],
                     sk["ll_train"], sk["ll_test"]))  # fmt: skip

    (_, fit_info), t_fit1 = _timed(lambda: mx.fit(train_j, args.k, key, config=em))
    (_, fit_info), t_fit2 = _timed(lambda: mx.fit(train_j, args.k, key, config=em))
    rows.append(("jaxtoss fit (init + EM)", t_fit1, t_fit2, int(fit_info.n_iter),
                 float(fit_info.log_likelihood), ""))  # fmt: skip

    bic = None
    cands = [int(k) for k in args.bic.split(",") if k.strip()]
    if cands:
        bic_em = dataclasses.replace(em, max_iterations=args.bic_max_iterations)
        (_, res), t_b1 = _timed(lambda: mx.select_bic(train_j, cands, key, config=bic_em))
        (_, res), t_b2 = _timed(lambda: mx.select_bic(train_j, cands, key, config=bic_em))
        bic = dict(candidates=cands, bic=res.bic.tolist(), best=cands[res.best_index],
                   first_s=t_b1, second_s=t_b2)  # fmt: skip
        rows.append((f"jaxtoss select_bic K in {cands}", t_b1, t_b2, "", "", ""))

    gmr = _bench_gmr(mx, gmm, args) if args.gmr_batch else None
    if gmr:
        rows.append((f"GMR single query, D_in={gmr['d_in']} (us)", gmr["first_s"],
                     gmr["single_us"], "", "", ""))  # fmt: skip
        rows.append((f"GMR batch {args.gmr_batch} (queries/s)", float("nan"), gmr["per_s"], "", "",
                     ""))

    print()
    print(f"first s: first call (compile + run); run: a second call (best of "
          f"{GMR_LATENCY_ROUNDS} for GMR)")
    print(f"{'what':42s} {'first s':>10s} {'run':>9s} {'iters':>6s} "
          f"{'ll/pt train':>12s} {'ll/pt test':>11s}")  # fmt: skip
    for name, comp, run, it, lltr, llte in rows:
        fmt = lambda v: f"{v:.5f}" if isinstance(v, float) else str(v)  # noqa: E731
        print(f"{name:42s} {comp:10.2f} {run:9.4g} {it!s:>6s} {fmt(lltr):>12s} {fmt(llte):>11s}")
    if sk:
        per_iteration = sk["run_s"] / sk["n_iter"] / (ours["run_s"] / ours["n_iter"])
        print(f"\nEM speed-up vs sklearn (run time, same process): "
              f"{sk['run_s'] / ours['run_s']:.1f}x; per iteration {per_iteration:.1f}x; "
              f"held-out ll difference (ours - sklearn): {ours['ll_test'] - sk['ll_test']:+.2e}")
    if bic:
        print(f"BIC: best K = {bic['best']}; " + ", ".join(
            f"K={k}: {b:.6g}" for k, b in zip(cands, bic["bic"], strict=True)))  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": device_name(), "source": source, "n_train": len(train),
                       "k": args.k, "ours": ours, "sklearn": sk, "bic": bic, "gmr": gmr}, f,
                      indent=2)


if __name__ == "__main__":
    main()
