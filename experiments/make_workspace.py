"""Learn the tossable workspace (Sec. 5): sample, label, fit, validate, draw Fig. 12-13.

Steps (configuration: ``configs/workspace.yaml``):

1. ``n`` positions from ``jaxtoss.planning.workspace.sample_points`` (the sector of Sec. 5; the first
   ``n`` points are the same for every larger ``n``).
2. Labels from ``jaxtoss.planning.release.solve_release_batch`` (Algorithm 1 with ``release`` settings)
   in chunks of ``chunk`` points, one file per chunk under ``out_dir/chunks`` (named by a
   digest of the chunk's points, eta, the solver settings and the solver's source files,
   ``SOLVER_SOURCES``): an interrupted run resumes, a rerun with a larger ``n`` labels only the
   new points, a changed solver labels everything again. Progress lines give the rate and the
   time to go. All labels are saved to ``out_dir/labels.npz`` with the held-out split.
3. ``fit_workspace`` on the feasible training points: BIC over ``n_components``, delta so that
   ``pass_fraction`` of them pass.
4. Held-out validation: recall, precision, accuracy, ROC curve and AUC of ``is_tossable``.
5. Figures: Fig. 12 (samples, feasible red / infeasible blue), Fig. 13 (projections of the
   feasible points and the likelihood contours of the marginal mixture in XY, XZ, YZ), the
   likelihood on the tray surface ``z = tray_z`` with the conveyor line, the ROC curve; copied
   to ``copy_figures_to``.
6. The model (configuration, timings and metrics in its ``info``) to ``out_dir/model_name``,
   also to ``copy_model_to`` when set; ``metrics.json`` beside it.

Usage: ``python experiments/make_workspace.py n=4000 chunk=128``.
"""

from __future__ import annotations

import collections
import datetime
import hashlib
import json
import os
import pathlib
import platform
import shutil
import subprocess
import time

import hydra
import jax
import numpy as np
from omegaconf import DictConfig, OmegaConf

from jaxtoss import config as jaxtoss_config

EM_KEYS = ("max_iter", "tol", "reg_covar", "n_init", "kmeans_iter", "chunk_size")


def _git_state(root: pathlib.Path) -> str:
    """``<commit>`` plus ``+dirty(<files>)`` for modified tracked files under jaxtoss/."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--name-only", "HEAD", "--", "jaxtoss"],
                               cwd=root, capture_output=True, text=True,
                               check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (f"+dirty({','.join(dirty)})" if dirty else "")


SOLVER_SOURCES = ("jaxtoss/_checks.py", "jaxtoss/_precision.py", "jaxtoss/status.py",
                  "jaxtoss/resources.py", "jaxtoss/flight/projectile.py",
                  "jaxtoss/flight/shooting.py", "jaxtoss/learning/mixture.py", "jaxtoss/learning/throwing_map.py",
                  "jaxtoss/planning/qp.py", "jaxtoss/planning/release.py", "jaxtoss/robot/*.py", "configs/robot/*",
                  "assets/throwing_map.npz", "assets/*.urdf", "assets/*.xml")
"""What the labels depend on besides the settings: chunk files are reused only when these
files are byte-for-byte the ones that labelled them (their digest is part of the tag)."""


def _solver_digest(root: pathlib.Path) -> str:
    h = hashlib.sha1()
    for pattern in SOLVER_SOURCES:
        for path in sorted(root.glob(pattern)):
            h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:10]


def run(cfg: DictConfig) -> dict:
    if cfg.x64:
        jax.config.update("jax_enable_x64", True)
    from jaxtoss.flight import projectile
    from jaxtoss.planning import release
    from jaxtoss.planning import workspace as W

    out = pathlib.Path(hydra.utils.to_absolute_path(cfg.out_dir))
    out.mkdir(parents=True, exist_ok=True)
    root = pathlib.Path(hydra.utils.get_original_cwd())
    obj = cfg.object
    eta = (float(cfg.eta) if cfg.eta is not None else
           float(projectile.eta_of(obj.mass, obj.drag_coefficient, obj.size**2,
                                   obj.air_density)))
    s = cfg.sampling
    points = W.sample_points(int(cfg.n), reach=tuple(s.reach), half_angle=float(s.half_angle),
                             center=tuple(s.center), z_range=tuple(s.z_range),
                             seed=int(cfg.seed))
    rcfg = jaxtoss_config.build(release.ReleaseConfig, cfg.release, where="release")
    tag_text = json.dumps({"release": OmegaConf.to_container(cfg.release), "qp": repr(rcfg.qp),
                           "backend": cfg.backend, "x64": bool(cfg.x64),
                           "sources": _solver_digest(root)}, sort_keys=True)
    tag = hashlib.sha1(tag_text.encode()).hexdigest()[:10]

    def labeller(x, e):
        return release.solve_release_batch(x, e, config=rcfg, backend=cfg.backend)

    solver_state = _git_state(root)  # before labelling: the code the solver was imported from
    device = jax.devices()[0]
    device_name = f"{device.device_kind} ({device.platform})"
    print(f"labelling {len(points)} points, eta = {eta:.6g} 1/m, chunks of {cfg.chunk}, "
          f"on {device_name}; solver tag {tag}", flush=True)
    t0 = time.perf_counter()
    data = W.label(points, eta, chunk_size=int(cfg.chunk), out_dir=out / "chunks", tag=tag,
                   labeller=labeller, progress=lambda line: print(line, flush=True))
    wall = time.perf_counter() - t0
    data = W.split(data, float(cfg.heldout_fraction), int(cfg.split_seed))
    counts = collections.Counter(release.ReleaseStatus(int(st)).name for st in data.status)
    labelling = {
        "n": int(len(points)), "feasible_fraction": float(data.feasible.mean()),
        "seconds": round(data.seconds, 1), "seconds_this_run": round(wall, 1),
        "points_per_s": round(len(points) / max(data.seconds, 1e-9), 2),
        "device": device_name, "statuses": dict(sorted(counts.items())),
        "solver": solver_state, "chunk": int(cfg.chunk), "tag": tag,
    }
    print("labels", json.dumps(labelling), flush=True)
    W.save_labels(out / "labels.npz", data, {"config": OmegaConf.to_yaml(cfg), **labelling})

    train = ~data.heldout
    em = {k: cfg.mixture[k] for k in EM_KEYS if k in cfg.mixture}
    em["reg_covar"], em["tol"] = float(em["reg_covar"]), float(em["tol"])
    t0 = time.perf_counter()
    ws, res = W.fit_workspace(data.points[train], data.feasible[train], eta=eta,
                              n_components=tuple(cfg.n_components), seed=int(cfg.fit_seed),
                              pass_fraction=float(cfg.pass_fraction), **em)
    fit_s = time.perf_counter() - t0
    train_recall = float(np.mean(np.asarray(ws.is_tossable(data.points[train & data.feasible]))))
    heldout = W.evaluate(ws, data.points[data.heldout], data.feasible[data.heldout])
    fit = {"n_components": ws.n_components, "delta": float(ws.threshold),
           "delta_relative": ws.info["delta_relative"], "fit_s": round(fit_s, 1),
           "n_train": int(train.sum()), "n_feasible_train": ws.info["n_feasible"],
           "train_recall": train_recall, "bic": ws.info["bic"]}
    print("fit", json.dumps(fit), flush=True)
    print("heldout", json.dumps(heldout), flush=True)
    info = {**ws.info, "config": OmegaConf.to_container(cfg, resolve=True),
            "labelling": labelling, "fit": fit, "heldout": heldout, "note": str(cfg.note),
            "date": datetime.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "jax": jax.__version__}
    ws = ws._replace(info_json=type(ws.info_json)(json.dumps(info, sort_keys=True)))
    model_path = ws.save(out / cfg.model_name)
    metrics = {"eta": eta, "labelling": labelling, "fit": fit, "heldout": heldout}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    print(f"wrote {model_path} and {out / 'metrics.json'}", flush=True)

    written = figures(ws, data, cfg.figures, out)
    if cfg.copy_figures_to:
        dest = root / cfg.copy_figures_to
        dest.mkdir(parents=True, exist_ok=True)
        for p in written:
            shutil.copy(p, dest / p.name)
        print(f"copied {len(written)} figures to {dest}", flush=True)
    if cfg.copy_model_to:
        dest = root / cfg.copy_model_to
        shutil.copy(model_path, dest)
        print(f"copied the model to {dest}", flush=True)
    return metrics


# --------------------------------------------------------------------------------------------
# Figures (the paper's Fig. 12-13, the tray plane, ROC)


def figures(ws, data, fcfg, out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxtoss.learning import mixture
    from jaxtoss.planning import workspace as W

    written = []
    x, f = data.points, data.feasible
    lo, hi = x.min(axis=0), x.max(axis=0)

    # Fig. 12: samples in 3-D, feasible red, infeasible blue.
    k = min(int(fcfg.n_samples), len(x))
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for sel, color, name in ((~f[:k], "tab:blue", "not feasible"), (f[:k], "tab:red",
                                                                    "feasible")):
        ax.scatter(*x[:k][sel].T, s=2, color=color, alpha=0.5 if color == "tab:blue" else 0.8,
                   label=f"{name} ({int(sel.sum())})")
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.set_title(f"Fig. 12: {k} of {len(x)} samples, eta = {data.eta:.4f} 1/m")
    ax.legend(loc="upper left", fontsize=8)
    written.append(_save(fig, out / fcfg.samples))

    # Fig. 13: projections of the feasible points (top) and the marginal likelihood (bottom).
    pairs = ((0, 1), (0, 2), (1, 2))
    axis_name = "xyz"
    fig, axes = plt.subplots(2, 3, figsize=(13, 8))
    for j, (a, b) in enumerate(pairs):
        top, bottom = axes[0, j], axes[1, j]
        top.scatter(x[f, a], x[f, b], s=1, color="tab:red", alpha=0.4)
        ga, gb = np.meshgrid(np.linspace(lo[a], hi[a], 160), np.linspace(lo[b], hi[b], 160))
        marg = mixture.marginal(ws.gmm, (a, b))
        dens = np.exp(np.asarray(mixture.log_prob(marg, np.stack([ga, gb], -1).astype(
            np.asarray(ws.gmm.means).dtype))))
        cs = bottom.contourf(ga, gb, dens, levels=20, cmap="jet")
        fig.colorbar(cs, ax=bottom, label="marginal likelihood (1/m^2)")
        for axx, title in ((top, "feasible positions"), (bottom, "GMM likelihood")):
            axx.set(xlabel=f"{axis_name[a]} (m)", ylabel=f"{axis_name[b]} (m)",
                    xlim=(lo[a], hi[a]), ylim=(lo[b], hi[b]))
            axx.set_title(f"({'abc'[j] if axx is top else 'def'[j]}) {title}, "
                          f"{axis_name[a].upper()}{axis_name[b].upper()}", fontsize=9)
            axx.set_aspect("equal")
    fig.suptitle(f"Fig. 13: {int(f.sum())} feasible positions and the likelihood of the "
                 f"K = {ws.n_components} GMM (marginals over the third axis)")
    written.append(_save(fig, out / fcfg.contours))

    # The tray surface: the 3-D likelihood at z = tray_z, delta and the held-out labels there.
    z0 = float(fcfg.tray_z)
    gx, gy = np.meshgrid(np.linspace(max(lo[0], 0.0), hi[0], 200), np.linspace(lo[1], hi[1], 200))
    grid = np.stack([gx, gy, np.full_like(gx, z0)], -1)
    lik = np.asarray(ws.likelihood(grid))
    fig, ax = plt.subplots(figsize=(7, 6))
    cs = ax.contourf(gx, gy, lik, levels=20, cmap="jet")
    fig.colorbar(cs, ax=ax, label="likelihood (1/m^3)")
    ax.contour(gx, gy, lik, levels=[float(ws.threshold)], colors="w", linewidths=2)
    near = np.abs(x[:, 2] - z0) < 0.05
    ax.scatter(*x[near & f, :2].T, s=6, color="k", marker="o", label="feasible, |z - z0| < 5 cm")
    ax.scatter(*x[near & ~f, :2].T, s=6, color="w", marker="x", label="not feasible")
    ax.axvline(0.75, color="m", ls="--", label="conveyor line x = 0.75 m")
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax.set_title(f"likelihood at the tray surface z = {z0} m; white: delta = "
                 f"{float(ws.threshold):.3g}", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    written.append(_save(fig, out / fcfg.tray_plane))

    # ROC on the held-out labels.
    h = data.heldout
    ll = np.asarray(ws.log_likelihood(x[h]), np.float64)
    fpr, tpr, _ = W.roc_curve(ll, f[h])
    m = W.evaluate(ws, x[h], f[h])
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(fpr, tpr, label=f"AUC = {m['auc']:.4f}")
    ax.plot([m["false_positive_rate"]], [m["recall"]], "ro",
            label=f"delta = {float(ws.threshold):.3g}: recall {m['recall']:.3f}, "
                  f"precision {m['precision']:.3f}")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set(xlabel="false positive rate", ylabel="true positive rate (recall)",
           title=f"held-out ROC of is_tossable, {int(h.sum())} points")
    ax.legend(fontsize=8, loc="lower right")
    written.append(_save(fig, out / fcfg.roc))
    return written


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


jaxtoss_config.register()  # the settings classes as structured configs (group "release")


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="workspace", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
