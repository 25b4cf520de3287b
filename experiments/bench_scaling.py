"""Scaling curves: throughput of each batched kernel against batch size, on the default device.

Kernels (each the library's batched entry point, jitted, float32, HIGHEST matmul precision as
the library sets it):

* ``shooting``: ``min_speed_release`` (Newton on the envelope, verified), points of the
  training domain;
* ``map``: ``ThrowingMap.predict_and_jacobian`` (value and Jacobian, Eq. 9, 44-51);
* ``kinematics``: ``dual_tool_kinematics`` of both arms (poses and Jacobians), vmapped;
* ``release``: ``solve_release_batch`` (Algorithm 1 with the grasp closure), conveyor
  targets; the workspace labelling runs this same kernel per chunk (``workspace.label``), so
  its curve is the labelling curve;
* ``em``: one EM fit (``learning.em.fit``, K = 40, D = 7, a fixed 20 iterations: tol 0),
  throughput in points x iterations per second;
* ``episodes``: kinematic closed-loop episodes (``sim.simulate``, the default scenario), in
  episodes per second.

The release and episode batches use each front's default ``method`` for the device (on a
GPU ``queue`` for the release, ``vmap`` for the episodes; a loop / ``lax.map`` on a CPU,
where each member stops when done). The GPU curves of docs/scaling_gpu.json (2026-12-21)
ran the release vmapped, before the queue became its default.

For each kernel the batch grows by 10x from 1 (100 for EM) up to ``--max`` (default 1e7 on a
GPU, 1e5 on a CPU, smaller for the slow kernels: ``--max-<kernel>``) and stops early once a
call takes longer than ``--cap`` seconds. Each size reports the median of ``--repeats`` calls
after one compiling call. With XLA's cost analysis of the compiled program (flops and bytes
of one pass of its loop bodies: a lower bound where loops iterate) the largest batch also
gets its achieved flop rate and memory traffic, as a fraction of ``--peak-flops`` and
``--peak-bandwidth`` (default: the H100 SXM's 67 TFLOP/s fp32 and 3.35 TB/s; 4.8 TB/s on an
H200). The JSON file is written after every size; a run given an existing file of the same
device skips the kernels it holds (a cut-short run resumes).

    python experiments/bench_scaling.py --json scaling.json      # this device (resumes)
    python experiments/bench_scaling.py --plot cpu.json gpu.json  # docs/figures/scaling.png
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import ROOT, device_name

KERNELS = ("shooting", "map", "kinematics", "release", "em", "episodes")
DEFAULT_MAX_GPU = {"shooting": 10**7, "map": 10**7, "kinematics": 10**7, "release": 10**5,
                   "em": 10**7, "episodes": 10**4}
DEFAULT_MAX_CPU = {"shooting": 10**5, "map": 10**6, "kinematics": 10**6, "release": 10**3,
                   "em": 10**6, "episodes": 10**2}
EM_ITERATIONS = 20
EM_K = 40


def _shooting(n, rng):
    from jaxtoss.flight import shooting

    x = rng.uniform([0.4, -0.8, -0.5], [2.5, 0.8, 0.8], (n, 3)).astype(np.float32)
    eta = rng.uniform(0.0, 0.12, n).astype(np.float32)
    x, eta = jnp.asarray(x), jnp.asarray(eta)
    return (lambda: shooting.min_speed_release(x, eta).speed), None


def _map(n, rng):
    from jaxtoss.flight.sector import sample_sector
    from jaxtoss.learning.throwing_map import ThrowingMap

    tm = ThrowingMap.default().astype(jnp.float32)
    x = sample_sector(jax.random.key(int(rng.integers(1 << 30))), n, tm.reach_range,
                      tm.cone_half_angle, dtype=jnp.float32)
    eta = jnp.asarray(rng.uniform(*tm.eta_range, n).astype(np.float32))
    fn = jax.jit(lambda tm, x, e: tm.predict_and_jacobian(x, e))
    return (lambda: fn(tm, x, eta)), (fn, (tm, x, eta))


def _kinematics(n, rng):
    from jaxtoss.robot import DualArm, dual_tool_kinematics

    robot = DualArm.default()
    q = jnp.asarray(rng.uniform(-1.0, 1.0, (n, 14)).astype(np.float32))
    fn = jax.jit(jax.vmap(lambda q: dual_tool_kinematics(robot, q)))
    return (lambda: fn(q)), (fn, (q,))


def _release(n, rng):
    from jaxtoss.planning import release

    x = rng.uniform([0.6, -0.4, 0.0], [0.95, 0.4, 0.3], (n, 3)).astype(np.float32)
    x = jnp.asarray(x)
    return (lambda: release.solve_release_batch(x, 0.1).status), None


def _em(n, rng):
    from jaxtoss.learning import em

    centers = rng.uniform(-3, 3, (EM_K, 7))
    data = (centers[rng.integers(0, EM_K, n)] + rng.normal(0, 0.3, (n, 7))).astype(np.float32)
    data = jnp.asarray(data)
    cfg = em.EMConfig(max_iterations=EM_ITERATIONS, tol=0.0)
    key = jax.random.key(0)
    return (lambda: em.fit(data, EM_K, key, config=cfg)[0].means), None


def _episodes(n, rng):
    from jaxtoss import sim

    scenario = sim.Scenario()
    models = sim.prepare_models(scenario)
    key = jax.random.key(int(rng.integers(1 << 30)))
    return (lambda: sim.simulate(scenario, n_episodes=n, key=key, models=models).status), None


MAKERS = {"shooting": _shooting, "map": _map, "kinematics": _kinematics, "release": _release,
          "em": _em, "episodes": _episodes}
UNIT = {"em": "points x iterations / s", "episodes": "episodes / s"}


def _time(call, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(call())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        runs.append(time.perf_counter() - t0)
    return first, statistics.median(runs)


def _cost(spec, seconds):
    """Achieved flop/s and bytes/s of a compiled call from XLA's cost analysis (or None)."""
    if spec is None:
        return None
    fn, args = spec
    try:
        cost = fn.lower(*args).compile().cost_analysis()
        if isinstance(cost, list):
            cost = cost[0]
        return {"flops_per_s": float(cost.get("flops", 0.0)) / seconds,
                "bytes_per_s": float(cost.get("bytes accessed", 0.0)) / seconds}
    except Exception as err:  # noqa: BLE001 (not every backend reports costs)
        print(f"  cost analysis unavailable: {type(err).__name__}")
        return None


def run(kernels, max_sizes, cap, repeats, seed=0, out=None, save=None):
    """Measure each kernel in turn; ``out`` (an earlier result of this device) is extended and
    its completed kernels skipped, and ``save(out)`` is called after every size, so a run cut
    short keeps what it measured and a re-run with the same file resumes (a kernel cut short
    is measured again)."""
    rng = np.random.default_rng(seed)
    out = out or {"device": device_name(), "jax": jax.__version__,
                  "date": time.strftime("%Y-%m-%d"), "kernels": {}}
    for name in kernels:
        if out["kernels"].get(name, {}).get("complete", True) and name in out["kernels"]:
            print(f"{name}: measured before, skipped")
            continue
        rows, n = [], 100 if name == "em" else 1
        spec = None
        entry = {"rows": rows, "unit": UNIT.get(name, "per s"), "complete": False}
        out["kernels"][name] = entry
        while n <= max_sizes[name]:
            try:
                call, spec_n = MAKERS[name](n, rng)
                first, t = _time(call, repeats if n < 10**6 else max(1, repeats // 2))
            except (RuntimeError, MemoryError) as err:  # out of memory
                print(f"{name} {n}: skipped ({type(err).__name__}: {str(err)[:80]})")
                break
            scale = n * EM_ITERATIONS if name == "em" else n
            rows.append({"n": n, "seconds": t, "compile_s": first - t, "rate": scale / t})
            spec = (spec_n, t)
            print(f"{name:10s} n={n:>9d}  {t * 1e3:10.3f} ms  {scale / t:12.4g} "
                  f"{UNIT.get(name, 'per s')}", flush=True)
            if save is not None:
                save(out)
            if t > cap:
                break
            n *= 10
        entry["complete"] = True
        if spec is not None and spec[0] is not None:
            entry["cost"] = _cost(*spec)
        if save is not None:
            save(out)
    return out


def table(result, peak_flops, peak_bw):
    print(f"\n# {result['device']}, jax {result['jax']}, {result['date']}")
    print("| kernel | unit | " + " | ".join(f"1e{k}" for k in range(8)) + " | saturates at |")
    print("|---|---|" + "---:|" * 8 + "---|")
    for name, e in result["kernels"].items():
        by = {int(round(math.log10(r["n"]))): r["rate"] for r in e["rows"]}
        cells = [f"{by[k]:.3g}" if k in by else "" for k in range(8)]
        rates = [r["rate"] for r in e["rows"]]
        best = max(rates) if rates else float("nan")
        sat = next((r["n"] for r in e["rows"] if r["rate"] >= 0.8 * best), None)
        print(f"| {name} | {e['unit']} | " + " | ".join(cells) + f" | {sat or ''} |")
    for name, e in result["kernels"].items():
        c = e.get("cost")
        if c:
            flops, bw = c["flops_per_s"], c["bytes_per_s"]
            print(f"{name}: {flops / 1e12:.3g} TFLOP/s ({flops / peak_flops:.1%} of peak), "
                  f"{bw / 1e9:.3g} GB/s "
                  f"({bw / peak_bw:.1%} of peak) at the largest batch "
                  "(one pass of each loop body: a lower bound)")


def plot(paths, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = [json.loads(pathlib.Path(p).read_text()) for p in paths]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for ax, name in zip(axes.ravel(), KERNELS):
        for res, style in zip(results, ("o-", "s--", "^:")):
            e = res["kernels"].get(name)
            if not e or not e["rows"]:
                continue
            n = [r["n"] for r in e["rows"]]
            ax.loglog(n, [r["rate"] for r in e["rows"]], style, label=res["device"])
        ax.set_title(name)
        ax.set_xlabel("batch size")
        ax.set_ylabel(UNIT.get(name, "per s"))
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("jaxtoss: throughput against batch size")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--kernels", default=",".join(KERNELS))
    p.add_argument("--max", type=float, help="largest batch for every kernel")
    for k in KERNELS:
        p.add_argument(f"--max-{k}", type=float)
    p.add_argument("--cap", type=float, default=20.0, help="stop growing past this call time")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--peak-flops", type=float, default=67e12)
    p.add_argument("--peak-bandwidth", type=float,
                   help="default: 4.8e12 on an H200, else the H100 SXM's 3.35e12")
    p.add_argument("--json", help="write the results here")
    p.add_argument("--plot", nargs="+", help="plot these result files instead of running")
    p.add_argument("--out", default=str(ROOT / "docs" / "figures" / "scaling.png"))
    a = p.parse_args()
    if a.plot:
        plot(a.plot, a.out)
        return
    base = DEFAULT_MAX_GPU if jax.default_backend() == "gpu" else DEFAULT_MAX_CPU
    kernels = [k for k in a.kernels.split(",") if k]
    max_sizes = {k: int(getattr(a, f"max_{k}") or a.max or base[k]) for k in kernels}
    path = pathlib.Path(a.json) if a.json else None
    earlier = None
    if path is not None and path.exists():
        earlier = json.loads(path.read_text())
        if earlier.get("device") != device_name():
            raise SystemExit(f"{path} was measured on {earlier.get('device')}, not here")

    def save(result):
        path.write_text(json.dumps(result, indent=1))

    result = run(kernels, max_sizes, a.cap, a.repeats, out=earlier,
                 save=save if path is not None else None)
    bandwidth = a.peak_bandwidth or (4.8e12 if "H200" in result["device"] else 3.35e12)
    table(result, a.peak_flops, bandwidth)


if __name__ == "__main__":
    main()
