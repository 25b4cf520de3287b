"""Running one study into a run directory: its episode table and its ``summary.json``.

``run_study(study, out_dir, backend=...)`` resolves the study's setting
(``jaxtoss.studies.definitions.resolve``), checks what it needs (the backend offered by
``jaxtoss.sim.simulation.BACKENDS``, the capabilities of ``requires``, the shipped models'
coverage of the object), runs ``jaxtoss.sim.simulate`` and writes into ``out_dir``:

* ``episodes.csv``: one row per episode (``jaxtoss.sim.as_columns``: status, release,
  landing error in the tray frame, ...; ``inf`` where a quantity does not exist);
* ``summary.json``: ``state`` (``running``, ``finished`` or ``failed``), the study, its
  setting's labels, the statistics of Sec. 7 (``jaxtoss.sim.summarize``: counts, mean errors
  with Student-t intervals, fractions within the radii and in the tray with Wilson
  intervals, statuses, release accuracy), the backend, device, host, jax version, date, run
  time and the fingerprint of everything that decides the numbers.

A re-run finds ``summary.json`` in state ``finished`` with the same fingerprint and skips the
job (``is_finished``); any other state, or another fingerprint, runs it again. A job that
raises leaves ``state: failed`` with the error, which ``jaxtoss.studies.sweep`` turns into a
failed sweep. A re-run over an older finished run (another fingerprint) keeps that run's
record until it finishes, and inside its own record (``previous``) if it fails. An object
the shipped throwing map or tossable workspace does not cover (its
eta outside the map's trained range, or another eta than the workspace's) is a result, not an
error: ``outcome: not_covered`` with the reason and no episodes.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import hashlib
import json
import math
import os
import pathlib
import platform
import time
import traceback
from collections.abc import Callable

import jax
import numpy as np

from jaxtoss import parallel
from jaxtoss.learning.throwing_map import ThrowingMap
from jaxtoss.planning.workspace import TossableWorkspace
from jaxtoss.sim import episodes as EP
from jaxtoss.sim import physics as PH
from jaxtoss.sim import simulation
from jaxtoss.studies import definitions as D
from jaxtoss.studies import shards as SH

__all__ = ["EPISODES_FILE", "SUMMARY_FILE", "coverage", "fingerprint", "host_description",
           "is_finished", "mark_failed", "read_summary", "run_study"]

EPISODES_FILE = "episodes.csv"
SUMMARY_FILE = "summary.json"
#: Relative tolerance on eta for the shipped workspace (the one ``prepare_models`` applies).
WORKSPACE_ETA_RTOL = 1e-2


def fingerprint(study: D.Study, *, backend: str, method: str | None,
                batch_size: int | None, dtype: str, simulator: str = "") -> str:
    """sha256 (16 hex digits) of everything that decides a study's numbers (the simulation
    front's import path ``simulator`` included)."""
    data = {"study": D.as_dict(study), "backend": backend, "method": method,
            "batch_size": batch_size, "dtype": dtype, "simulator": simulator}
    text = json.dumps(data, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def read_summary(out_dir) -> dict | None:
    """The run directory's ``summary.json`` (None when absent or unreadable)."""
    path = pathlib.Path(out_dir) / SUMMARY_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def is_finished(out_dir, fp: str) -> bool:
    """``out_dir`` holds a finished run of the study with fingerprint ``fp``."""
    s = read_summary(out_dir)
    return bool(s) and s.get("state") == "finished" and s.get("fingerprint") == fp \
        and (s.get("outcome") == "not_covered"
             or (pathlib.Path(out_dir) / EPISODES_FILE).is_file())


def host_description() -> str:
    """The CPU of this host and its core count (``"AMD EPYC ... (2 cores)"``)."""
    name = platform.processor() or platform.machine()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
        else os.cpu_count()
    return f"{name} ({cores} cores)"


def coverage(setting: D.Setting, *, throwing_map=None, workspace=None) -> str | None:
    """Why the shipped throwing map or workspace does not cover the setting's object (None
    when both do)."""
    eta = float(setting.scenario.object.eta)
    t = ThrowingMap.default() if throwing_map is None else throwing_map
    w = TossableWorkspace.default() if workspace is None else workspace
    lo, hi = t.eta_range
    if not lo * (1 - 1e-6) <= eta <= hi * (1 + 1e-6):
        return f"eta = {eta:.4g} 1/m is outside the throwing map's trained [{lo:.4g}, {hi:.4g}]"
    if abs(float(w.eta) - eta) > WORKSPACE_ETA_RTOL * abs(float(w.eta)):
        return (f"the shipped tossable workspace is trained for eta = {float(w.eta):.4g} 1/m, "
                f"the object has {eta:.4g} 1/m (experiments/make_workspace.py object=... "
                "trains one)")
    return None


def _write_json(path: pathlib.Path, data) -> None:
    def clean(x):
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, np.generic):
            x = x.item()
        if isinstance(x, float) and not math.isfinite(x):
            return str(x)  # "inf", "nan": JSON has no such numbers
        return x

    tmp = path.with_suffix(f".{os.getpid()}.tmp")  # per process: two writers never share one
    tmp.write_text(json.dumps(clean(data), indent=1))
    tmp.replace(path)


def _write_episodes(path: pathlib.Path, episodes: EP.Episodes) -> None:
    cols = EP.as_columns(episodes)
    names = ["episode", *cols]
    n = len(cols["status"])
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(n):
            row = [i]
            for name in cols:
                v = cols[name][i]
                row.append(repr(float(v)) if isinstance(v, np.floating) else
                           (int(v) if isinstance(v, np.integer | np.bool_) else v))
            w.writerow(row)
    tmp.replace(path)  # a reader never sees half a table


def _base_record(study, setting, fp, backend, extra, simulator=""):
    dev = jax.devices()[0]
    return {
        "state": "running",
        "study": study.name,
        "title": study.title,
        "section": study.section,
        "figures": study.figures,
        "paper": list(study.paper),
        "setting": setting.labels if setting is not None else None,
        "n_episodes": study.n_episodes,
        "seed": study.seed,
        "backend": backend,
        "device": f"{dev.device_kind} ({dev.platform})",
        "host": host_description(),
        "jax_version": jax.__version__,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "fingerprint": fp,
        "simulator": simulator,
        "awaiting": dict(study.awaiting),
        **(extra or {}),
    }


def mark_failed(out_dir, error: str, extra: dict | None = None) -> None:
    """Record a job that failed before ``run_study`` could start (an invalid setting) as
    ``state: failed`` in its ``summary.json``."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / SUMMARY_FILE, {"state": "failed", "error": error, **(extra or {})})


def run_study(study: D.Study, out_dir, *, backend: str = "kinematic", method: str | None = None,
              batch_size: int | None = None, force: bool = False,
              simulate: Callable | None = None, models=None,
              progress: Callable[[str], None] | None = None, extra: dict | None = None,
              shard: tuple[int, int] | None = None) -> dict:
    """Run ``study`` into ``out_dir`` (created), or skip it when it is finished there.

    Args:
      study: the ``Study``.
      out_dir: its run directory.
      backend: a backend of ``jaxtoss.sim.simulate`` (``"kinematic"``; the physics backends
        once ``jaxtoss.sim.simulation.BACKENDS`` offers them).
      method, batch_size: passed to ``simulate``.
      force: run even when a finished run with the same fingerprint is there.
      simulate: the simulation front (``jaxtoss.sim.simulate`` when None).
      models: prepared ``Models`` for ``simulate`` (built by it when None).
      progress: called with one line at each step (start, each batch, the end).
      extra: JSON-friendly facts added to ``summary.json`` (the app's overrides, git state).
      shard: ``(index, count)``: this process is one of ``count`` of a job that runs the
        study together (``jaxtoss.studies.shards``): it runs the episodes
        ``parallel.process_slice(n_episodes, index, count)`` with their single-process keys
        and writes its shard; the last one to finish merges the shards into the run
        directory's ``episodes.csv`` and ``summary.json``. None or a count of 1: the whole
        study in this process.

    Returns:
      The ``summary.json`` record, with ``skipped`` True when it was not run again (a shard's
      own record, ``state: shard_done``, while other shards are missing).

    Raises:
      StudyError: the backend is not offered, or the study needs a capability ``simulate``
        lacks (``summary.json`` then says ``failed`` and why); any error of the run itself
        (recorded likewise, then raised again).
    """
    say = progress or (lambda line: None)
    simulate = simulation.simulate if simulate is None else simulate
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dtype = str(jax.numpy.zeros(()).dtype)
    simulator = f"{getattr(simulate, '__module__', '')}.{getattr(simulate, '__qualname__', '')}"
    fp = fingerprint(study, backend=backend, method=method, batch_size=batch_size, dtype=dtype,
                     simulator=simulator)
    if not force and is_finished(out, fp):
        record = read_summary(out)
        say(f"{study.name}: finished already in {out} (skipped; force=true runs it again)")
        return {**record, "skipped": True}

    setting = None
    record = _base_record(study, None, fp, backend, extra, simulator)
    previous = read_summary(out)
    previous = previous if previous and previous.get("state") == "finished" else None
    try:
        setting = D.resolve(study)
        record = _base_record(study, setting, fp, backend, extra, simulator)
        if previous is None:
            # Mark the job as running; a finished older run (another fingerprint) stays
            # until this one has finished, so a crash never loses a result.
            _write_json(out / SUMMARY_FILE, record)
        offered = tuple(getattr(simulation, "BACKENDS", ()))
        if backend not in offered:
            raise D.StudyError(f"backend {backend!r}: jaxtoss.sim.simulate offers {offered} in "
                               "this version")
        missing = D.missing_capabilities(study, simulate)
        if missing:
            what = "; ".join(f"{k}: needs {v}" for k, v in missing.items())
            raise D.StudyError(f"study {study.name!r} needs what this simulate() does not "
                               f"have ({what}); it waits for the physics backends rather "
                               "than report numbers of something else")
        why = coverage(setting)
        if why is not None:
            record.update(state="finished", outcome="not_covered", reason=why, summary=None)
            _write_json(out / SUMMARY_FILE, record)
            say(f"{study.name}: not covered: {why}")
            return {**record, "skipped": False}
        kwargs = {}
        if "strategy" in _parameters(simulate):
            kwargs["strategy"] = setting.strategy
        # The physics settings themselves (the agent is ``kinematic``, set by simulate).
        own_physics = dataclasses.replace(setting.physics, agent=PH.PhysicsConfig().agent)
        if backend == "kinematic":
            if own_physics != PH.PhysicsConfig():
                raise D.StudyError(f"study {study.name!r}: its physics settings (factor "
                                   f"{study.factor!r}) need a physics backend (backend=mujoco "
                                   "or mjx); the kinematic backend has none")
        elif "physics" in _parameters(simulate):
            kwargs["physics"] = setting.physics
        index, count = (0, 1) if shard is None else (int(shard[0]), int(shard[1]))
        rows = parallel.process_slice(study.n_episodes, index, count)
        if count > 1 and "keys" not in _parameters(simulate):
            raise D.StudyError(f"shard: {simulator} takes no keys=, so a study cannot be "
                               "split over processes with it")
        if count > 1:
            kwargs["keys"] = jax.random.split(jax.random.key(study.seed),
                                              study.n_episodes)[rows]
            say(f"{study.name}: process {index} of {count}: episodes {rows.start}-"
                f"{rows.stop - 1}")
        say(f"{study.name}: {rows.stop - rows.start} episodes on {backend} "
            f"({record['device']}), {setting.labels}")
        t0 = time.perf_counter()
        episodes = simulate(setting.scenario, backend=backend,
                            n_episodes=rows.stop - rows.start,
                            key=jax.random.key(study.seed), adaptation=setting.adaptation,
                            config=setting.kinematic, models=models, method=method,
                            batch_size=batch_size, progress=say, **kwargs)
        seconds = time.perf_counter() - t0
        if count > 1:
            SH.write_shard(out, index, count, episodes, {
                "fingerprint": fp, "rows": [rows.start, rows.stop], "seconds": seconds,
                "radii": list(study.radii), "confidence": study.confidence,
                "summary_record": record})
            merged = SH.merge_shards(out, count=count, fingerprint=fp)
            if merged is None:
                say(f"{study.name}: shard {index} of {count} written; the last process "
                    "merges")
                return {**record, "state": "shard_done", "skipped": False}
            say(f"{study.name}: shard {index} of {count} written, all {count} merged")
            return {**merged, "skipped": False}
        missing = D.missing_outputs(study, episodes)
        if missing:
            what = "; ".join(f"{k}: needs {v}" for k, v in missing.items())
            raise D.StudyError(f"study {study.name!r}: backend {backend!r} gave no {what}")
        _write_episodes(out / EPISODES_FILE, episodes)
        summary = EP.summarize(episodes, radii=tuple(study.radii),
                               confidence=study.confidence)
        record.update(state="finished", outcome="ran", seconds=seconds, summary=summary,
                      episodes_file=EPISODES_FILE)
        _write_json(out / SUMMARY_FILE, record)
        say(f"{study.name}: done in {seconds:.0f} s, in tray "
            f"{summary['in_tray']['count']}/{summary['count']}")
        return {**record, "skipped": False}
    except BaseException as e:
        record.update(state="failed", error=f"{type(e).__name__}: {e}",
                      traceback=traceback.format_exc(limit=8))
        if previous is not None:
            record["previous"] = previous  # the older finished run, kept
        _write_json(out / SUMMARY_FILE, record)
        raise


def _parameters(fn) -> dict:
    import inspect

    try:
        return dict(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        return {}
