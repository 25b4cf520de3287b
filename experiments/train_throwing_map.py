"""Train the inverse throwing map (Sec. 4.1.2) and write its model, metrics and Fig. 5, 7, 8, 9.

Reads the shooting dataset of ``experiments/make_shooting_dataset.py`` through
``jaxtoss.flight.dataset.read``; only ``converged`` rows are used. The positions are split once
(``train_fraction`` for training, the rest held out, the same split for every eta). Steps:

1. Parameterisation comparison at equal K (``compare``): each parameterisation of
   ``jaxtoss.learning.throwing_map`` fitted on ``sweep_rows`` training rows, scored on held-out
   rows.
2. Choice of K among ``n_components``: fitted on ``sweep_rows`` rows of the training positions
   minus a validation slice (``validation_fraction`` of the training positions), scored on that
   slice: the smallest K whose validation velocity RMSE is within ``selection_slack`` of the
   lowest (or the lowest BIC with ``selection=bic``). The held-out third is not used here.
3. Final fit on all training rows at that K; held-out metrics (velocity RMSE, landing errors
   with the exact model, per eta) on the whole held-out third; and ``offgrid_rows`` fresh
   domain points with eta uniform in its range (not only the dataset's values), solved here.

EM's settings are the ``mixture`` group (``jaxtoss.learning.mixture.EMConfig``); every other
default lives in ``jaxtoss.learning.throwing_map`` (``null`` in the YAML means "the library's").

Writes into the Hydra run directory: ``throwing_map.npz`` (the model, with the training config
and held-out metrics inside), ``metrics.json``, ``fig5_planar_parameters.png``,
``fig7_velocity_errors.png``, ``fig8_landing_errors.png``, ``fig9_trajectories.png``. The
figure functions (``fig5`` ...) return the figures; their artists carry gids naming what they
draw (``tests/test_throwing_map.py`` checks the drawn data against the library).

Usage: ``python experiments/train_throwing_map.py dataset=data/shooting_small/dataset.npz``.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import hydra
import jax
import numpy as np
from _common import save_figure, use_x64
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from jaxtoss import config as jaxtoss_config
from jaxtoss.resources import write_npz

FIG5_SAMPLES = 5000
"""Points drawn in Fig. 5(a) (the paper's figure shows 5000)."""

FIG5_PLANE_BAND = 0.05
"""Fig. 5(b): dataset points with |z| below this (m) count as on the plane z = 0."""

FIG5_CURVE_POINTS = 200
"""Fig. 5(b): points of each GMR speed curve along the reach range."""

FIG9_TRAJECTORIES = 10
"""Fig. 9: trajectories per panel (the paper's: ten)."""

FIG9_SAMPLES = 60
"""Fig. 9: samples along each drawn flight."""

FIG9_TARGET = (1.6, 0.3, 0.0)
"""Fig. 9 (right): the one target of the ten releases (m, world frame of the releases)."""

FIG9_RELEASE_BOX = ((-0.6, 0.2), (-0.5, 0.5), (-0.3, 0.6))
"""Fig. 9 (right): the box (m, per axis) the ten release positions are drawn from."""

FIG9_ETA = 0.1
"""Fig. 9 (right): eta of the ten releases (1/m), clipped to the map's range."""

FIGURE_DPI = 90
HIST_BINS = 200
LANDING_MARKS = (0.05, 0.10)
"""Landing distances (m) marked in Fig. 8 (the paper's 5 cm and 10 cm)."""


def _subsample(rows, n, rng):
    if n is None or n >= len(rows[0]):
        return rows
    pick = np.sort(rng.choice(len(rows[0]), int(n), replace=False))
    return tuple(a[pick] for a in rows)


def _round(d):
    return {k: (round(v, 7) if isinstance(v, float) else v) for k, v in d.items()}


def run(cfg: DictConfig) -> dict:
    use_x64(cfg.x64)
    from jaxtoss.flight import dataset
    from jaxtoss.learning import throwing_map as tmap
    from jaxtoss.learning.mixture import EMConfig

    out = pathlib.Path(HydraConfig.get().runtime.output_dir)
    dtype = np.float64 if cfg.x64 else np.float32
    em = jaxtoss_config.build(EMConfig, cfg.mixture, where="mixture")
    devices = None if cfg.get("devices") is None else int(cfg.devices)
    parameterisation = cfg.parameterisation or tmap.DEFAULT_PARAMETERISATION
    compare_k = int(cfg.compare.n_components or tmap.DEFAULT_N_COMPONENTS)
    path = pathlib.Path(hydra.utils.to_absolute_path(cfg.dataset))
    data = dataset.read(path)
    n_pos = len(data.positions)
    rng = np.random.default_rng(cfg.split_seed)
    perm = rng.permutation(n_pos)
    n_train = round(cfg.train_fraction * n_pos)
    train_idx, test_idx = np.sort(perm[:n_train]), np.sort(perm[n_train:])
    n_val = round(cfg.validation_fraction * n_train)
    val_idx, fit_idx = np.sort(perm[:n_val]), np.sort(perm[n_val:n_train])
    domain = {"eta_range": (float(data.eta.min()), float(data.eta.max())),
              "reach_range": data.domain.reach if data.domain else None,
              "cone_half_angle": data.domain.cone_half_angle if data.domain else None}
    key = jax.random.key(cfg.seed)
    train_rows = dataset.converged_rows(data, train_idx, dtype)
    test_rows = dataset.converged_rows(data, test_idx, dtype)
    sweep_rows = _subsample(train_rows, cfg.sweep_rows, np.random.default_rng(cfg.seed + 1))
    test_small = _subsample(test_rows, cfg.compare.rows, np.random.default_rng(cfg.seed + 2))
    report = {"dataset": str(path), "n_positions": n_pos, "n_train_positions": len(train_idx),
              "n_test_positions": len(test_idx), "n_train_rows": len(train_rows[0]),
              "n_test_rows": len(test_rows[0]),
              "converged_fraction": float(data.converged.mean())}
    print(json.dumps(report), flush=True)

    # 1. Parameterisations at equal K.
    comparison = []
    for p in cfg.compare.parameterisations:
        t0 = time.perf_counter()
        tm, res = tmap.train(*sweep_rows, key, parameterisation=p, n_components=compare_k,
                             em=em, devices=devices, **domain)
        fit_s = time.perf_counter() - t0
        m = tmap.evaluate(tm, *test_small)
        row = {"parameterisation": p, "n_components": compare_k,
               "fit_s": round(fit_s, 1), "em_iterations": int(res.infos[0].n_iter),
               "bic": float(res.bic[0]), **_round(m)}
        comparison.append(row)
        print("compare", json.dumps(row), flush=True)

    # 2. K on a validation slice of the training positions.
    fit_rows = _subsample(dataset.converged_rows(data, fit_idx, dtype), cfg.sweep_rows,
                          np.random.default_rng(cfg.seed + 3))
    val_rows = _subsample(dataset.converged_rows(data, val_idx, dtype), cfg.validation_rows,
                          np.random.default_rng(cfg.seed + 4))
    sweep = []
    for k in cfg.n_components:
        t0 = time.perf_counter()
        tm, res = tmap.train(*fit_rows, key, parameterisation=parameterisation,
                             n_components=int(k), em=em, devices=devices, **domain)
        fit_s = time.perf_counter() - t0
        m = tmap.evaluate(tm, *val_rows, landing=False)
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
    tm, res = tmap.train(*final_rows, key, parameterisation=parameterisation,
                         n_components=int(k_best), em=em, devices=devices, **domain)
    fit_s = time.perf_counter() - t0
    pred = tmap.predict_chunked(tm, *test_rows[:2])
    err, dist = tmap.landing_errors(*test_rows[:2], pred)
    overall = tmap.metrics(pred, test_rows[2], dist)
    per_eta = []
    for e in np.unique(test_rows[1]):
        sel = test_rows[1] == e
        m = tmap.metrics(pred[sel], test_rows[2][sel], dist[sel])
        per_eta.append({"eta": round(float(e), 6), **_round(m)})
    # Ground truth (dataset velocities) rolled out with the same model: the physics baseline.
    err_true, d_truth = tmap.landing_errors(*test_rows)
    final = {"parameterisation": parameterisation, "n_components": int(k_best),
             "selection": cfg.selection, "bic_choice": int(k_bic), "fit_s": round(fit_s, 1),
             "em_iterations": int(res.infos[0].n_iter), "n_fit_rows": len(final_rows[0]),
             "heldout": _round(overall),
             "truth_landing_error_max": float(np.max(d_truth))}
    print("final", json.dumps(final), flush=True)
    if cfg.offgrid_rows:
        final["offgrid"] = offgrid_metrics(tm, int(cfg.offgrid_rows), cfg.seed + 6, dtype)
        print("offgrid", json.dumps(final["offgrid"]), flush=True)
    summary_cfg = OmegaConf.to_container(cfg, resolve=True)
    info = {"train_config": summary_cfg, "dataset_config": data.config, "dataset": path.name,
            "final": final, "per_eta": per_eta}
    tm = dataclasses.replace(tm, info_json=json.dumps(info, sort_keys=True))
    model_path = tm.save(out / cfg.model_name)
    metrics = {**report, "comparison": comparison, "k_sweep": sweep, "final": final,
               "per_eta": per_eta}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    print(f"wrote {model_path} ({model_path.stat().st_size / 1024:.0f} KiB) and metrics.json")
    write_npz(out / "heldout_predictions.npz",
              {"relative_landing": test_rows[0], "eta": test_rows[1], "velocity": test_rows[2],
               "predicted": pred, "landing_distance": dist})
    if cfg.figures:
        figures(tm, test_rows, pred, (err, dist), (err_true, d_truth), out)
    return metrics


def offgrid_metrics(tm, n, seed, dtype=np.float32):
    """Metrics on fresh domain points with eta drawn uniformly in ``eta_range`` (not only the
    dataset's grid values), solved here with ``shooting.min_speed_release``."""
    from jaxtoss.flight import sector, shooting
    from jaxtoss.learning import throwing_map as tmap

    x = np.asarray(sector.sample_sector(jax.random.key(seed), n, tm.reach_range,
                                        tm.cone_half_angle, dtype=dtype))
    eta = np.random.default_rng(seed).uniform(*tm.eta_range, n).astype(dtype)
    sol = shooting.min_speed_release(x, eta)
    ok = np.asarray(sol.converged)
    x, eta, v = x[ok], eta[ok], np.asarray(sol.velocity)[ok]
    return {"solved": float(ok.mean()), **_round(tmap.evaluate(tm, x, eta, v))}


# --------------------------------------------------------------------------------------------
# Figures (the paper's Fig. 5, 7, 8, 9). Each returns its figure; gids name the drawn data.


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig5(tm, test_rows, rng):
    """(a) ``FIG5_SAMPLES`` samples of (r, z) -> (theta, v); (b) speed along z = 0 for three
    eta: dataset points (gid ``physics <eta>``) and the map's prediction (``GMR <eta>``)."""
    plt = _pyplot()
    x, eta, v = test_rows
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    speed = np.linalg.norm(v, axis=-1)
    angle = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))
    fig = plt.figure(figsize=(12, 4))
    pick = rng.choice(len(x), min(FIG5_SAMPLES, len(x)), replace=False)
    for i, (val, lab) in enumerate(((angle, "release angle (rad)"), (speed, "speed (m/s)"))):
        ax = fig.add_subplot(1, 3, i + 1)
        sc = ax.scatter(r[pick], z[pick], c=val[pick], s=3, cmap="viridis")
        sc.set_gid(f"samples {lab.split(' (')[0]}")
        fig.colorbar(sc, ax=ax, label=lab)
        ax.set_xlabel("r (m)")
        ax.set_ylabel("z (m)")
        ax.set_title(f"(a) {len(pick)} samples: {lab.split(' (')[0]}")
    ax = fig.add_subplot(1, 3, 3)
    etas = np.unique(eta)
    rr = np.linspace(tm.reach_range[0], tm.reach_range[1], FIG5_CURVE_POINTS)
    q = np.stack([rr, 0 * rr, 0 * rr], -1).astype(x.dtype)
    for e, c in zip((etas[0], etas[len(etas) // 2], etas[-1]), ("C0", "C1", "C2"), strict=True):
        sel = (eta == e) & (np.abs(z) < FIG5_PLANE_BAND)
        ax.plot(r[sel], speed[sel], ".", color=c, ms=2, label=f"physics, eta={e:.3f}",
                gid=f"physics {e:.6g}")
        ax.plot(rr, np.linalg.norm(np.asarray(tm.predict(q, e)), axis=-1), "-", color=c,
                label=f"GMR, eta={e:.3f}", gid=f"GMR {e:.6g}")
    ax.set_xlabel("r (m), z = 0")
    ax.set_ylabel("speed (m/s)")
    ax.set_title("(b) three values of eta")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def fig7(pred, v):
    """Velocity errors (GMR - physics) in x, y, z: one histogram each (bars of gid
    ``error x`` ...)."""
    plt = _pyplot()
    dv = pred - v
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for i, ax in enumerate(axes):
        *_, bars = ax.hist(dv[:, i], bins=HIST_BINS, color="C0")
        for bar in bars:
            bar.set_gid(f"error {'xyz'[i]}")
        ax.set_yscale("log")
        ax.set_xlabel(f"velocity error {'xyz'[i]} (m/s)")
    axes[0].set_ylabel("count")
    rmse = float(np.sqrt(np.mean(np.sum(dv**2, -1))))
    fig.suptitle(f"Fig. 7: held-out velocity errors, {len(v)} points, RMSE {rmse:.4f} m/s")
    fig.tight_layout()
    return fig


def fig8(landing_gmr, landing_true):
    """Landing errors of GMR and of the physics (dataset) velocities; the distribution of the
    GMR landing distances (gid ``GMR distance``: sorted distances, fraction within)."""
    plt = _pyplot()
    err_gmr, d_gmr = landing_gmr
    err_true, d_truth = landing_true
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for i, ax in enumerate(axes[:2]):
        a = err_gmr[:, i][np.isfinite(err_gmr[:, i])]
        bins = np.linspace(a.min(), a.max(), HIST_BINS + 1)
        *_, bars = ax.hist(a, bins=bins, color="C0", label="GMR")
        for bar in bars:
            bar.set_gid(f"GMR error {'xy'[i]}")
        b = err_true[:, i][np.isfinite(err_true[:, i])]
        ax.hist(np.clip(b, bins[0], bins[-1]), bins=bins, histtype="step", color="C3", lw=1.5,
                label="physics (all in the centre bin)")
        ax.set_yscale("log")
        ax.set_xlabel(f"landing error {'xy'[i]} (m)")
        ax.legend(fontsize=7)
    ax = axes[2]
    fin = np.sort(d_gmr)
    ax.plot(fin, np.arange(1, len(fin) + 1) / len(fin), label="GMR", gid="GMR distance")
    for mark, style in zip(LANDING_MARKS, (":", "--"), strict=True):
        ax.axvline(mark, color="k", ls=style)
    ax.set_xscale("log")
    ax.set_xlabel("landing distance (m)")
    ax.set_ylabel("fraction within")
    ax.set_title(", ".join(f"within {m:.2f} m: {np.mean(d_gmr <= m):.4f}" for m in LANDING_MARKS)
                 + f"; plane not reached: {np.mean(~np.isfinite(d_gmr)):.4f}", fontsize=8)
    fig.suptitle("Fig. 8: held-out landing errors (z is exact: the landing plane is the "
                 f"target's; physics max {float(np.max(d_truth)):.1e} m)", fontsize=9)
    fig.tight_layout()
    return fig


def fig9(tm, test_rows, rng):
    """Ten trajectories each, GMR vs physics. Left: ten targets from the origin. Right: ten
    release positions for one target. Gids ``<panel> <k> physics|GMR`` (panel 0 or 1)."""
    from jaxtoss.flight import projectile, shooting

    plt = _pyplot()
    x, eta, _ = test_rows
    n = FIG9_TRAJECTORIES
    fig = plt.figure(figsize=(12, 5))
    lo, hi = tm.eta_range
    e9 = float(min(max(FIG9_ETA, lo), hi))
    cases = []
    pick = rng.choice(len(x), n, replace=False)
    cases.append((np.zeros((n, 3)), x[pick], eta[pick], f"{n} targets, release at the origin"))
    rel = np.stack([rng.uniform(a, b, n) for a, b in FIG9_RELEASE_BOX], -1)
    cases.append((rel, np.broadcast_to(np.asarray(FIG9_TARGET), (n, 3)) - rel, np.full(n, e9),
                  f"{n} releases, one target, eta={e9:g}"))
    for j, (x0, xb, ee, title) in enumerate(cases):
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        xb = np.asarray(xb, x.dtype)
        ee = np.asarray(ee, x.dtype)
        v_gmr = np.asarray(tm.predict(xb, ee))
        v_phys = np.asarray(shooting.min_speed_release(xb, ee).velocity)
        for k in range(n):
            for vv, style, what in ((v_phys[k], "C3-", "physics"), (v_gmr[k], "C0--", "GMR")):
                if not np.all(np.isfinite(vv)):  # no minimum-speed solution: nothing to draw
                    continue
                t_f = float(projectile.landing(x0[k], vv, ee[k], (x0 + xb)[k, 2]).time)
                if not np.isfinite(t_f):
                    continue
                ts = np.linspace(0.0, t_f, FIG9_SAMPLES)
                tr = np.asarray(projectile.trajectory(x0[k], vv, ee[k], ts).position)
                ax.plot(tr[:, 0], tr[:, 1], tr[:, 2], style, lw=1, gid=f"{j} {k} {what}")
            ax.scatter(*(x0 + xb)[k], color="k", s=10)
        ax.set_title(title + "\nred: physics, blue dashed: GMR", fontsize=9)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
    fig.tight_layout()
    return fig


def figures(tm, test_rows, pred, landing_gmr, landing_true, out):
    """Draw and write Fig. 5, 7, 8, 9 into ``out``; returns their paths."""
    rng = np.random.default_rng(0)
    drawn = {"fig5_planar_parameters.png": fig5(tm, test_rows, rng),
             "fig7_velocity_errors.png": fig7(pred, test_rows[2]),
             "fig8_landing_errors.png": fig8(landing_gmr, landing_true),
             "fig9_trajectories.png": fig9(tm, test_rows, rng)}
    return [save_figure(fig, pathlib.Path(out) / name, dpi=FIGURE_DPI)
            for name, fig in drawn.items()]


jaxtoss_config.register()  # the settings classes as structured configs (group "mixture")


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="throwing_map", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
