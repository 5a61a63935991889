"""What every solver checks: its options' values, and an iterate or objective that diverges."""

from __future__ import annotations

import torch

from ..errors import DivergenceError
from ..observer import check_number


def _check_growth(J, J0, what, it, factor=1e3):
    """An objective far above its starting value means the optimiser is diverging."""
    if (J > factor * J0.clamp_min(torch.finfo(J0.dtype).tiny)).any():
        raise DivergenceError(f"{what} grew from {float(J0.max()):.3g} to {float(J.max()):.3g} by "
                              f"iteration {it}; lower the learning rate")


def _check(x, what, it):
    if not torch.isfinite(x).all():
        raise DivergenceError(f"{what} became NaN/inf at iteration {it}; check the data's scale, "
                              "lam, and (for adam) the learning rate")


def _int_option(value, what, minimum):
    if isinstance(value, bool) or not isinstance(value, int) and not (
            isinstance(value, float) and value.is_integer()):
        raise TypeError(f"{what} must be an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _bool_option(value, what):
    if not isinstance(value, bool):
        raise TypeError(f"{what} must be True, False or None, got {value!r}")
    return value


_OPTION_CHECKS = {
    "tol": lambda v: check_number(v, "tol"),
    "max_iter": lambda v: _int_option(v, "max_iter", 1),
    "history_size": lambda v: _int_option(v, "history_size", 1),
    "lr": lambda v: check_number(v, "lr (the learning rate)"),
    "log_every": lambda v: _int_option(v, "log_every", 0),
    "stall": lambda v: _int_option(v, "stall", 1),
    "sync_every": lambda v: _int_option(v, "sync_every", 1),
    "progress": lambda v: _bool_option(v, "progress"),
}
