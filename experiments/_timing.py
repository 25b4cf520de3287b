"""Timing helper shared by the benchmarks: compile-and-first call apart from steady runs."""

from __future__ import annotations

import statistics
import time

import jax


def timed(fn, *args, repeats):
    """``(first_call_s, median_s)``: the first call (compile included), then the median of
    ``repeats`` further calls, each waited for with ``jax.block_until_ready``."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    return first, float(statistics.median(runs))
