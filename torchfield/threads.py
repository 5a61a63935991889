"""Loops of small tensor operations on one thread, and threads for parallel jobs.

torch runs every operation on all of its intra-op threads (``torch.get_num_threads()``, by
default one per core). For tensors of a few thousand elements the work of one operation is
smaller than the cost of waking and joining those threads; and where the cores are busy with
other processes, an operation waits for its slowest thread to be scheduled, so a loop of
thousands of tiny matrix products, exponentials or eigendecompositions (a switching schedule's
intervals, a polynomial propagator's sub-steps) runs many times slower than on one thread
(docs/benchmarks.md, "Threads").

:func:`single_threaded` runs a block on one thread and restores the count afterwards;
:func:`is_small` says when a block's tensors are small enough for that to cost nothing;
:func:`threads_per_job` splits the cores between jobs that run side by side.

The thread count is a setting of the whole process: a block running on one thread slows
any other Python thread that runs torch operations at the same time.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import torch

__all__ = ["SMALL_ELEMENTS", "is_small", "single_threaded", "threads_per_job", "usable_cores"]

#: Tensors up to this many elements are "small": one thread does an elementwise operation or
#: a product of such operands in microseconds, less than the hand-off to a second thread.
SMALL_ELEMENTS = 1 << 16


def is_small(*tensors: torch.Tensor, limit: int = SMALL_ELEMENTS) -> bool:
    """True when every tensor is on the CPU and holds at most ``limit`` elements (a sparse
    tensor counts its stored values)."""
    for t in tensors:
        if t.device.type != "cpu":
            return False
        count = t._nnz() if t.layout != torch.strided else t.numel()
        if count > limit:
            return False
    return True


@contextmanager
def single_threaded(enabled: bool = True):
    """Run the block with ``torch.set_num_threads(1)``; the previous count is restored on exit,
    also when the block raises. ``enabled=False`` (or a process already on one thread) leaves
    the setting alone. Nesting is safe.

    Examples
    --------
    >>> import torch
    >>> from torchfield.threads import single_threaded
    >>> before = torch.get_num_threads()
    >>> with single_threaded():
    ...     torch.get_num_threads()
    1
    >>> torch.get_num_threads() == before
    True
    """
    before = torch.get_num_threads()
    if not enabled or before == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity: what taskset or SLURM gave it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover -- macOS, Windows
        return max(1, os.cpu_count() or 1)


def threads_per_job(n_jobs: int, cores: int | None = None) -> int:
    """torch threads for each of ``n_jobs`` processes sharing ``cores`` (default: the cores this
    process may run on): ``max(1, cores // n_jobs)``, so that the jobs together ask for no more
    threads than there are cores."""
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs < 1:
        raise ValueError(f"n_jobs must be an integer >= 1, got {n_jobs!r}")
    if cores is None:
        cores = usable_cores()
    if isinstance(cores, bool) or not isinstance(cores, int) or cores < 1:
        raise ValueError(f"cores must be an integer >= 1, got {cores!r}")
    return max(1, cores // n_jobs)
