"""The sweep's verdict: a failed job fails the whole Hydra multirun, and says which.

Hydra's basic sweeper raises on the first failed job of a batch, but a launcher may hand back
a failed job as if it had completed (the submitit launcher returns whatever its job pickled;
a job killed by its scheduler, or one whose return does not unpickle, leaves no trace in the
sweeper's view). So the verdict does not trust the launcher: ``check_sweep(sweep_dir)`` reads
every job directory of the sweep (a folder holding ``.hydra/``) and its ``summary.json``
(``jaxtoss.studies.runner``): a job is good only in state ``finished``. ``SweepGuard``, a
Hydra callback named in ``configs/studies.yaml``, runs it when the multirun ends and exits
non-zero with one line per failed job (its overrides and error).
"""

from __future__ import annotations

import pathlib
import sys
import time
from typing import Any, NamedTuple

from hydra.experimental.callback import Callback

from jaxtoss.studies import runner as R

__all__ = ["JobVerdict", "SweepGuard", "check_sweep", "job_dirs"]

#: Exit status of a sweep with failed jobs (Hydra's own for a failed run is 1).
FAILED_EXIT = 1
#: Seconds of file-time resolution allowed when telling this sweep's jobs from older ones.
MTIME_SLACK = 2.0


class JobVerdict(NamedTuple):
    """One job of a sweep.

    Attributes:
      path: its run directory.
      overrides: its Hydra overrides (from ``.hydra/overrides.yaml``), space-separated.
      state: ``summary.json``'s state, or ``"missing"`` when the job wrote none.
      error: the recorded error (empty when none).
    """

    path: pathlib.Path
    overrides: str
    state: str
    error: str

    @property
    def ok(self) -> bool:
        return self.state == "finished"


def job_dirs(sweep_dir, since: float | None = None) -> list[pathlib.Path]:
    """The job directories of a sweep (each holds Hydra's ``.hydra/``), in name order; only
    those whose job started at or after ``since`` (a ``time.time()``; Hydra rewrites
    ``.hydra/`` at every job's start) when given: the sweep directory also keeps the jobs of
    earlier sweeps."""
    root = pathlib.Path(sweep_dir)
    found = set()
    for p in root.rglob(".hydra/overrides.yaml"):
        if since is None or p.stat().st_mtime >= since - MTIME_SLACK:
            found.add(p.parent.parent)
    return sorted(found)


def _overrides(job: pathlib.Path) -> str:
    try:
        lines = (job / ".hydra" / "overrides.yaml").read_text().splitlines()
    except OSError:
        return ""
    return " ".join(line[2:].strip() for line in lines if line.startswith("- "))


def check_sweep(sweep_dir, since: float | None = None) -> list[JobVerdict]:
    """The verdict of every job of the sweep in ``sweep_dir`` (``JobVerdict``; only the jobs
    started at or after ``since`` when given, ``job_dirs``)."""
    out = []
    for job in job_dirs(sweep_dir, since):
        s = R.read_summary(job)
        state = "missing" if s is None else str(s.get("state", "missing"))
        error = "" if s is None else str(s.get("error", ""))
        if s is None:
            error = f"no {R.SUMMARY_FILE} (the job died before writing one)"
        elif state == "running":
            error = "stopped while running (killed, out of time or memory?)"
        out.append(JobVerdict(job, _overrides(job), state, error))
    return out


class SweepGuard(Callback):
    """Hydra callback: when a multirun ends, exit ``FAILED_EXIT`` if any job failed.

    ``SystemExit`` is used on purpose: Hydra turns a callback's ``Exception`` into a
    warning, which would let the sweep exit 0.
    """

    def __init__(self, **_: Any) -> None:
        self.started: float | None = None

    def on_multirun_start(self, config, **_: Any) -> None:
        self.started = time.time()

    def on_multirun_end(self, config, **_: Any) -> None:
        sweep_dir = pathlib.Path(str(config.hydra.sweep.dir))
        verdicts = check_sweep(sweep_dir, self.started)
        bad = [v for v in verdicts if not v.ok]
        if not verdicts:
            print(f"sweep: no job directories under {sweep_dir}", file=sys.stderr)
            raise SystemExit(FAILED_EXIT)
        if bad:
            for v in bad:
                print(f"sweep: job FAILED [{v.overrides or v.path.name}] ({v.state}): "
                      f"{v.error}  ({v.path})", file=sys.stderr)
            print(f"sweep: {len(bad)} of {len(verdicts)} jobs failed", file=sys.stderr)
            raise SystemExit(FAILED_EXIT)
        print(f"sweep: all {len(verdicts)} jobs finished ({sweep_dir})")
