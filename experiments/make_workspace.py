"""Learn the tossable workspace (Sec. 5): sample, label, fit, validate, draw Fig. 12-13.

Steps (configuration: ``configs/workspace.yaml``; every library setting comes from
``jaxtoss.planning.workspace.WorkspaceConfig`` as the structured config ``workspace``):

1. ``n`` positions from ``jaxtoss.planning.workspace.sample_points`` (the sector
   ``workspace.sampling``; key ``jax.random.key(seed)``; the first ``n`` points are the same
   for every larger ``n``).
2. Labels from ``jaxtoss.planning.release.solve_release_batch`` (Algorithm 1 with ``release``
   settings, the ``object``'s box) in chunks of ``workspace.chunk_size`` points, one file per
   chunk under ``out_dir/chunks`` (named by a digest of the chunk's points, eta, the solver
   settings and the solver's source files, ``SOLVER_SOURCES``): an interrupted run resumes, a
   rerun with a larger ``n`` labels only the new points, a changed solver labels everything
   again. Progress lines give the rate and the time to go. All labels are saved to
   ``out_dir/labels.npz`` with the held-out split (``workspace.heldout_fraction``).
3. ``fit_workspace`` on the feasible training points: BIC over ``workspace.n_components``,
   delta so that ``workspace.pass_fraction`` of them pass.
4. Held-out validation: recall, precision, accuracy, ROC curve and AUC of ``is_tossable``.
5. Figures: Fig. 12 (samples, feasible red / infeasible blue), Fig. 13 (projections of the
   feasible points and the likelihood contours of the marginal mixture in XY, XZ, YZ), the
   likelihood on the tray surface ``z = tray_z`` with the conveyor line, the ROC curve; copied
   to ``copy_figures_to``. Each figure function returns the figure and the data it drew (the
   tests compare both with the library).
6. The model (configuration, timings and metrics in its ``info``) to ``out_dir/model_name``,
   also to ``copy_model_to`` when set; ``metrics.json`` beside it.

Labels are decisive (``jaxtoss.planning.workspace_labels``): the reach certificate
(``assets/reach_bound.npz``) first, then the solver, then restarts of the undecided points
(``workspace.labels.*``); ``labels`` in ``metrics.json`` gives the certified and undecided
fractions.

Usage: ``python experiments/make_workspace.py n=4000 workspace.chunk_size=128``;
``python experiments/make_workspace.py mode=reach_bound`` rebuilds the reach tables.
"""

from __future__ import annotations

import collections
import dataclasses
import datetime
import hashlib
import inspect
import json
import os
import pathlib
import platform
import time

import hydra
import jax
import numpy as np
from _common import device_name, git_state, save_figure, toss_object, use_x64
from omegaconf import DictConfig, OmegaConf

from jaxtoss import config as jaxtoss_config

SOLVER_SOURCES = ("jaxtoss/_checks.py", "jaxtoss/_precision.py", "jaxtoss/status.py",
                  "jaxtoss/resources.py", "jaxtoss/flight/*.py", "jaxtoss/learning/*.py",
                  "jaxtoss/planning/qp*.py",
                  "jaxtoss/planning/release*.py", "jaxtoss/planning/reach_*.py",
                  "jaxtoss/planning/workspace_labels.py", "jaxtoss/robot/*.py",
                  "assets/throwing_map.npz", "assets/reach_bound.npz", "assets/*.urdf",
                  "assets/*.xml")
"""What the labels depend on besides the settings: chunk files are reused only when these
files are byte-for-byte the ones that labelled them (their digest is part of the tag)."""

CONVEYOR_X = 0.75
"""x of the conveyor line (m), the tray's path in the default scene (setup.md)."""

TRAY_SLAB = 0.05
"""Half-thickness (m) of the slab about the tray plane whose held-out labels are drawn."""

CONTOUR_GRID = 160
"""Grid points per axis of the Fig. 13 likelihood contours."""

TRAY_GRID = 200
"""Grid points per axis of the tray-plane likelihood."""

CONTOUR_LEVELS = 20
"""Filled contour levels of the likelihood figures."""

FIGURE_DPI = 90


def _solver_digest(root: pathlib.Path) -> str:
    h = hashlib.sha1()
    for pattern in SOLVER_SOURCES:
        for path in sorted(root.glob(pattern)):
            h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:10]


def _fmt(value, spec=".3f") -> str:
    """A metric for a label; undefined metrics (None) print as n/a."""
    return "n/a" if value is None else format(value, spec)


def build_reach_bound(cfg: DictConfig, root: pathlib.Path) -> pathlib.Path:
    """``mode=reach_bound``: the reach tables of ``reach_spins`` (``workspace.labels.reach``
    settings, keys ``jax.random.key(reach_seed + i)``) to ``reach_out``."""
    from jaxtoss.planning import reach_bound as RB
    from jaxtoss.planning import reach_support as RS
    from jaxtoss.planning import workspace as W
    from jaxtoss.robot import DualArm

    wcfg = jaxtoss_config.build(W.WorkspaceConfig, cfg.workspace, where="workspace")
    tables = []
    for i, spin in enumerate(cfg.reach_spins):
        rcfg = dataclasses.replace(wcfg.labels.reach, max_release_spin=float(spin))
        t0 = time.perf_counter()
        table = RS.build(key=jax.random.key(int(cfg.reach_seed) + i), config=rcfg,
                         progress=lambda line: print(line, flush=True))
        ratio, inside = RS.coverage(table, DualArm.default(),
                                    jax.random.key(int(cfg.reach_seed) + 100 + i),
                                    int(cfg.reach_check), rcfg)
        print(f"spin {spin}: {len(table.cells)} cells in {time.perf_counter() - t0:.0f} s; "
              f"fresh configurations in the table {inside.mean():.4f}, largest support over "
              f"the table (before the margin) {np.max(ratio[inside]):.4f}", flush=True)
        tables.append(table)
    return RB.save_all(root / cfg.reach_out, tables)


def run(cfg: DictConfig) -> dict:
    use_x64(cfg.x64)
    if cfg.mode == "reach_bound":
        path = build_reach_bound(cfg, pathlib.Path(hydra.utils.get_original_cwd()))
        print(f"wrote {path}", flush=True)
        return {"reach_bound": str(path)}
    from jaxtoss.learning import mixture
    from jaxtoss.planning import release
    from jaxtoss.planning import workspace as W

    out = pathlib.Path(hydra.utils.to_absolute_path(cfg.out_dir))
    out.mkdir(parents=True, exist_ok=True)
    root = pathlib.Path(hydra.utils.get_original_cwd())
    wcfg = jaxtoss_config.build(W.WorkspaceConfig, cfg.workspace, where="workspace")
    rcfg = jaxtoss_config.build(release.ReleaseConfig, cfg.release, where="release")
    obj = toss_object(cfg.object)
    eta = float(obj.eta if cfg.eta is None else cfg.eta)
    backend = cfg.backend or inspect.signature(
        release.solve_release_batch).parameters["backend"].default
    s = wcfg.sampling
    points = W.sample_points(int(cfg.n), key=jax.random.key(int(cfg.seed)), reach=s.reach,
                             half_angle=s.half_angle, center=s.center, z_range=s.z_range)
    tag_text = json.dumps({"release": repr(rcfg), "labels": repr(wcfg.labels),
                           "backend": backend, "box": obj.size,
                           "x64": bool(cfg.x64), "sources": _solver_digest(root)},
                          sort_keys=True)
    tag = hashlib.sha1(tag_text.encode()).hexdigest()[:10]

    from jaxtoss.planning import workspace_labels as WL

    # certificate first, then the solver, then restarts of the undecided points only
    devices = None if cfg.get("devices") is None else int(cfg.devices)
    sharded = {} if devices is None else {"devices": devices, "method": "vmap"}
    if cfg.get("method") is not None:  # the batch method of the solves (vmap, loop, queue)
        sharded["method"] = str(cfg.method)
    labeller = WL.decisive_labeller(rcfg, wcfg.labels, backend=backend, box_size=obj.size,
                                    progress=lambda line: print(f"  {line}", flush=True),
                                    **sharded)

    solver_state = git_state(root)  # before labelling: the code the solver was imported from
    device = device_name()
    print(f"labelling {len(points)} points, eta = {eta:.6g} 1/m, chunks of {wcfg.chunk_size}, "
          f"on {device}; solver tag {tag}", flush=True)
    t0 = time.perf_counter()
    data = W.label(points, eta, chunk_size=wcfg.chunk_size, out_dir=out / "chunks", tag=tag,
                   labeller=labeller, progress=lambda line: print(line, flush=True))
    wall = time.perf_counter() - t0
    data = W.split(data, wcfg.heldout_fraction, key=jax.random.key(int(cfg.split_seed)))
    counts = collections.Counter(release.ReleaseStatus(int(st)).name for st in data.status)
    certified = (data.iterations == 0) & (data.status == release.ReleaseStatus.NO_FEASIBLE_VELOCITY)
    labelling = {
        "n": len(points), "feasible_fraction": float(data.feasible.mean()),
        "seconds": round(data.seconds, 1), "seconds_this_run": round(wall, 1),
        "points_per_s": round(len(points) / max(data.seconds, 1e-9), 2),
        "device": device, "statuses": dict(sorted(counts.items())),
        "certified_fraction": float(certified.mean()),
        "undecided_fraction": float(WL.undecided(data.status).mean()),
        "solver": solver_state, "chunk": wcfg.chunk_size, "tag": tag, "backend": backend,
    }
    print("labels", json.dumps(labelling), flush=True)
    W.save_labels(out / "labels.npz", data, {"config": OmegaConf.to_yaml(cfg), **labelling})

    train = ~data.heldout
    t0 = time.perf_counter()
    ws, _ = W.fit_workspace(data.points[train], data.feasible[train],
                            key=jax.random.key(int(cfg.fit_seed)), eta=eta,
                            n_components=wcfg.n_components, pass_fraction=wcfg.pass_fraction,
                            em_config=jaxtoss_config.build(mixture.EMConfig, cfg.mixture,
                                                           where="mixture"),
                            devices=devices)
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
            "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores", "jax": jax.__version__}
    ws = ws.replace(info=info)
    model_path = ws.save(out / cfg.model_name)
    metrics = {"eta": eta, "labelling": labelling, "fit": fit, "heldout": heldout}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    print(f"wrote {model_path} and {out / 'metrics.json'}", flush=True)

    copy_to = root / cfg.copy_figures_to if cfg.copy_figures_to else None
    written = figures(ws, data, cfg.figures, out, copy_to=copy_to)
    if copy_to:
        print(f"copied {len(written)} figures to {copy_to}", flush=True)
    if cfg.copy_model_to:
        dest = root / cfg.copy_model_to
        dest.write_bytes(model_path.read_bytes())
        print(f"copied the model to {dest}", flush=True)
    return metrics


# --------------------------------------------------------------------------------------------
# Figures (the paper's Fig. 12-13, the tray plane, ROC): each returns (figure, data drawn)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def samples_figure(data, n_samples: int):
    """Fig. 12: the first ``n_samples`` samples in 3-D, feasible red, infeasible blue.

    Returns:
      ``(figure, {"feasible": (F, 3), "infeasible": (I, 3)})``, the points drawn.
    """
    plt = _pyplot()
    x, f = data.points, data.feasible
    k = min(int(n_samples), len(x))
    drawn = {"infeasible": x[:k][~f[:k]], "feasible": x[:k][f[:k]]}
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for name, color, alpha in (("infeasible", "tab:blue", 0.5), ("feasible", "tab:red", 0.8)):
        pts = drawn[name]
        ax.scatter(*pts.T, s=2, color=color, alpha=alpha, label=f"{name} ({len(pts)})",
                   gid=name)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.set_title(f"Fig. 12: {k} of {len(x)} samples, eta = {data.eta:.4f} 1/m")
    ax.legend(loc="upper left", fontsize=8)
    return fig, drawn


def marginal_density(ws, dims, lo, hi, n: int = CONTOUR_GRID):
    """The marginal mixture density (1/m^2) over the axes ``dims`` on an ``n x n`` grid.

    Returns:
      ``(grid_a (n, n), grid_b (n, n), density (n, n))``.
    """
    from jaxtoss.learning import mixture

    a, b = dims
    ga, gb = np.meshgrid(np.linspace(lo[a], hi[a], n), np.linspace(lo[b], hi[b], n))
    marg = mixture.marginal(ws.gmm, (a, b))
    pts = np.stack([ga, gb], -1).astype(np.asarray(ws.gmm.means).dtype)
    return ga, gb, np.exp(np.asarray(mixture.log_prob(marg, pts)))


def contours_figure(ws, data):
    """Fig. 13: projections of the feasible points (top) and the marginal likelihood (bottom).

    Returns:
      ``(figure, panels)``: per projection ``{"dims", "points" (F, 2), "grid_a", "grid_b",
      "density"}``.
    """
    plt = _pyplot()
    x, f = data.points, data.feasible
    lo, hi = x.min(axis=0), x.max(axis=0)
    axis_name = "xyz"
    fig, axes = plt.subplots(2, 3, figsize=(13, 8))
    panels = []
    for j, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
        top, bottom = axes[0, j], axes[1, j]
        pts = x[f][:, [a, b]]
        top.scatter(*pts.T, s=1, color="tab:red", alpha=0.4, gid=f"points{a}{b}")
        ga, gb, dens = marginal_density(ws, (a, b), lo, hi)
        cs = bottom.contourf(ga, gb, dens, levels=CONTOUR_LEVELS, cmap="jet")
        cs.set_gid(f"density{a}{b}")
        fig.colorbar(cs, ax=bottom, label="marginal likelihood (1/m^2)")
        for axx, title in ((top, "feasible positions"), (bottom, "GMM likelihood")):
            axx.set(xlabel=f"{axis_name[a]} (m)", ylabel=f"{axis_name[b]} (m)",
                    xlim=(lo[a], hi[a]), ylim=(lo[b], hi[b]))
            axx.set_title(f"({'abc'[j] if axx is top else 'def'[j]}) {title}, "
                          f"{axis_name[a].upper()}{axis_name[b].upper()}", fontsize=9)
            axx.set_aspect("equal")
        panels.append({"dims": (a, b), "points": pts, "grid_a": ga, "grid_b": gb,
                       "density": dens})
    fig.suptitle(f"Fig. 13: {int(f.sum())} feasible positions and the likelihood of the "
                 f"K = {ws.n_components} GMM (marginals over the third axis)")
    return fig, panels


def tray_plane_figure(ws, data, tray_z: float):
    """The 3-D likelihood at ``z = tray_z``, the delta contour and the labels near the plane.

    Returns:
      ``(figure, {"grid_x", "grid_y", "likelihood" (TRAY_GRID, TRAY_GRID), "threshold"})``.
    """
    plt = _pyplot()
    x, f = data.points, data.feasible
    lo, hi = x.min(axis=0), x.max(axis=0)
    z0 = float(tray_z)
    gx, gy = np.meshgrid(np.linspace(max(lo[0], 0.0), hi[0], TRAY_GRID),
                         np.linspace(lo[1], hi[1], TRAY_GRID))
    grid = np.stack([gx, gy, np.full_like(gx, z0)], -1)
    lik = np.asarray(ws.likelihood(grid))
    delta = float(ws.threshold)
    fig, ax = plt.subplots(figsize=(7, 6))
    cs = ax.contourf(gx, gy, lik, levels=CONTOUR_LEVELS, cmap="jet")
    cs.set_gid("likelihood")
    fig.colorbar(cs, ax=ax, label="likelihood (1/m^3)")
    edge = ax.contour(gx, gy, lik, levels=[delta], colors="w", linewidths=2)
    edge.set_gid("threshold")
    near = np.abs(x[:, 2] - z0) < TRAY_SLAB
    ax.scatter(*x[near & f, :2].T, s=6, color="k", marker="o",
               label=f"feasible, |z - z0| < {TRAY_SLAB * 100:g} cm", gid="feasible")
    ax.scatter(*x[near & ~f, :2].T, s=6, color="w", marker="x", label="not feasible",
               gid="infeasible")
    ax.axvline(CONVEYOR_X, color="m", ls="--", label=f"conveyor line x = {CONVEYOR_X} m",
               gid="conveyor")
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax.set_title(f"likelihood at the tray surface z = {z0} m; white: delta = {delta:.3g}",
                 fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    return fig, {"grid_x": gx, "grid_y": gy, "likelihood": lik, "threshold": delta}


def roc_figure(ws, data):
    """The held-out ROC curve of the log-likelihood with the operating point at delta.

    Returns:
      ``(figure, {"fpr", "tpr", "metrics"})``: the curve and ``workspace.evaluate``'s dict.
    """
    from jaxtoss.planning import workspace as W

    plt = _pyplot()
    x, f, h = data.points, data.feasible, data.heldout
    ll = np.asarray(ws.log_likelihood(x[h]), np.float64)
    fpr, tpr, _ = W.roc_curve(ll, f[h])
    m = W.evaluate(ws, x[h], f[h])
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(fpr, tpr, label=f"AUC = {_fmt(m['auc'], '.4f')}", gid="roc")
    ax.plot([m["false_positive_rate"] or 0.0], [m["recall"] or 0.0], "ro", gid="delta",
            label=f"delta = {float(ws.threshold):.3g}: recall {_fmt(m['recall'])}, "
                  f"precision {_fmt(m['precision'])}")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set(xlabel="false positive rate", ylabel="true positive rate (recall)",
           title=f"held-out ROC of is_tossable, {int(h.sum())} points")
    ax.legend(fontsize=8, loc="lower right")
    return fig, {"fpr": fpr, "tpr": tpr, "metrics": m}


def figures(ws, data, fcfg, out: pathlib.Path, copy_to=None) -> list[pathlib.Path]:
    """Draw the four figures, write them into ``out`` (and copies into ``copy_to``)."""
    made = ((samples_figure(data, fcfg.n_samples)[0], fcfg.samples),
            (contours_figure(ws, data)[0], fcfg.contours),
            (tray_plane_figure(ws, data, fcfg.tray_z)[0], fcfg.tray_plane),
            (roc_figure(ws, data)[0], fcfg.roc))
    written = []
    for fig, name in made:
        fig.tight_layout()
        written.append(save_figure(fig, out / name, copy_to=copy_to, dpi=FIGURE_DPI))
    return written


jaxtoss_config.register()  # the settings classes as structured configs (workspace, release, ...)


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="workspace", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
