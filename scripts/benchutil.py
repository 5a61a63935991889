"""Shared by the benchmark scripts: timing and writing a table."""

from __future__ import annotations

import statistics
import time


def median_time(fn, repeats: int):
    """(median seconds over ``repeats`` calls after one warm-up, the last result)."""
    out = fn()  # warm-up (allocator, FFT plans, cached operators)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def paired_times(fa, fb, repeats=40):
    """Alternate the two calls (same load for both): (min a, min b, median a, median b) in s."""
    fa()
    fb()
    ta, tb = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fa()
        ta.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fb()
        tb.append(time.perf_counter() - t0)
    return min(ta), min(tb), statistics.median(ta), statistics.median(tb)


def emit(text: str, out: str | None = None):
    """Print a table and, with ``out``, also write it there."""
    print(text)
    if out:
        with open(out, "w") as fh:
            fh.write(text + "\n")
