"""Campaigns: many episodes of a few conditions into one table, in resumable chunks, and the
paper's figures of them.

A campaign is a list of conditions (a belt speed and whether the controller adapts, each a
``Scenario`` and the flag), each run for ``n_episodes`` episodes through
``jaxtoss.sim.simulate`` and appended to one CSV table, ``chunk_size`` episodes at a time
(``run_condition``). Episode ``i`` of a condition uses ``jax.random.split(key, n_episodes)[i]``
(passed to ``simulate`` as ``keys``), so the table is the same whether it was written in one go
or in chunks over several runs. Each row carries the condition's labels (``speed``,
``adaptation``), the episode's index and a ``run`` fingerprint (a hash of everything that
decides the numbers: scenario, settings, backend, key, count); a run resumes after the
episodes of its fingerprint already in the table, and rows of another fingerprint (an older
setting) are kept but not counted. The columns are ``jaxtoss.sim.as_columns``'s.

Figures (PNG, matplotlib): ``figure_error_per_speed`` (the paper's Fig. 18: landing error
along the tray's x (the tossing direction) and y (the belt) per belt speed, mean and standard
deviation, with the fractions within 0.05 m and at rest in the tray) and
``figure_error_histograms`` (Fig. 22: histograms of the landing error's norm and of its two
components, with and without adaptation).

References:
  M. Bombile, A. Billard, Sec. 7.1-7.2, Fig. 18, 22.
"""

from __future__ import annotations

import csv
import hashlib
import math
import pathlib
from collections.abc import Callable

import jax
import numpy as np

from jaxtoss.sim import episodes as EP
from jaxtoss.sim import simulation as SIM

__all__ = ["condition_stats", "fingerprint", "figure_error_histograms", "figure_error_per_speed",
           "read_table", "run_condition"]

#: The label columns of a condition, first in every row.
LABELS = ("speed", "adaptation")
#: The radius of the paper's success fraction (m, Sec. 7.1: "within 5 cm").
SUCCESS_RADIUS = 0.05


def fingerprint(*parts) -> str:
    """A short hash of the ``repr`` of everything that decides a condition's numbers."""
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def read_table(path) -> list[dict]:
    """The rows of a campaign table (dicts of strings); [] when the file does not exist."""
    path = pathlib.Path(path)
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _cell(v):
    if isinstance(v, bool | np.bool_):
        return int(v)
    if isinstance(v, np.integer | int):
        return int(v)
    if isinstance(v, np.floating | float):
        return repr(float(v))
    return v


def _append(path: pathlib.Path, rows: list[dict]):
    if not rows:
        return
    names = list(rows[0])
    exists = path.exists() and path.stat().st_size > 0
    if exists:
        with path.open(newline="") as f:
            header = next(csv.reader(f))
        if header != names:
            raise ValueError(f"path: {path} holds a table with other columns; use another file")
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as f:
        w = csv.writer(f)
        if not exists:
            w.writerow(names)
        for r in rows:
            w.writerow([_cell(r[n]) for n in names])


def run_condition(path, scenario, *, speed: float, adaptation: bool, n_episodes: int,
                  chunk_size: int, key, run_id: str,
                  report: Callable[[str], None] | None = None, **simulate_kwargs) -> int:
    """Run one condition's missing episodes into the table at ``path``, chunk by chunk.

    Args:
      path: the CSV table (created, or appended to).
      scenario: the condition's ``Scenario``.
      speed, adaptation: its labels (the belt speed (m/s); the controller adapts).
      n_episodes: episodes of the condition in all; chunk_size: episodes per ``simulate``
        call (a chunk is written when done: the unit of resumption).
      key: JAX PRNG key of the condition; episode ``i`` uses ``split(key, n_episodes)[i]``.
      run_id: the condition's fingerprint (``fingerprint(...)``), written in every row.
      report: called with one line per chunk.
      simulate_kwargs: passed on to ``jaxtoss.sim.simulate`` (backend, physics, models,
        progress, ...).

    Returns:
      The number of episodes run now (0 when the table had them all).

    Raises:
      ValueError: bad counts, or a table at ``path`` with other columns.
    """
    for name, v in (("n_episodes", n_episodes), ("chunk_size", chunk_size)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise ValueError(f"{name}: expected an int >= 1, got {v!r}")
    path = pathlib.Path(path)
    done = {int(r["episode"]) for r in read_table(path) if r.get("run") == run_id}
    start = 0
    while start in done:
        start += 1
    if start < len(done):
        raise ValueError(f"path: the episodes of run {run_id} in {path} are not 0..k-1")
    keys = jax.random.split(key, int(n_episodes))
    ran = 0
    for a in range(start, int(n_episodes), int(chunk_size)):
        b = min(a + int(chunk_size), int(n_episodes))
        ep = SIM.simulate(scenario, keys=keys[a:b], adaptation=adaptation, **simulate_kwargs)
        cols = EP.as_columns(ep)
        rows = [{"speed": float(speed), "adaptation": bool(adaptation), "episode": a + i,
                 "run": run_id, **{n: c[i] for n, c in cols.items()}} for i in range(b - a)]
        _append(path, rows)
        ran += b - a
        if report is not None:
            ok = float(np.mean(np.asarray(ep.status) == EP.EpisodeStatus.OK))
            report(f"speed {speed:.2f} m/s, adaptation {adaptation}: {b}/{n_episodes} "
                     f"episodes (this chunk: {ok:.0%} in the tray)")
    return ran


def _columns(rows: list[dict], run_ids=None) -> dict[str, np.ndarray]:
    rows = [r for r in rows if run_ids is None or r["run"] in run_ids]

    def col(name, cast=float):
        return np.asarray([cast(r[name]) for r in rows])

    out = {"speed": col("speed"), "adaptation": col("adaptation", lambda v: bool(int(v))),
           "ex": col("landing_error_x"), "ey": col("landing_error_y"),
           "norm": col("landing_error_norm")}
    out["rests"] = col("rests_in_tray", lambda v: bool(int(v))) if rows and \
        "rests_in_tray" in rows[0] else None
    return out


def condition_stats(rows: list[dict], run_ids=None) -> list[dict]:
    """Per (speed, adaptation): ``n``, mean and std of the error's x and y and norm (over the
    landed episodes, m), fractions within ``SUCCESS_RADIUS`` and at rest in the tray."""
    c = _columns(rows, run_ids)
    out = []
    for s, a in sorted({(float(s), bool(a)) for s, a in zip(c["speed"], c["adaptation"],
                                                              strict=True)}):
        m = (c["speed"] == s) & (c["adaptation"] == a)
        landed = m & np.isfinite(c["norm"])
        n = int(m.sum())
        out.append({
            "speed": s, "adaptation": a, "n": n, "landed": int(landed.sum()),
            "mean_x": float(np.mean(c["ex"][landed])) if landed.any() else math.nan,
            "std_x": float(np.std(c["ex"][landed])) if landed.any() else math.nan,
            "mean_y": float(np.mean(c["ey"][landed])) if landed.any() else math.nan,
            "std_y": float(np.std(c["ey"][landed])) if landed.any() else math.nan,
            "mean_norm": float(np.mean(c["norm"][landed])) if landed.any() else math.nan,
            "within": float(np.sum(c["norm"][m] <= SUCCESS_RADIUS) / max(n, 1)),
            "rests": (float(np.mean(c["rests"][m])) if c["rests"] is not None else math.nan),
        })
    return out


def figure_error_per_speed(rows: list[dict], path, run_ids=None, title: str = ""):
    """Fig. 18: the landing error's x and y (tray frame) per belt speed (PNG at ``path``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = [s for s in condition_stats(rows, run_ids) if s["adaptation"]] or \
        condition_stats(rows, run_ids)
    v = np.asarray([s["speed"] for s in stats])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, comp, label in ((axes[0], "x", "across the belt (tossing direction)"),
                            (axes[1], "y", "along the belt")):
        mean = np.asarray([s[f"mean_{comp}"] for s in stats]) * 100
        std = np.asarray([s[f"std_{comp}"] for s in stats]) * 100
        ax.errorbar(v, mean, yerr=std, fmt="o-", capsize=4)
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.set_xlabel("belt speed (m/s)")
        ax.set_ylabel(f"landing error e_{comp} (cm)")
        ax.set_title(label)
    txt = ", ".join(f"{s['speed']:.2f}: {s['within']:.0%} / {s['rests']:.0%}" for s in stats)
    fig.suptitle((title + "\n" if title else "") +
                 f"within {SUCCESS_RADIUS * 100:.0f} cm / at rest in the tray: {txt}",
                 fontsize=8)
    return _save(fig, path)


def _save(fig, path) -> pathlib.Path:
    """Lay out, write (PNG, 110 dpi, parent folders made) and close a figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_error_histograms(rows: list[dict], path, run_ids=None, title: str = ""):
    """Fig. 22: histograms of the landing error (norm, x, y) with and without adaptation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = _columns(rows, run_ids)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for a, color in ((True, "tab:blue"), (False, "tab:orange")):
        m = (c["adaptation"] == a) & np.isfinite(c["norm"])
        if not m.any():
            continue
        within = float(np.mean(c["norm"][c["adaptation"] == a] <= 2 * SUCCESS_RADIUS))
        label = f"{'with' if a else 'without'} adaptation (n {int(m.sum())}, " \
                f"{within:.0%} within {2 * SUCCESS_RADIUS * 100:.0f} cm)"
        for ax, key in zip(axes, ("norm", "ex", "ey"), strict=True):
            ax.hist(c[key][m] * 100, bins=20, alpha=0.6, color=color, label=label)
    for ax, name in zip(axes, ("|e|", "e_x", "e_y"), strict=True):
        ax.set_xlabel(f"landing error {name} (cm)")
        ax.set_ylabel("episodes")
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)
