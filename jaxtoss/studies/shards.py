"""A study split over the processes of one job: each process's shard, and their merge.

A multi-node study job (SLURM through Hydra's submitit launcher, one task per GPU or per
node, ``jax.distributed`` started by ``jaxtoss.parallel.initialize_distributed``) runs one
study as ``count`` processes. Process ``index`` runs the episodes
``parallel.process_slice(n_episodes, index, count)`` of the study, with the same per-episode
keys as a single process (``jax.random.split(key(seed), n_episodes)[rows]``), and writes its
shard into the run directory (``write_shard``): ``episodes.shard-IIII-of-CCCC.npz``, the
``Episodes`` arrays of its rows and a JSON record (the study's fingerprint, its rows, its run
time, the statistics' settings). The processes exchange no arrays.

``merge_shards(out_dir)`` joins the shards once all ``count`` of them are there with the same
fingerprint, in process order (the rows of a single-process run), and writes the run
directory's ``episodes.csv`` and ``summary.json`` as a single process would (plus
``shards``: the count, and ``seconds``: the slowest process's run time). The last process to
finish merges; ``jaxtoss.studies.collect.gather`` merges any run directory whose shards are
complete but not yet merged (a process that died after writing its shard). Processes that
finish together both see every shard: the merge is taken by one of them only, through an
exclusive lock file (``merge.lock``, created with ``O_EXCL``; one older than
``STALE_LOCK_SECONDS`` is a dead merger's and is broken).
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import re
import time

import numpy as np

from jaxtoss.sim import episodes as EP

__all__ = ["SHARD_GLOB", "merge_shards", "shard_name", "write_shard"]

SHARD_GLOB = "episodes.shard-*-of-*.npz"
MERGE_LOCK = "merge.lock"
STALE_LOCK_SECONDS = 120.0  # a merge writes two files: seconds; older is a dead process's
_SHARD_RE = re.compile(r"episodes\.shard-(\d+)-of-(\d+)\.npz$")


def shard_name(index: int, count: int) -> str:
    """The file name of shard ``index`` of ``count``."""
    if not (isinstance(index, int) and isinstance(count, int) and 0 <= index < count):
        raise ValueError(f"shard: expected 0 <= index < count, got {index} of {count}")
    return f"episodes.shard-{index:04d}-of-{count:04d}.npz"


def write_shard(out_dir, index: int, count: int, episodes: EP.Episodes, record: dict) -> None:
    """Write one process's shard (atomically: a reader never sees half a file).

    Args:
      out_dir: the study's run directory.
      index, count: this process and the job's process count.
      episodes: the ``Episodes`` of this process's rows (no trace).
      record: JSON-friendly facts: ``fingerprint``, ``rows`` ([start, stop)), ``seconds``,
        ``radii``, ``confidence`` and the summary record of this process.
    """
    out = pathlib.Path(out_dir)
    arrays = {f: np.asarray(getattr(episodes, f)) for f in EP.Episodes._fields
              if f != "trace" and getattr(episodes, f) is not None}
    path = out / shard_name(index, count)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, record=np.asarray(json.dumps(record, default=str)), **arrays)
    tmp.replace(path)


@contextlib.contextmanager
def _merge_lock(out: pathlib.Path):
    """Yield True to the one process that may merge ``out`` now, False to the others."""
    path = out / MERGE_LOCK
    with contextlib.suppress(FileNotFoundError):
        if time.time() - path.stat().st_mtime > STALE_LOCK_SECONDS:
            path.unlink(missing_ok=True)
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        yield False
        return
    try:
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        yield True
    finally:
        path.unlink(missing_ok=True)


def _read(path: pathlib.Path):
    with np.load(path, allow_pickle=False) as z:
        record = json.loads(str(z["record"]))
        fields = {f: z[f] for f in z.files if f != "record"}
    return record, EP.Episodes(**{f: fields.get(f) for f in EP.Episodes._fields})


def merge_shards(out_dir, *, count: int | None = None,
                 fingerprint: str | None = None) -> dict | None:
    """Join the run directory's shards when all are there; None when none or not all are.

    Args:
      out_dir: the study's run directory.
      count, fingerprint: only the shards of a job of this many processes and of this run
        (the runner's call: leftovers of an earlier job in the directory are ignored, and
        removed once this job's shards are merged); None: the directory must hold one job's.

    Returns:
      The merged ``summary.json`` record, or None (also when another process is merging
      the same shards now).

    Raises:
      ValueError: shards of different counts or fingerprints in one directory, or rows that
        do not tile the study's episodes.
    """
    from jaxtoss.studies import runner as R  # noqa: PLC0415 (the runner imports this module)

    out = pathlib.Path(out_dir)
    every = {}
    for path in sorted(out.glob(SHARD_GLOB)):
        m = _SHARD_RE.search(path.name)
        if m:
            every[(int(m.group(1)), int(m.group(2)))] = path
    found = {k: v for k, v in every.items() if count is None or k[1] == count}
    if not found:
        return None
    counts = {c for _, c in found}
    if len(counts) != 1:
        raise ValueError(f"{out}: shards of different process counts {sorted(counts)}")
    (count,) = counts
    if len(found) < count:
        return None
    parts = [_read(found[(i, count)]) for i in range(count)]
    records = [r for r, _ in parts]
    fps = {r["fingerprint"] for r in records}
    if fingerprint is not None and fps != {fingerprint}:
        return None  # some shard is an earlier run's: this run's is not written yet
    if len(fps) != 1:
        raise ValueError(f"{out}: shards of different runs (fingerprints {sorted(fps)})")
    stops = [r["rows"] for r in records]
    if [a for a, _ in stops] != [0] + [b for _, b in stops[:-1]]:
        raise ValueError(f"{out}: the shards' rows {stops} do not tile the episodes")
    with _merge_lock(out) as mine:
        if not mine:
            return None  # the process that finished with this one merges
        episodes = EP.concatenate_episodes([e for _, e in parts])
        first = records[0]
        summary = EP.summarize(episodes, radii=tuple(first["radii"]),
                               confidence=float(first["confidence"]))
        R._write_episodes(out / R.EPISODES_FILE, episodes)
        record = dict(first["summary_record"])
        record.update(state="finished", outcome="ran", shards=count,
                      seconds=max(float(r["seconds"]) for r in records), summary=summary,
                      episodes_file=R.EPISODES_FILE)
        R._write_json(out / R.SUMMARY_FILE, record)
        for key, path in every.items():  # an earlier job's leftovers
            if key not in found:
                path.unlink(missing_ok=True)
        return record
