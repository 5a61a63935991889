"""What every placement module shares, at the bottom of the package (it imports none of them):
the criteria of SPEC §8, the selection methods, and the checks of k, lam, the criterion and
robot index lists."""

from __future__ import annotations

import math

import numpy as np
import torch

from ..sampling import sample_count

__all__ = ["CRITERIA", "METHODS"]

_F64 = torch.float64

#: The criteria of SPEC §8 and whether larger is better.
CRITERIA = {"dopt": True, "aopt": False, "eopt": True, "trace": True}

#: Selection methods: the greedy, the rounded convex relaxation and three baselines.
METHODS = ("greedy", "relaxation", "first", "random", "spread")


def _check_lam(lam, criterion: str) -> float:
    if isinstance(lam, bool) or not isinstance(lam, (int, float, np.integer, np.floating)):
        raise TypeError(f"regularisation lam must be a number, got {lam!r}")
    lam = float(lam)
    if not (lam >= 0 and math.isfinite(lam)):
        raise ValueError(f"regularisation lam must be a finite number >= 0, got {lam}")
    if lam == 0 and criterion in ("dopt", "aopt"):
        raise ValueError(f"criterion {criterion!r} needs lam > 0: with lam = 0 the Gramian of a "
                         "small set is singular (log det = -inf, tr inverse = inf); lam = 0 is "
                         "allowed for 'eopt' and 'trace'")
    return lam


def _check_k(k, n: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"number of accessible robots k must be an integer, got {k!r}")
    k = int(k)
    if not 1 <= k <= n:
        raise ValueError(f"number of accessible robots k must satisfy 1 <= k <= N={n}, got {k}")
    return k


def _index_list(x, n: int, what: str) -> list[int]:
    t = torch.as_tensor(x) if not isinstance(x, torch.Tensor) else x
    if t.dtype == torch.bool:
        raise TypeError(f"{what} must be a list of robot indices, not a boolean mask")
    if (t.is_floating_point() or t.is_complex()) and not (
            torch.isfinite(t).all() and torch.equal(t, t.round())):
        raise TypeError(f"{what} must be integer robot indices, got {x!r}")
    if t.dim() > 1:
        raise ValueError(f"{what} must be a 1-D list of robot indices, got shape {tuple(t.shape)}")
    vals = [int(v) for v in t.reshape(-1).tolist()]
    bad = [v for v in vals if not 0 <= v < n]
    if bad:
        raise ValueError(f"{what} has out-of-range robot indices {bad[:10]} (robots are 0..{n - 1})")
    if len(set(vals)) != len(vals):
        dup = sorted({v for v in vals if vals.count(v) > 1})
        raise ValueError(f"{what} has duplicate robot indices {dup[:10]}")
    return vals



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
