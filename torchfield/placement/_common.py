"""What every placement module shares, at the bottom of the package (it imports none of them):
the criteria of SPEC §8, the selection methods, and the checks of k, lam, the criterion and
robot index lists."""

from __future__ import annotations

import torch

from ..sampling import sample_count
from ..validate import check_lam

__all__ = ["CRITERIA", "METHODS"]

_F64 = torch.float64

#: The criteria of SPEC §8 and whether larger is better.
CRITERIA = {"dopt": True, "aopt": False, "eopt": True, "trace": True}

#: Selection methods: the greedy, the rounded convex relaxation and three baselines.
METHODS = ("greedy", "relaxation", "first", "random", "spread")


def _check_lam(lam, criterion: str) -> float:
    lam = check_lam(lam)
    if lam == 0 and criterion in ("dopt", "aopt"):
        raise ValueError(f"criterion {criterion!r} needs lam > 0: with lam = 0 the Gramian of a "
                         "small set is singular (log det = -inf, tr inverse = inf); lam = 0 is "
                         "allowed for 'eopt' and 'trace'")
    return lam


def _check_criterion(criterion) -> str:
    if not isinstance(criterion, str) or criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; choose from {sorted(CRITERIA)}")
    return criterion



def _plane(net):
    """The network whose positions and hops the constraints and priors use: a schedule's union
    graph (positions at t = 0, a hop wherever some interval has a link)."""
    return net.union() if hasattr(net, "union") else net


def _samples(T: float, rate: float) -> tuple[int, float]:
    M = sample_count(T, rate)
    if M < 1:
        raise ValueError(f"T * rate must give at least 2 samples (M = round(T * rate) >= 1), got "
                         f"T={T}, rate={rate}")
    return M, 1.0 / rate
