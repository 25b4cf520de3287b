"""Gathering run directories into one table, and the results page beside the paper's figures.

``gather(paths)`` reads every ``summary.json`` below the given run directories
(``jaxtoss.studies.runner``), keeps one row per study setting (the newest run of each
fingerprint) and flattens it: the setting (belt, speed, object, adaptation, strategy,
factor), the episode count, the mean landing error with its Student-t interval, the fractions
within the radii and in the tray with their Wilson intervals (Sec. 7's statistics,
``jaxtoss.sim.summarize``), the statuses, backend, device, host, jax version and date.
``write_table`` writes the rows as CSV and ``read_table`` reads them back; ``merge_rows``
keeps an earlier table's rows for settings no run directory at hand covers (run directories are
not in git: a re-run of one study must not drop the others from the page); ``paper_results``
reads the paper's headline figures (``reference/paper-results.md``, rows R1-R13);
``draw_figures`` draws one PNG per study; ``results_page`` writes the page: per experiment,
the paper's figure quoted with its source beside jaxtoss's numbers.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
from collections.abc import Iterable, Sequence

from jaxtoss.sim.episodes import wilson_interval
from jaxtoss.studies import runner as R
from jaxtoss.studies import shards as SH

__all__ = ["COLUMNS", "EXPERIMENTS", "draw_figures", "gather", "merge_rows", "paper_results",
           "pooled", "read_table", "results_page", "write_table"]

#: The experiments of the page, in order: study name -> (heading, what the rows vary).
EXPERIMENTS = {
    "constant_speed": ("Sec. 7.1: constant belt speed (Fig. 16-19)", "target_speed"),
    "perturbed": ("Sec. 7.2: perturbed belt speed, with and without adaptation (Fig. 20-22)",
                  "adaptation"),
    "pull_back": ("Sec. 7.2.2: tray pulled back during the approach (Fig. 23-24)",
                  "target_speed"),
    "toss_vs_place": ("Sec. 7.3: toss against place (Fig. 25-27)", "strategy"),
    "sensitivity": ("Beyond the paper: sensitivity, one factor at a time", "factor_value"),
    "objects": ("Beyond the paper: the objects of setup.md", "object"),
}

#: Columns of the gathered table, in order.
COLUMNS = ("study", "section", "figures", "paper", "state", "outcome", "belt", "target_speed",
           "object", "adaptation", "strategy", "factor", "factor_value", "n_episodes",
           "landed", "mean_error_m", "mean_error_lo", "mean_error_hi", "within_0.05",
           "within_0.05_lo", "within_0.05_hi", "within_0.10", "within_0.10_lo",
           "within_0.10_hi", "in_tray", "in_tray_lo", "in_tray_hi", "release_position_p90_m",
           "cycle_time_s", "cycle_time_lo", "cycle_time_hi", "energy_j", "energy_lo",
           "energy_hi", "rests_in_tray",
           "statuses", "backend", "device", "host", "jax_version", "git", "date", "seconds",
           "error", "path")


#: Summary distributions whose means (with ``<key>_lo``, ``<key>_hi``) are table columns.
_MEANS = {"cycle_time": "cycle_time_s", "energy": "energy_j"}


def _num(x):
    """A summary's number (JSON keeps non-finite numbers as strings)."""
    if x is None:
        return None
    try:
        return float(x)
    except (TypeError, ValueError):
        return None


def _row(record: dict, path: pathlib.Path) -> dict:
    setting = record.get("setting") or {}
    row = {c: None for c in COLUMNS}
    row.update({k: record.get(k) for k in ("study", "section", "figures", "state", "outcome",
                                           "backend", "device", "host", "jax_version", "git",
                                           "date", "seconds", "error")})
    row["paper"] = " ".join(record.get("paper") or [])
    row.update({k: setting.get(k) for k in ("belt", "target_speed", "object", "adaptation",
                                            "strategy", "factor", "factor_value")})
    row["n_episodes"] = record.get("n_episodes")
    row["path"] = str(path)
    if record.get("outcome") == "not_covered":
        row["error"] = record.get("reason")
    s = record.get("summary")
    if not s:
        return row
    row["n_episodes"] = s["count"]
    row["landed"] = s["landed"]
    le = s["landing_error"]
    row["mean_error_m"] = _num(le.get("mean"))
    if le.get("mean_ci"):
        row["mean_error_lo"], row["mean_error_hi"] = (_num(v) for v in le["mean_ci"])
    for key, item in s["within"].items():
        r = f"{float(key):.2f}"
        if f"within_{r}" in row:
            row[f"within_{r}"] = item["fraction"]
            row[f"within_{r}_lo"], row[f"within_{r}_hi"] = item["ci"]
    row["in_tray"] = s["in_tray"]["fraction"]
    row["in_tray_lo"], row["in_tray_hi"] = s["in_tray"]["ci"]
    rel = s.get("release")
    if rel and rel["position_error"]["n"]:
        row["release_position_p90_m"] = rel["position_error"]["p90"]
    for key, name in _MEANS.items():
        d = s.get(key)
        if d and d.get("n"):
            row[name] = _num(d.get("mean"))
            if d.get("mean_ci"):
                row[f"{key}_lo"], row[f"{key}_hi"] = (_num(v) for v in d["mean_ci"])
    if s.get("rests_in_tray"):
        row["rests_in_tray"] = s["rests_in_tray"]["fraction"]
    row["statuses"] = ", ".join(f"{k} {v}" for k, v in s["status_counts"].items() if v)
    return row


def gather(paths: Iterable, *, include_failed: bool = True) -> list[dict]:
    """One row (``COLUMNS``) per study setting found below ``paths`` (run directories or
    folders above them): the newest run of each fingerprint; failed runs too unless
    ``include_failed`` is False; sorted by study and setting. A run split over processes
    whose shards are all there but not merged (its last process died first) is merged here
    (``jaxtoss.studies.shards``)."""
    newest: dict[tuple, tuple[str, dict]] = {}
    for root in paths:
        root = pathlib.Path(root)
        files = [root / R.SUMMARY_FILE] if (root / R.SUMMARY_FILE).is_file() else \
            sorted(root.rglob(R.SUMMARY_FILE))
        for f in files:
            rec = R.read_summary(f.parent)
            if rec and rec.get("state") == "running" and any(f.parent.glob(SH.SHARD_GLOB)):
                # a job split over processes whose last one died before merging
                try:
                    rec = SH.merge_shards(f.parent) or rec
                except ValueError:
                    pass
            if not rec or rec.get("state") == "running" or "study" not in rec:
                continue
            if rec.get("state") != "finished" and not include_failed:
                continue
            key = (rec["study"], rec.get("fingerprint") or str(f.parent))
            date = str(rec.get("date", ""))
            if key not in newest or date >= newest[key][0]:
                newest[key] = (date, _row(rec, f.parent))

    return sorted((r for _, r in newest.values()), key=_order)


def _order(row):
    v = row.get("factor_value")
    return (row["study"] or "", str(row.get("factor") or ""),
            _num(v) if _num(v) is not None else math.inf,
            _num(row.get("target_speed")) or 0.0, str(row.get("object") or ""),
            not row.get("adaptation"), str(row.get("strategy") or ""))


def write_table(rows: Sequence[dict], path) -> pathlib.Path:
    """The rows as CSV (``COLUMNS``)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r[k]) for k in COLUMNS})
    return path


#: Columns read back as text (``adaptation`` as a bool); ``_INTS`` as ints, the rest as numbers.
_TEXT = {"study", "section", "figures", "paper", "state", "outcome", "belt", "object",
         "adaptation", "strategy", "factor", "statuses", "backend", "device", "host",
         "jax_version", "git", "date", "error", "path"}
_INTS = {"n_episodes", "landed"}


def read_table(path) -> list[dict]:
    """The rows of a table ``write_table`` wrote, with their types (numbers, integral factor
    values as ints, ``adaptation`` a bool, empty cells None). A missing file gives no rows; a
    table without the ``COLUMNS`` header raises ``ValueError``."""
    path = pathlib.Path(path)
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise ValueError(f"{path}: not a results table (its header is not COLUMNS)")
        rows = []
        for raw in reader:
            row = {}
            for k in COLUMNS:
                v = raw[k]
                if v == "":
                    row[k] = None
                elif k == "adaptation":
                    row[k] = v == "True"
                elif k in _INTS or (k == "factor_value" and v.lstrip("-").isdigit()):
                    row[k] = int(float(v))
                elif k in _TEXT:
                    row[k] = v
                else:
                    row[k] = _num(v) if _num(v) is not None else v
            rows.append(row)
    return rows


def _setting_key(row) -> tuple:
    return tuple(str(row.get(k)) for k in ("study", "backend", "belt", "target_speed", "object",
                                           "adaptation", "strategy", "factor", "factor_value"))


def merge_rows(gathered: Sequence[dict], earlier: Sequence[dict]) -> tuple[list[dict], int]:
    """``gathered`` and the rows of ``earlier`` (a previous table) whose setting (study,
    backend and every setting column) none of ``gathered`` has: ``(rows, kept)``, sorted as
    ``gather`` sorts, ``kept`` the count taken from ``earlier``."""
    have = {_setting_key(r) for r in gathered}
    kept = [r for r in earlier if _setting_key(r) not in have]
    return sorted([*gathered, *kept], key=_order), len(kept)


def paper_results(path) -> dict[str, dict]:
    """The rows of ``reference/paper-results.md``: id (``"R9"``) -> ``what``, ``figure``,
    ``where`` (the paper's section)."""
    out = {}
    for line in pathlib.Path(path).read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("R") and cells[0][1:].isdigit():
            out[cells[0]] = {"what": cells[1], "figure": cells[2], "where": cells[3]}
    return out


def _pct(x, lo, hi) -> str:
    if x is None:
        return "-"
    return f"{100 * x:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def _cm(row) -> str:
    m = row.get("mean_error_m")
    if m is None:
        return "-"
    lo, hi = row.get("mean_error_lo"), row.get("mean_error_hi")
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{100 * m:.2f}"
    return f"{100 * m:.2f} [{100 * lo:.2f}, {100 * hi:.2f}]"


def _setting(row, vary) -> str:
    if vary == "factor_value":
        return f"{row.get('factor')} = {row.get('factor_value')}"
    if vary == "adaptation":
        return f"adaptation {'on' if row.get('adaptation') else 'off'}, " \
               f"{row.get('target_speed')} m/s"
    if vary == "object":
        return str(row.get("object"))
    if vary == "strategy":
        return f"{row.get('strategy')}, {row.get('target_speed')} m/s"
    return f"{row.get('target_speed'):.2f} m/s" if row.get("target_speed") is not None else "-"


_TABLE_HEAD = ("| setting | episodes | mean error (cm) [95% CI] | within 0.05 m | within 0.10 m "
               "| in tray | release p90 (mm) | statuses | backend | device | date | run (s) |\n"
               "|---|---:|---:|---:|---:|---:|---:|---|---|---|---|---:|")


def _table_line(row, vary) -> str:
    if row.get("state") != "finished" or row.get("outcome") == "not_covered":
        what = "not covered" if row.get("outcome") == "not_covered" else "FAILED"
        return (f"| {_setting(row, vary)} | - | {what}: {row.get('error') or ''} | | | | | | "
                f"{row.get('backend') or '-'} | {row.get('device') or '-'} | "
                f"{(row.get('date') or '-')[:10]} | |")
    p90 = row.get("release_position_p90_m")
    def frac(col):
        return _pct(row.get(col), row.get(f"{col}_lo"), row.get(f"{col}_hi"))

    return (f"| {_setting(row, vary)} | {row.get('n_episodes')} | {_cm(row)} | "
            f"{frac('within_0.05')} | {frac('within_0.10')} | {frac('in_tray')} | "
            f"{'-' if p90 is None else f'{1000 * p90:.1f}'} | {row.get('statuses') or '-'} | "
            f"{row.get('backend')} | {row.get('device')}, {row.get('host')} | "
            f"{(row.get('date') or '')[:10]} | {_seconds(row.get('seconds'))} |")


def _mean_ci(row, key, digits=2) -> str:
    m, lo, hi = row.get(_MEANS[key]), row.get(f"{key}_lo"), row.get(f"{key}_hi")
    if m is None:
        return "-"
    if not (_finite(lo) and _finite(hi)):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def strategy_comparison(rows: Sequence[dict]) -> list[dict]:
    """Toss against place per belt speed (the finished rows of both strategies at that
    speed): ``speed``, the rows, and the toss's relative difference in mean cycle time and
    energy (``(toss - place) / place``; None where either lacks it)."""
    done = [r for r in rows if r.get("state") == "finished"]
    out = []
    for speed in sorted({r.get("target_speed") for r in done if r.get("target_speed")
                         is not None}):
        pair = {r.get("strategy"): r for r in done if r.get("target_speed") == speed}
        if "toss" not in pair or "place" not in pair:
            continue
        t, p = pair["toss"], pair["place"]
        rel = {}
        for col in ("cycle_time_s", "energy_j"):
            a, b = t.get(col), p.get(col)
            rel[col] = (a - b) / b if a is not None and b not in (None, 0) else None
        out.append({"speed": speed, "toss": t, "place": p, "cycle": rel["cycle_time_s"],
                    "energy": rel["energy_j"]})
    return out


def _strategy_lines(rows) -> list[str]:
    pairs = strategy_comparison(rows)
    if not pairs:
        return []
    lines = ["Cycle time (standby to standby) and energy (Eq. 42) per strategy, means with "
             "95% t intervals:", "",
             "| speed (m/s) | toss cycle (s) | place cycle (s) | toss vs place | toss energy "
             "(J) | place energy (J) | toss vs place | at rest in tray (toss / place) |",
             "|---:|---:|---:|---:|---:|---:|---:|---|"]

    def rel(x):
        return "-" if x is None else f"{100 * x:+.1f}%"

    def rest(r):
        x = r.get("rests_in_tray")
        return "-" if x is None else f"{100 * x:.0f}%"

    for p in pairs:
        lines.append(f"| {p['speed']:.2f} | {_mean_ci(p['toss'], 'cycle_time')} | "
                     f"{_mean_ci(p['place'], 'cycle_time')} | {rel(p['cycle'])} | "
                     f"{_mean_ci(p['toss'], 'energy', digits=0)} | "
                     f"{_mean_ci(p['place'], 'energy', digits=0)} | {rel(p['energy'])} | "
                     f"{rest(p['toss'])} / {rest(p['place'])} |")
    cyc = [p["cycle"] for p in pairs if p["cycle"] is not None]
    en = [p["energy"] for p in pairs if p["energy"] is not None]
    lines.append("")
    if cyc or en:
        lines.append("Over the speeds (mean of the per-speed differences): toss against place "
                     + ", ".join(x for x in (
                         f"cycle time {100 * sum(cyc) / len(cyc):+.1f}%" if cyc else "",
                         f"energy {100 * sum(en) / len(en):+.1f}%" if en else "") if x)
                     + " (negative: the toss is shorter or cheaper).")
        lines.append("")
    return lines


def _seconds(x) -> str:
    return "-" if x is None else f"{float(x):.0f}"


def pooled(rows: Sequence[dict], column: str, confidence: float = 0.95):
    """(successes, episodes, Wilson interval) of a fraction column over finished rows (the
    settings pooled, as the paper pools its speeds: "67/80 within 0.05 m")."""
    done = [r for r in rows if r.get("state") == "finished" and r.get(column) is not None]
    n = sum(int(r["n_episodes"]) for r in done)
    k = sum(round(float(r[column]) * int(r["n_episodes"])) for r in done)
    return (k, n, wilson_interval(k, n, confidence)) if n else (0, 0, None)


def _pooled_line(rows) -> str:
    parts = []
    for col, name in (("within_0.05", "within 0.05 m"), ("within_0.10", "within 0.10 m"),
                      ("in_tray", "in the tray")):
        k, n, ci = pooled(rows, col)
        if n:
            parts.append(f"{k}/{n} ({100 * k / n:.0f}%, 95% CI [{100 * ci[0]:.0f}, "
                         f"{100 * ci[1]:.0f}]) {name}")
    means = [r["mean_error_m"] for r in rows if r.get("mean_error_m") is not None]
    if means:
        parts.append(f"largest mean error of a setting {100 * max(means):.2f} cm")
    return ("Pooled over its settings: " + "; ".join(parts) + ".") if parts else ""


def _provenance(rows) -> str:
    seen = sorted({(str(r.get("backend")), str(r.get("device")), str(r.get("host")),
                    str(r.get("jax_version")), str(r.get("git"))) for r in rows
                   if r.get("state") == "finished"})
    return "; ".join(f"{b} backend on {d}, {h}, jax {j}, commit {g}" for b, d, h, j, g in seen)


def draw_figures(rows: Sequence[dict], folder) -> dict[str, pathlib.Path]:
    """One PNG per study with finished rows (``results_<study>.png`` in ``folder``): the
    fractions within 0.05 m, 0.10 m and in the tray, with their Wilson intervals, per
    setting. Returns study -> path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for study, (heading, vary) in EXPERIMENTS.items():
        done = [r for r in rows if r["study"] == study and r.get("state") == "finished"
                and r.get("in_tray") is not None]
        if not done:
            continue
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10.0, 3.8),
                                      gridspec_kw={"width_ratios": [3, 2]})
        labels = [_setting(r, vary) for r in done]
        x = list(range(len(done)))
        rot = {"rotation": 20, "ha": "right"} if len(done) > 3 else {}
        for k, (col, name) in enumerate((("within_0.05", "within 0.05 m"),
                                         ("within_0.10", "within 0.10 m"),
                                         ("in_tray", "in tray"))):
            y = [100 * r[col] for r in done]
            err = [[100 * (r[col] - r[f"{col}_lo"]) for r in done],
                   [100 * (r[f"{col}_hi"] - r[col]) for r in done]]
            ax.errorbar([i + 0.15 * (k - 1) for i in x], y, yerr=err, fmt="o", capsize=3,
                        label=name)
        ax.set_xticks(x, labels, fontsize=8, **rot)
        ax.set_ylabel("episodes (%), 95% Wilson CI")
        ax.set_ylim(-5, 105)
        ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
        means = [r.get("mean_error_m") for r in done]
        have = [i for i, m in enumerate(means) if m is not None]
        if have:
            m = [100 * means[i] for i in have]
            lo = [100 * (done[i].get("mean_error_lo") if _finite(done[i].get("mean_error_lo"))
                         else means[i]) for i in have]
            hi = [100 * (done[i].get("mean_error_hi") if _finite(done[i].get("mean_error_hi"))
                         else means[i]) for i in have]
            ax2.errorbar(have, m, yerr=[[a - b for a, b in zip(m, lo)],
                                        [b - a for a, b in zip(m, hi)]], fmt="s", capsize=3,
                         color="k")
        ax2.set_xticks(x, labels, fontsize=8, **rot)
        ax2.set_ylabel("mean landing error (cm), 95% t CI")
        ax2.set_ylim(bottom=0)
        ax2.grid(alpha=0.3)
        r0 = done[0]
        fig.suptitle(f"{heading}: {r0.get('backend')} backend, {r0.get('n_episodes')} "
                     "episodes per setting", fontsize=9)
        fig.tight_layout()
        path = folder / f"results_{study}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out[study] = path
    return out


def _finite(x) -> bool:
    return x is not None and math.isfinite(float(x))


def results_page(rows: Sequence[dict], paper: dict[str, dict], *, figures: dict | None = None,
                 awaiting: dict[str, dict] | None = None,
                 paper_refs: dict[str, Sequence[str]] | None = None, paper_source: str = "",
                 command: str = "", figure_prefix: str = "figures/") -> str:
    """The results page (Markdown): per experiment of ``EXPERIMENTS``, the paper's figures
    (``paper``, quoted with ``paper_source``) beside jaxtoss's rows, and the figure.

    Args:
      rows: ``gather``'s rows.
      paper: ``paper_results``'s rows.
      figures: study -> PNG path (``draw_figures``); the page links ``figure_prefix`` + name.
      awaiting: study -> {factor: why} of what the backends cannot vary yet.
      paper_refs: study -> rows of ``paper`` it compares with (quoted even when not run;
        the ``paper`` field of its ``configs/study`` file).
      paper_source: where the paper's figures are quoted from.
      command: the command that regenerates the page.
    """
    figures = figures or {}
    awaiting = awaiting or {}
    paper_refs = paper_refs or {}
    lines = ["# Results: jaxtoss beside the paper", "",
             f"Generated by `{command}`; do not edit by hand." if command else "",
             "", "Every row is one study setting (one Hydra job, `experiments/study.py`): its "
             "episode count, the mean landing error in the tray plane with its 95% Student-t "
             "interval, the fractions within 0.05 m, within 0.10 m and in the tray with 95% "
             "Wilson intervals, the release-position error's 90th percentile against the plan, "
             "the episodes' statuses, the simulation backend, the device (and host CPU), the "
             "date and the job's wall time (compilation included; on a shared machine it "
             "measures the load as much as jaxtoss). The paper's figures are from the real "
             "robot; the kinematic backend tracks its commands perfectly and flies the box "
             "by the planner's own model, so its numbers are an upper bound of what the "
             "physics backends will show.", ""]
    for study, (heading, vary) in EXPERIMENTS.items():
        mine = [r for r in rows if r["study"] == study]
        lines += [f"## {heading}", ""]
        refs = sorted({p for r in mine for p in (r.get("paper") or "").split()}
                      | set(paper_refs.get(study, ())), key=lambda p: int(p[1:]))
        if refs:
            lines.append(f"The paper (quoted from `{paper_source}`):" if paper_source
                         else "The paper:")
            lines.append("")
            for ref in refs:
                if ref in paper:
                    p = paper[ref]
                    lines.append(f"> **{ref}** ({p['what']}, Sec. {p['where']}): {p['figure']}")
                    lines.append(">")
            if lines[-1] == ">":
                lines.pop()
            lines.append("")
        elif study in ("pull_back",):
            lines += ["The paper shows this experiment in Fig. 23-24 without a headline "
                      f"number (none in `{paper_source or 'paper-results.md'}`).", ""]
        else:
            lines += ["Beyond the paper: no figure of the paper to compare with.", ""]
        if mine:
            lines += ["jaxtoss:", "", _TABLE_HEAD]
            lines += [_table_line(r, vary) for r in mine]
            lines.append("")
            ran = [r for r in mine if r.get("in_tray") is not None]
            if vary not in ("factor_value", "adaptation") and len(ran) > 1:
                lines += [_pooled_line(mine), ""]
            if vary == "strategy":
                lines += _strategy_lines(mine)
            if _provenance(mine):
                lines += [f"Runs: {_provenance(mine)}.", ""]
        else:
            lines += [f"jaxtoss: **not run yet** (`python experiments/study.py +study={study}`"
                      "; see the README's \"Reproduce the paper\").", ""]
        if study in figures:
            name = pathlib.Path(figures[study]).name
            lines += [f"![{study}]({figure_prefix}{name})", ""]
        if awaiting.get(study):
            lines += ["Factors not run yet, and what each waits for:", ""]
            lines += [f"- `{k}`: {v}" for k, v in awaiting[study].items()]
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def load_json(path) -> dict:
    """A JSON file (for the apps)."""
    return json.loads(pathlib.Path(path).read_text())
