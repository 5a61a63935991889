"""The candidate lams: the default grid (one fixed lattice, per topology its own range), and
the refinement of a choice between its grid neighbours (golden section, bisection)."""

from __future__ import annotations

import math

import torch

from .spectral import _F64

#: Default candidate grid: from ``LAM_RANGE[0]`` to ``LAM_RANGE[1]`` times ``||G||``.
LAM_RANGE = (1e-14, 1e2)
#: Default grid density (points per decade).
PER_DECADE = 5
#: Iterations of the refinement: golden section shrinks the bracket (0.4 decades) by 0.618 per
#: step, to ~4e-9 in log lam after 40, below what the rounding of any curve resolves at its
#: flat optimum (~sqrt(1e-13) relative), so the answer is fixed by the curve, not by the step
#: count.
REFINE_STEPS = 40


def _lattice(top, per_decade: int = PER_DECADE):
    """The integer lattice indices ``j`` (lam = 10^(j / per_decade)) of the default grid of a
    topology whose ``||G||`` is ``top``: the smallest range of lattice points that covers
    ``LAM_RANGE`` times ``||G||``."""
    lo = math.floor(math.log10(LAM_RANGE[0] * top) * per_decade + 1e-9)
    hi = math.ceil(math.log10(LAM_RANGE[1] * top) * per_decade - 1e-9)
    return lo, hi


def default_lams(g: torch.Tensor, per_decade: int = PER_DECADE) -> torch.Tensor:
    """The default candidate grid from G's eigenvalues g (..., N): the points
    ``10^(j / per_decade)`` (integer j) that cover ``LAM_RANGE`` times ``||G||`` of every
    topology. The points lie on one fixed lattice, so a topology gets the same candidates
    alone as in a batch (where it is offered only those of its own range, see
    :func:`select_lam`)."""
    top = g.reshape(-1, g.shape[-1]).amax(-1)
    lo, _ = _lattice(float(top.min()), per_decade)
    _, hi = _lattice(float(top.max()), per_decade)
    j = torch.arange(lo, hi + 1, dtype=_F64, device=g.device)
    return torch.pow(10.0, j / per_decade)


def _own_range(g: torch.Tensor, lams: torch.Tensor, per_decade: int = PER_DECADE):
    """Per topology (G,), the first and last index into the default grid ``lams`` of its own
    range (:func:`_lattice`), so that a batch offers each topology what a single call would."""
    j0 = round(math.log10(float(lams[0])) * per_decade)
    bounds = [_lattice(float(t), per_decade) for t in g.reshape(g.shape[0], -1).amax(-1)]
    first = torch.tensor([lo - j0 for lo, _ in bounds], device=lams.device)
    last = torch.tensor([hi - j0 for _, hi in bounds], device=lams.device)
    return first, last


def _golden(f, a, b, steps):
    """Minimise f over [a, b] per element (log lam brackets, (G, B)); f: (G, B) -> (G, B)."""
    r = (math.sqrt(5) - 1) / 2
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(steps):
        left = fc <= fd  # minimum in [a, d]
        a, b = torch.where(left, a, c), torch.where(left, d, b)
        new = torch.where(left, b - r * (b - a), a + r * (b - a))
        fn = f(new)
        c, d, fc, fd = (torch.where(left, new, d), torch.where(left, c, new),
                        torch.where(left, fn, fd), torch.where(left, fc, fn))
    left = fc <= fd
    return torch.where(left, c, d), torch.where(left, fc, fd)


def _bisect(f, a, b, steps):
    """The root of an increasing f in [a, b] (f(a) <= 0 < f(b)) per element; returns the
    largest point found with f <= 0."""
    for _ in range(steps):
        m = 0.5 * (a + b)
        ok = f(m) <= 0
        a, b = torch.where(ok, m, a), torch.where(ok, b, m)
    return a
