"""Benchmark of the tossable workspace (Sec. 5): labelling, GMM fit, likelihood queries, accuracy.

Needs only jax and numpy (no Hydra, no mujoco, no matplotlib). Rows of the markdown table:

* labelling: ``workspace.label`` with ``release.solve_release_batch`` (jax backend, default
  ``ReleaseConfig``) over ``--label`` sector points in chunks of ``--chunk``; the first chunk
  (compilation included) apart from the compiled run's rate in points/s, and the time 1e5 points
  would take at that rate (the issue's target: <= 60 s on one GPU).
* GMM fit with the BIC sweep: ``fit_workspace`` over the ``--candidates`` on ``--fit-n``
  feasible points: the feasible training points of ``--dataset`` when given, else samples of
  the model's own GMM (a stand-in of the size of the shipped model's feasible training set,
  ``FIT_N``). First call (compiles included) and second call (target: <= 30 s).
* likelihood queries: jitted ``is_tossable`` and ``likelihood`` over ``--queries`` points
  (default 1e6 on a CPU, 1e7 on a GPU; target >= 1e8 per second on a GPU), median of timed
  calls; a single jitted ``is_tossable`` of one (3,) point (latency: the median of ``--calls``
  calls, each waited for; the workspace passed as an argument).
* recall / precision / AUC of the model (``--model`` or the shipped one) against the
  held-out labels of ``--dataset`` (``labels.npz`` of ``experiments/make_workspace.py``;
  target: recall >= 0.99, precision >= 0.9).

    python experiments/bench_workspace.py --label 256 --dataset data/workspace/labels.npz
    python experiments/bench_workspace.py --label 100000 --chunk 100000 --queries 1e7  # GPU
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name, timed, use_x64

LABEL_KEY, QUERY_KEY, GMM_SAMPLE_KEY = 12345, 99, 7
"""Seeds of the keys of the labelled points, the query points and the GMM stand-in data."""

FIT_N = 24_000
"""Default points of the fit row: about the shipped model's feasible training points
(docs/workspace.md)."""


def _parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--label", type=int, default=256, help="points to label (0: skip)")
    p.add_argument("--chunk", type=int, default=128, help="points per solver call")
    p.add_argument("--fit-n", type=int, default=FIT_N,
                   help="feasible points of the fit row (at most those of --dataset)")
    p.add_argument("--candidates", default=None,
                   help="comma-separated K candidates (default workspace.N_COMPONENTS)")
    p.add_argument("--n-init", type=int, default=2, help="k-means++ restarts per K")
    p.add_argument("--queries", type=float, default=None, help="batch of the query rows")
    p.add_argument("--calls", type=int, default=500, help="timed single-query calls")
    p.add_argument("--dataset", help="labels.npz with a held-out split")
    p.add_argument("--model", help="workspace .npz (default: the shipped asset)")
    p.add_argument("--x64", action="store_true", help="float64 (default float32)")
    p.add_argument("--json", help="also write the results here")
    return p.parse_args()


def main():
    args = _parse()
    use_x64(args.x64)
    from jaxtoss.learning import mixture
    from jaxtoss.planning import workspace as W

    gpu = jax.default_backend() != "cpu"
    dtype = np.float64 if args.x64 else np.float32
    ws = W.TossableWorkspace.load(args.model) if args.model else W.TossableWorkspace.default()
    ws = ws.astype(dtype)
    info = {"device": device_name(), "backend": jax.default_backend(), "jax": jax.__version__,
            "cpu": platform.processor() or platform.machine(), "dtype": np.dtype(dtype).name,
            "n_components": ws.n_components, "date": time.strftime("%Y-%m-%d")}
    print(json.dumps(info), flush=True)
    data = W.load_labels(args.dataset)[0] if args.dataset else None
    rows, results = [], {"info": info}

    if args.label:
        x = W.sample_points(args.label, key=jax.random.key(LABEL_KEY))
        chunk = min(args.chunk, args.label)
        t0 = time.perf_counter()  # one chunk: compilation and its solve
        W.label(x[:chunk], float(ws.eta), chunk_size=chunk, progress=None)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        lab = W.label(x, float(ws.eta), chunk_size=chunk, progress=None)
        steady = time.perf_counter() - t0
        rate = args.label / steady
        results["label"] = {"n": args.label, "chunk": chunk, "first_chunk_s": first,
                            "steady_s": steady, "points_per_s": rate,
                            "feasible": float(lab.feasible.mean()), "t_1e5_s": 1e5 / rate}
        rows.append(((f"labelling, {args.label} points, chunks of {chunk} "
                     f"(feasible {lab.feasible.mean():.3f})"), f"{first:.1f}",
                     f"{steady:.2f}", f"{rate:,.1f} points/s; 1e5 points: {1e5 / rate:,.0f} s"))

    cands = (tuple(int(k) for k in args.candidates.split(",")) if args.candidates
             else W.N_COMPONENTS)
    if data is not None:
        train = ~data.heldout & data.feasible
        fit_x = data.points[train][:args.fit_n]
        source = "dataset's feasible training points"
    else:
        fit_x = np.asarray(mixture.sample(ws.gmm, jax.random.key(GMM_SAMPLE_KEY), args.fit_n))
        source = "samples of the model's GMM"
    feas = np.ones(len(fit_x), bool)
    em = mixture.EMConfig(n_init=args.n_init)

    def fit():
        return W.fit_workspace(fit_x, feas, key=jax.random.key(0), eta=float(ws.eta),
                               n_components=cands, em_config=em)

    t0 = time.perf_counter()
    fitted, res = fit()
    fit_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit()
    fit_second = time.perf_counter() - t0
    results["fit"] = {"n": len(fit_x), "candidates": cands, "first_s": fit_first,
                      "second_s": fit_second, "chosen_k": fitted.n_components,
                      "bic": [float(b) for b in res.bic]}
    rows.append(((f"GMM fit + BIC over K in {{{','.join(map(str, cands))}}}, n_init {args.n_init}, "
                 f"{len(fit_x)} points ({source}); chose K = {fitted.n_components}"),
                 f"{fit_first:.1f}", f"{fit_second:.1f}", ""))

    n_q = int(args.queries or (1e7 if gpu else 1e6))
    xq = jax.device_put(W.sample_points(n_q, key=jax.random.key(QUERY_KEY)).astype(dtype))
    for name, fn in (("is_tossable", jax.jit(lambda w, p: w.is_tossable(p))),
                     ("likelihood", jax.jit(lambda w, p: w.likelihood(p)))):
        first, med = timed(fn, ws, xq, repeats=5)
        results[f"batched_{name}"] = {"n": n_q, "first_s": first, "median_s": med,
                                      "queries_per_s": n_q / med}
        rows.append((f"{name}, batch of {n_q:,}", f"{first:.2f}", f"{med:.4f}",
                     f"{n_q / med:.3g} queries/s"))
    one = jax.jit(lambda w, p: w.is_tossable(p))
    p1 = jnp.asarray(xq[0])
    compile_s, lat = timed(one, ws, p1, repeats=args.calls)  # each call waited for
    results["single"] = {"compile_s": compile_s, "median_s": lat}
    rows.append(("is_tossable, one (3,) point, jitted, workspace as argument",
                 f"{compile_s:.2f}", f"{lat * 1e6:.1f} us", ""))

    if data is not None:
        h = data.heldout
        m = W.evaluate(ws, data.points[h], data.feasible[h])
        results["heldout"] = m
        def fmt(v):
            return "n/a" if v is None else f"{v:.4f}"

        rows.append(((f"held-out labels of {args.dataset}: {m['n']} points, "
                     f"{m['n_feasible']} feasible"), "", "",
                     (f"recall {fmt(m['recall'])}, precision {fmt(m['precision'])}, "
                     f"AUC {fmt(m['auc'])}")))

    print(f"\n{info['date']}, {info['device']} ({info['backend']}), jax {info['jax']}, "
          f"{info['dtype']}, workspace K = {ws.n_components}\n")
    print("| what | first call (s) | run | result |")
    print("|---|---:|---:|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1, default=float)


if __name__ == "__main__":
    main()
