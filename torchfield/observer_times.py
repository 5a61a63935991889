"""The ``times=`` argument of :class:`~torchfield.observer.Observer` (SPEC §13): the grid it
amounts to where every robot has the same times ``m h`` from 0, else the nominal horizon and rate
of the validated per-robot times."""

from __future__ import annotations

from .layout import as_accessible, check_number
from .sampling import check_times


def _grid_of_times(network, accessible, times, T, rate, mask):
    """``(T, rate, per_robot)`` of ``Observer(..., times=times)``: the grid ``T = M h``, ``rate =
    1/h`` and ``per_robot = None`` where every robot has the same times ``m h`` from 0 (the grid's
    fast routes, exactly), else the nominal ``T``, ``rate`` and the validated per-robot times
    (SPEC §13). Refuses a ``T``, ``rate`` or ``mask`` given beside them that says otherwise."""
    import numpy as np

    if mask is not None:
        raise ValueError("times and mask both say which samples exist: with per-robot times, leave "
                         "a sample not received out of its robot's times and give no mask")
    n = (network[0] if isinstance(network, (list, tuple)) and network else network).n
    k = as_accessible(accessible, n).shape[-1]
    ts = check_times(times, k)
    shared = all(a is ts[0] or (a.shape == ts[0].shape and np.array_equal(a, ts[0])) for a in ts)
    t0 = ts[0]
    grid = None
    if shared and t0.size >= 2 and t0[0] == 0.0:
        M = t0.size - 1
        h = float(t0[-1]) / M
        if np.abs(t0 - np.arange(M + 1) * h).max() <= 1e-9 * h:
            grid = (float(t0[-1]), M / float(t0[-1]))
    if grid is not None:
        t_end, nominal = grid
    else:
        steps = sum(max(0, a.size - 1) for a in ts)
        span = sum(float(a[-1] - a[0]) for a in ts if a.size > 1)
        if not steps or not span > 0:
            raise ValueError("per-robot times need at least one robot with two or more samples: "
                             "the least-squares weights are each robot's trapezoid weights on its "
                             "own times, which a lone sample does not have (SPEC §13)")
        t_end = max(float(a[-1]) for a in ts if a.size)
        nominal = steps / span
    if rate is not None:
        r = check_number(rate, "sampling rate", unit="Hz")
        if abs(r - nominal) > 1e-9 * nominal:
            raise ValueError(f"rate = {r:g} Hz conflicts with the sample times given (their mean "
                             f"interval gives {nominal:.12g} Hz): with times, give no rate")
    if T is not None:
        t = check_number(T, "observation horizon T", unit="s")
        if abs(t - t_end) > 1e-9 * t_end:
            raise ValueError(f"T = {t:g} s conflicts with the sample times given (the last is "
                             f"{t_end:.12g} s): with times, give no T")
    return t_end, nominal, None if grid is not None else ts
