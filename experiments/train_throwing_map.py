"""Train the inverse throwing map (Sec. 4.1.2) and write its model, metrics and Fig. 5, 7, 8, 9.

Reads ``dataset.npz`` of ``experiments/make_shooting_dataset.py``; only ``converged`` rows are
used. The positions are split once (``train_fraction`` for training, the rest held out, the same
split for every eta). Steps:

1. Parameterisation comparison at equal K (``compare``): each parameterisation of
   ``jaxtoss.learning.throwing_map`` fitted on ``sweep_rows`` training rows, scored on held-out rows.
2. Choice of K among ``n_components``: fitted on ``sweep_rows`` rows of the training positions
   minus a validation slice (``validation_fraction`` of the training positions), scored on that
   slice: the smallest K whose validation velocity RMSE is within ``selection_slack`` of the
   lowest (or the lowest BIC with ``selection=bic``). The held-out third is not used here.
3. Final fit on all training rows at that K; held-out metrics (velocity RMSE, landing errors
   with the exact model, per eta) on the whole held-out third; and ``offgrid_rows`` fresh
   domain points with eta uniform in its range (the dataset has 20 values only), solved here.

Writes into the Hydra run directory: ``throwing_map.npz`` (the model, with the training config
and held-out metrics inside), ``metrics.json``, ``fig5_planar_parameters.png``,
``fig7_velocity_errors.png``, ``fig8_landing_errors.png``, ``fig9_trajectories.png``.

Usage: ``python experiments/train_throwing_map.py dataset=data/shooting_small/dataset.npz``.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import hydra
from hydra.core.hydra_config import HydraConfig
import jax
import numpy as np
from omegaconf import DictConfig, OmegaConf

EM_KEYS = ("max_iter", "tol", "reg_covar", "n_init", "kmeans_iter", "chunk_size")


def _rows(data, index, dtype):
    """Flatten (eta, position) pairs of the given position indices; converged rows only."""
    pos, etas, vel, conv = data["positions"], data["eta"], data["velocity"], data["converged"]
    e = len(etas)
    x = np.broadcast_to(pos[index], (e, len(index), 3))
    eta = np.broadcast_to(etas[:, None], (e, len(index)))
    m = conv[:, index]
    return x[m].astype(dtype), eta[m].astype(dtype), vel[:, index][m].astype(dtype)


def _subsample(rows, n, rng):
    if n is None or n >= len(rows[0]):
        return rows
    pick = np.sort(rng.choice(len(rows[0]), int(n), replace=False))
    return tuple(a[pick] for a in rows)


def _round(d):
    return {k: (round(v, 7) if isinstance(v, float) else v) for k, v in d.items()}


def run(cfg: DictConfig) -> dict:
    if cfg.x64:
        jax.config.update("jax_enable_x64", True)
    from jaxtoss.learning import throwing_map as tmap

    out = pathlib.Path(HydraConfig.get().runtime.output_dir)
    dtype = np.float64 if cfg.x64 else np.float32
    path = pathlib.Path(hydra.utils.to_absolute_path(cfg.dataset))
    with np.load(path) as f:
        data = {k: f[k] for k in ("positions", "eta", "velocity", "converged")}
        ds_cfg = str(f["config"]) if "config" in f.files else ""
    ds = OmegaConf.create(ds_cfg) if ds_cfg else {}
    n_pos = len(data["positions"])
    rng = np.random.default_rng(cfg.split_seed)
    perm = rng.permutation(n_pos)
    n_train = int(round(cfg.train_fraction * n_pos))
    train_idx, test_idx = np.sort(perm[:n_train]), np.sort(perm[n_train:])
    n_val = int(round(cfg.validation_fraction * n_train))
    val_idx, fit_idx = np.sort(perm[:n_val]), np.sort(perm[n_val:n_train])
    domain = dict(
        eta_range=(float(data["eta"].min()), float(data["eta"].max())),
        reach_range=tuple(float(a) for a in ds.get("reach", (None, None))) if ds else None,
        cone_half_angle=float(ds["cone_half_angle"]) if ds else None,
    )
    if domain["reach_range"] is None or None in domain["reach_range"]:
        domain["reach_range"] = None
    em = {k: cfg.mixture[k] for k in EM_KEYS if k in cfg.mixture}
    em["reg_covar"] = float(em["reg_covar"])
    em["tol"] = float(em["tol"])
    key = jax.random.key(cfg.seed)
    train_rows = _rows(data, train_idx, dtype)
    test_rows = _rows(data, test_idx, dtype)
    sweep_rows = _subsample(train_rows, cfg.sweep_rows, np.random.default_rng(cfg.seed + 1))
    test_small = _subsample(test_rows, cfg.compare.rows, np.random.default_rng(cfg.seed + 2))
    report = {"dataset": str(path), "n_positions": n_pos, "n_train_positions": len(train_idx),
              "n_test_positions": len(test_idx), "n_train_rows": len(train_rows[0]),
              "n_test_rows": len(test_rows[0]), "converged_fraction":
              float(data["converged"].mean())}
    print(json.dumps(report), flush=True)

    # 1. Parameterisations at equal K.
    comparison = []
    for p in cfg.compare.parameterisations:
        t0 = time.perf_counter()
        tm, res = tmap.train(*sweep_rows, key, parameterisation=p,
                             n_components=int(cfg.compare.n_components), **domain, **em)
        fit_s = time.perf_counter() - t0
        m = tmap.evaluate(tm, *test_small, chunk_size=cfg.eval_chunk)
        row = {"parameterisation": p, "n_components": int(cfg.compare.n_components),
               "fit_s": round(fit_s, 1), "em_iterations": int(res.infos[0].n_iter),
               "bic": float(res.bic[0]), **_round(m)}
        comparison.append(row)
        print("compare", json.dumps(row), flush=True)

    # 2. K on a validation slice of the training positions.
    fit_rows = _subsample(_rows(data, fit_idx, dtype), cfg.sweep_rows,
                          np.random.default_rng(cfg.seed + 3))
    val_rows = _subsample(_rows(data, val_idx, dtype), cfg.validation_rows,
                          np.random.default_rng(cfg.seed + 4))
    sweep = []
    for k in cfg.n_components:
        t0 = time.perf_counter()
        tm, res = tmap.train(*fit_rows, key, parameterisation=cfg.parameterisation,
                             n_components=int(k), **domain, **em)
        fit_s = time.perf_counter() - t0
        m = tmap.evaluate(tm, *val_rows, landing=False, chunk_size=cfg.eval_chunk)
        row = {"n_components": int(k), "fit_s": round(fit_s, 1), "bic": float(res.bic[0]),
               "em_iterations": int(res.infos[0].n_iter), **_round(m)}
        sweep.append(row)
        print("sweep", json.dumps(row), flush=True)
    if cfg.selection == "bic":
        best = min(sweep, key=lambda r: r["bic"])
    elif cfg.selection == "heldout":
        # The smallest K within selection_slack of the best validation RMSE: query cost grows
        # linearly with K, accuracy saturates.
        lowest = min(r["velocity_rmse"] for r in sweep)
        best = min((r for r in sweep if r["velocity_rmse"] <= (1 + cfg.selection_slack) * lowest),
                   key=lambda r: r["n_components"])
    else:
        raise ValueError(f"selection: expected 'heldout' or 'bic', got {cfg.selection!r}")
    k_best = best["n_components"]
    k_bic = min(sweep, key=lambda r: r["bic"])["n_components"]
    print(f"selected K = {k_best} ({cfg.selection}); BIC's pick: K = {k_bic}", flush=True)

    # 3. Final fit and held-out report.
    final_rows = _subsample(train_rows, cfg.max_train_rows, np.random.default_rng(cfg.seed + 5))
    t0 = time.perf_counter()
    tm, res = tmap.train(*final_rows, key, parameterisation=cfg.parameterisation,
                         n_components=int(k_best), **domain, **em)
    fit_s = time.perf_counter() - t0
    pred = tmap.predict_chunked(tm, *test_rows[:2], chunk_size=cfg.eval_chunk)
    err, dist = tmap.landing_errors(*test_rows[:2], pred, chunk_size=cfg.eval_chunk)
    overall = tmap.metrics(pred, test_rows[2], dist)
    per_eta = []
    for e in np.unique(test_rows[1]):
        sel = test_rows[1] == e
        m = tmap.metrics(pred[sel], test_rows[2][sel], dist[sel])
        per_eta.append({"eta": round(float(e), 6), **_round(m)})
    # Ground truth (dataset velocities) rolled out with the same model: the physics baseline.
    err_true, d_truth = tmap.landing_errors(*test_rows, chunk_size=cfg.eval_chunk)
    final = {"parameterisation": cfg.parameterisation, "n_components": int(k_best),
             "selection": cfg.selection, "bic_choice": int(k_bic), "fit_s": round(fit_s, 1),
             "em_iterations": int(res.infos[0].n_iter), "n_fit_rows": len(final_rows[0]),
             "heldout": _round(overall),
             "truth_landing_error_max": float(np.max(d_truth))}
    print("final", json.dumps(final), flush=True)
    if cfg.offgrid_rows:
        final["offgrid"] = offgrid_metrics(tm, int(cfg.offgrid_rows), cfg.seed + 6)
        print("offgrid", json.dumps(final["offgrid"]), flush=True)
    summary_cfg = OmegaConf.to_container(cfg, resolve=True)
    info = {"train_config": summary_cfg, "dataset_config": ds_cfg, "dataset": path.name,
            "final": final, "per_eta": per_eta}
    tm = dataclasses.replace(tm, info_json=json.dumps(info, sort_keys=True))
    model_path = tm.save(out / cfg.model_name)
    metrics = {**report, "comparison": comparison, "k_sweep": sweep, "final": final,
               "per_eta": per_eta}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    print(f"wrote {model_path} ({model_path.stat().st_size / 1024:.0f} KiB) and metrics.json")
    np.savez(out / "heldout_predictions.npz", relative_landing=test_rows[0], eta=test_rows[1],
             velocity=test_rows[2], predicted=pred, landing_distance=dist)
    if cfg.figures:
        _figures(tm, test_rows, pred, (err, dist), (err_true, d_truth), out)
    return metrics


def offgrid_metrics(tm, n, seed):
    """Metrics on fresh domain points with eta drawn uniformly in ``eta_range`` (not only the
    dataset's grid values), solved here with ``shooting.min_speed_release``."""
    from jaxtoss.flight import shooting
    from jaxtoss.learning import throwing_map as tmap

    rng = np.random.default_rng(seed)
    x = shooting.sample_sector(n, tm.reach_range, tm.cone_half_angle, seed=rng).astype(np.float32)
    eta = rng.uniform(*tm.eta_range, n).astype(np.float32)
    sol = shooting.min_speed_release(x, eta)
    ok = np.asarray(sol.converged)
    x, eta, v = x[ok], eta[ok], np.asarray(sol.velocity)[ok]
    return {"solved": float(ok.mean()), **_round(tmap.evaluate(tm, x, eta, v))}


# --------------------------------------------------------------------------------------------
# Figures (the paper's Fig. 5, 7, 8, 9)


def _figures(tm, test_rows, pred, landing_gmr, landing_true, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxtoss.flight import projectile, shooting
    x, eta, v = test_rows
    rng = np.random.default_rng(0)
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    speed = np.linalg.norm(v, axis=-1)
    angle = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))

    # Fig. 5: (a) 5000 samples of (r, z) -> (theta, v); (b) v and theta along z = 0 for 3 eta.
    fig = plt.figure(figsize=(12, 4))
    pick = rng.choice(len(x), min(5000, len(x)), replace=False)
    for i, (val, lab) in enumerate(((angle, "release angle (rad)"), (speed, "speed (m/s)"))):
        ax = fig.add_subplot(1, 3, i + 1)
        sc = ax.scatter(r[pick], z[pick], c=val[pick], s=3, cmap="viridis")
        fig.colorbar(sc, ax=ax, label=lab)
        ax.set_xlabel("r (m)")
        ax.set_ylabel("z (m)")
        ax.set_title(f"(a) 5000 samples: {lab.split(' (')[0]}")
    ax = fig.add_subplot(1, 3, 3)
    etas = np.unique(eta)
    for e, c in zip((etas[0], etas[len(etas) // 2], etas[-1]), ("C0", "C1", "C2"), strict=True):
        sel = (eta == e) & (np.abs(z) < 0.05)
        ax.plot(r[sel], speed[sel], ".", color=c, ms=2, label=f"physics, eta={e:.3f}")
        rr = np.linspace(tm.reach_range[0], tm.reach_range[1], 200)
        q = np.stack([rr, 0 * rr, 0 * rr], -1)
        ax.plot(rr, np.linalg.norm(np.asarray(tm.predict(q, e)), axis=-1), "-", color=c,
                label=f"GMR, eta={e:.3f}")
    ax.set_xlabel("r (m), z = 0")
    ax.set_ylabel("speed (m/s)")
    ax.set_title("(b) three values of eta")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig5_planar_parameters.png", dpi=90)
    plt.close(fig)

    # Fig. 7: velocity errors (GMR - physics) in x, y, z.
    dv = pred - v
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for i, ax in enumerate(axes):
        ax.hist(dv[:, i], bins=200, color="C0")
        ax.set_yscale("log")
        ax.set_xlabel(f"velocity error {'xyz'[i]} (m/s)")
    axes[0].set_ylabel("count")
    rmse = float(np.sqrt(np.mean(np.sum(dv**2, -1))))
    fig.suptitle(f"Fig. 7: held-out velocity errors, {len(x)} points, RMSE {rmse:.4f} m/s")
    fig.tight_layout()
    fig.savefig(out / "fig7_velocity_errors.png", dpi=90)
    plt.close(fig)

    # Fig. 8: landing errors of GMR and of the physics (dataset) velocities.
    err_gmr, d_gmr = landing_gmr
    err_true, d_truth = landing_true
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for i, ax in enumerate(axes[:2]):
        a = err_gmr[:, i][np.isfinite(err_gmr[:, i])]
        bins = np.linspace(a.min(), a.max(), 201)
        ax.hist(a, bins=bins, color="C0", label="GMR")
        b = err_true[:, i][np.isfinite(err_true[:, i])]
        ax.hist(np.clip(b, bins[0], bins[-1]), bins=bins, histtype="step", color="C3", lw=1.5,
                label="physics (all in the centre bin)")
        ax.set_yscale("log")
        ax.set_xlabel(f"landing error {'xy'[i]} (m)")
        ax.legend(fontsize=7)
    ax = axes[2]
    fin = np.sort(d_gmr)
    ax.plot(fin, np.arange(1, len(fin) + 1) / len(fin), label="GMR")
    ax.axvline(0.05, color="k", ls=":")
    ax.axvline(0.10, color="k", ls="--")
    ax.set_xscale("log")
    ax.set_xlabel("landing distance (m)")
    ax.set_ylabel("fraction within")
    ax.set_title(f"within 0.05 m: {np.mean(d_gmr <= 0.05):.4f}, 0.10 m: "
                 f"{np.mean(d_gmr <= 0.10):.4f}; plane not reached: "
                 f"{np.mean(~np.isfinite(d_gmr)):.4f}", fontsize=8)
    fig.suptitle("Fig. 8: held-out landing errors (z is exact: the landing plane is the "
                 "target's; physics max {:.1e} m)".format(float(np.max(d_truth))), fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "fig8_landing_errors.png", dpi=90)
    plt.close(fig)

    # Fig. 9: ten trajectories, GMR vs physics. Left: ten targets from the origin. Right: ten
    # release positions for one target.
    fig = plt.figure(figsize=(12, 5))
    target = np.array([1.6, 0.3, 0.0])
    lo, hi = tm.eta_range
    e9 = float(min(max(0.1, lo), hi))
    cases = []
    i10 = rng.choice(len(x), 10, replace=False)
    cases.append((np.zeros((10, 3)), x[i10], eta[i10], "ten targets, release at the origin"))
    rel = np.stack([rng.uniform(-0.6, 0.2, 10), rng.uniform(-0.5, 0.5, 10),
                    rng.uniform(-0.3, 0.6, 10)], -1)
    cases.append((rel, np.broadcast_to(target, (10, 3)) - rel, np.full(10, e9),
                  f"ten releases, one target, eta={e9:g}"))
    for j, (x0, xb, ee, title) in enumerate(cases):
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        xb = np.asarray(xb, np.float32)
        ee = np.asarray(ee, np.float32)
        v_gmr = np.asarray(tm.predict(xb, ee))
        v_phys = np.asarray(shooting.min_speed_release(xb, ee).velocity)
        for k in range(10):
            for vv, style in ((v_phys[k], "C3-"), (v_gmr[k], "C0--")):
                t_f = float(projectile.landing(x0[k], vv, ee[k], (x0 + xb)[k, 2]).time)
                if not np.isfinite(t_f):
                    continue
                ts = np.linspace(0.0, t_f, 60)
                tr = np.asarray(projectile.trajectory(x0[k], vv, ee[k], ts).position)
                ax.plot(tr[:, 0], tr[:, 1], tr[:, 2], style, lw=1)
            ax.scatter(*(x0 + xb)[k], color="k", s=10)
        ax.set_title(title + "\nred: physics, blue dashed: GMR", fontsize=9)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
    fig.tight_layout()
    fig.savefig(out / "fig9_trajectories.png", dpi=90)
    plt.close(fig)


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="throwing_map", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
