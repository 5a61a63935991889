"""The continuum limit of the Gramian trace: the heat equation read on a boundary strip, and its
lattice counterpart on chains and grids (docs/structure.md, "Continuum limit")."""

from __future__ import annotations

import math

import torch

from ..networks import chain, grid
from ..observability import gramian_trace

__all__ = ["heat_strip_trace", "lattice_strip_trace"]

_F64 = torch.float64


def heat_strip_trace(dim: int, a: float, tau: float, modes: int | None = None) -> float:
    """``tr W`` of the heat equation ``u_t = Laplacian u`` on the unit interval (dim=1) or square
    (dim=2), Neumann boundary, read on the strip ``[0, a]`` (of y in 2-D) over ``[0, tau]``
    (docs/structure.md, "Continuum limit"): with the Neumann eigenfunctions ``phi_0 = 1``,
    ``phi_j = sqrt(2) cos(j pi x)``, ``mu_j = (j pi)^2`` and ``m_j = int_0^a phi_j^2 =
    a + sin(2 j pi a) / (2 j pi)`` (``m_0 = a``),

        1-D:  sum_j m_j c(mu_j),      2-D:  sum_{p,q} m_q c(mu_p + mu_q),
        c(mu) = (1 - exp(-2 mu tau)) / (2 mu)  (c(0) = tau).

    In 1-D the series converges (terms ~ a / (2 pi^2 j^2)); ``modes`` terms (default 10^6) plus the
    tail ``a / (2 pi^2 modes)``. In 2-D it diverges like ``(a / 4 pi) ln(modes)`` (the heat kernel's
    diagonal ~ 1/(8 pi t) is not integrable at t = 0), so ``modes`` (p, q < modes) is required: the
    lattice grid(l) corresponds to ``modes = l``.
    """
    if dim not in (1, 2):
        raise ValueError(f"dim must be 1 or 2, got {dim!r}")
    if not 0 < a <= 1 or not tau > 0:
        raise ValueError(f"need 0 < a <= 1 and tau > 0, got a={a}, tau={tau}")
    if dim == 2 and modes is None:
        raise ValueError("the 2-D strip trace diverges (logarithmically): give modes (p, q < modes)")
    J = int(modes or 1_000_000)
    j = torch.arange(J, dtype=_F64)
    m = torch.where(j == 0, torch.tensor(a, dtype=_F64),
                    a + torch.sin(2 * math.pi * j * a) / (2 * math.pi * j.clamp_min(1)))
    mu = (math.pi * j) ** 2

    def c(x):
        return torch.where(x == 0, torch.tensor(tau, dtype=_F64),
                           -torch.expm1(-2 * x * tau) / (2 * x.clamp_min(1e-300)))

    if dim == 1:
        tail = a / (2 * math.pi ** 2 * J) if modes is None else 0.0
        return float((m * c(mu)).sum()) + tail
    return float((m[None, :] * c(mu[:, None] + mu[None, :])).sum())


def lattice_strip_trace(dim: int, side: int, a: float, tau: float) -> float:
    """The lattice counterpart of :func:`heat_strip_trace`: ``tr W_O(0, T) / side^2`` (SPEC §4) of
    chain(side) (dim=1) reading its first ``round(a side)`` robots, or grid(side) (dim=2) reading its
    first ``round(a side)`` rows, at ``T = tau side^2`` (spacing ``1/side``: unit weights are the
    diffusion ``1/side^2`` in the unit's coordinates)."""
    r = max(1, round(a * side))
    net = chain(side) if dim == 1 else grid(side)
    k = r if dim == 1 else r * side
    return float(gramian_trace(net, net.first(k), T=tau * side ** 2)) / side ** 2
