"""Worker of tests/test_parallel.py, run in a fresh interpreter (the host device count and
jax.distributed must be set before JAX starts).

    python tests/_parallel_worker.py devices OUT.npz         # 4 forced CPU devices: sharded
                                                             # and unsharded results
    python tests/_parallel_worker.py process OUT.npz         # one process of a jax.distributed
                                                             # job (JAXTOSS_* environment)
"""

from __future__ import annotations

import sys

import numpy as np


def _points(n=37):
    rng = np.random.default_rng(0)
    x = rng.uniform([0.5, -0.6, -0.3], [2.2, 0.6, 0.6], (n, 3)).astype(np.float32)
    x[5] = (0.0, 0.0, 1.0)  # straight above: not converged, on whatever device
    eta = rng.uniform(0.0, 0.12, n).astype(np.float32)
    return x, eta


def _fields(prefix, res):
    return {f"{prefix}_{k}": np.asarray(v) for k, v in res._asdict().items()}


def devices(out):
    import jax

    from jaxtoss import parallel
    from jaxtoss.flight import shooting

    assert len(jax.local_devices()) == 4, jax.local_devices()
    x, eta = _points()
    arrays = {}
    arrays.update(_fields("one", shooting.min_speed_release(x, eta)))
    arrays.update(_fields("four", shooting.min_speed_release(x, eta, devices=4)))
    arrays.update(_fields("three", shooting.min_speed_release(x, eta, devices=3)))
    arrays.update(_fields("two_stage_one", shooting.two_stage_release(x[:9], eta[:9])))
    arrays.update(_fields("two_stage_four",
                          shooting.two_stage_release(x[:9], eta[:9], devices=4)))
    # Release states (Algorithm 1; the workspace labels are these), vmapped: 4 devices vs 1.
    from jaxtoss.planning import release

    targets = np.array([[0.7, 0.1, 0.25], [0.75, -0.2, 0.2], [0.85, 0.0, 0.1],
                        [0.65, 0.3, 0.3], [3.0, 0.0, 0.25]], np.float32)
    for name, devs in (("release_one", None), ("release_four", 4)):
        res = release.solve_release_batch(targets, 0.0224, method="vmap", devices=devs)
        arrays.update({f"{name}_{k}": np.asarray(getattr(res, k))
                       for k in ("q", "dq", "position", "velocity", "feasible", "status",
                                 "iterations")})
    # Closed-loop episodes (kinematic plant): 5 episodes on 4 devices (padded to 8) vs 1.
    from jaxtoss import sim

    for name, devs in (("episodes_one", None), ("episodes_four", 4)):
        ep = sim.simulate(sim.Scenario(), n_episodes=5, key=jax.random.key(1), devices=devs)
        arrays.update({f"{name}_{k}": np.asarray(getattr(ep, k))
                       for k in ("status", "landing_error", "release_time", "release_position",
                                 "release_velocity", "cycle_time")})
    # EM (one data set, its chunks split; statistics summed): 4 and 3 devices vs one.
    from jaxtoss.learning import em

    rng = np.random.default_rng(3)
    centres = rng.normal(0.0, 2.0, (6, 3))
    xs = (centres[rng.integers(0, 6, 2003)] + rng.normal(0.0, 0.7, (2003, 3))).astype(np.float32)
    w = rng.uniform(0.5, 2.0, 2003).astype(np.float32)
    cfg = em.EMConfig(max_iterations=25, tol=0.0, chunk_size=250, n_init=2)
    for name, devs in (("em_one", None), ("em_four", 4), ("em_three", 3)):
        init = em.initialize(xs, 6, jax.random.key(2), config=cfg, sample_weight=w,
                             devices=devs)
        gmm, info = em.fit(xs, 6, jax.random.key(2), config=cfg, sample_weight=w, devices=devs)
        again, again_info = em.fit_from(xs, gmm, config=cfg, sample_weight=w, devices=devs)
        arrays.update({f"{name}_init_means": np.asarray(init.means),
                       f"{name}_means": np.asarray(gmm.means),
                       f"{name}_covariances": np.asarray(gmm.covariances),
                       f"{name}_weights": np.asarray(gmm.weights),
                       f"{name}_log_likelihood": np.asarray(info.all_log_likelihoods),
                       f"{name}_n_iter": np.asarray(info.n_iter),
                       f"{name}_from_means": np.asarray(again.means),
                       f"{name}_from_log_likelihood": np.asarray(again_info.log_likelihood)})
    # shard_apply's own contract: padding, a replicated argument, an odd batch.
    fn = _scaled_sum
    a = np.arange(10.0, dtype=np.float32).reshape(5, 2)
    arrays["apply"] = np.asarray(parallel.shard_apply(fn, (a,), (np.float32(3.0),), devices=4))
    np.savez(out, **arrays)


def _scaled_sum(scale, a):
    return scale * a.sum(axis=1)


def process(out):
    from jaxtoss import parallel

    assert parallel.initialize_distributed()
    import jax

    from jaxtoss.flight import shooting

    x, eta = _points()
    rows = parallel.process_slice(len(x))
    res = shooting.min_speed_release(x[rows], eta[rows])
    np.savez(out, index=jax.process_index(), count=jax.process_count(), start=rows.start,
             stop=rows.stop, **_fields("part", res))


if __name__ == "__main__":
    {"devices": devices, "process": process}[sys.argv[1]](sys.argv[2])
