"""The lattice families' geometry (SPEC §1, §4): their edge lists, their robots' positions
(cell centres of the unit square; the chain and ring in serpentine order) and the analytic
Laplacian spectra of the path and the cycle, from which the grid's and torus's follow.
"""

from __future__ import annotations

import math

import torch

_F64 = torch.float64


def path_eigenvalues(n: int, dtype=_F64, device=None) -> torch.Tensor:
    """Laplacian eigenvalues of the path graph P_n, ``4 sin^2(pi j / 2n)``, j = 0..n-1 (ascending)."""
    j = torch.arange(n, dtype=dtype, device=device)
    return 4.0 * torch.sin(math.pi * j / (2 * n)) ** 2


def cycle_eigenvalues(n: int, dtype=_F64, device=None) -> torch.Tensor:
    """Laplacian eigenvalues of the cycle C_n in FFT-bin order, ``4 sin^2(pi j / n)``, j = 0..n-1."""
    j = torch.arange(n, dtype=dtype, device=device)
    return 4.0 * torch.sin(math.pi * j / n) ** 2


def _lattice_positions(l1: int, l2: int) -> torch.Tensor:
    """Cell centres of an l1 x l2 lattice on the unit square, row-major (SPEC §1)."""
    r, c = torch.meshgrid(torch.arange(l2, dtype=_F64), torch.arange(l1, dtype=_F64), indexing="ij")
    return torch.stack([(c.reshape(-1) + 0.5) / l1, (r.reshape(-1) + 0.5) / l2], dim=1)


def _lattice_edges(l1: int, l2: int, periodic: bool) -> torch.Tensor:
    idx = torch.arange(l1 * l2).reshape(l2, l1)
    pairs = [
        torch.stack([idx[:, :-1].reshape(-1), idx[:, 1:].reshape(-1)], 1),  # along x (rows)
        torch.stack([idx[:-1, :].reshape(-1), idx[1:, :].reshape(-1)], 1),  # along y (columns)
    ]
    if periodic:
        if l1 > 2:
            pairs.append(torch.stack([idx[:, -1], idx[:, 0]], 1))
        if l2 > 2:
            pairs.append(torch.stack([idx[-1, :], idx[0, :]], 1))
    return _canonical(torch.cat(pairs))


def _canonical(edges: torch.Tensor) -> torch.Tensor:
    return torch.sort(edges, dim=1).values


def _serpentine_positions(n: int) -> torch.Tensor:
    """Chain positions: the sqrt(n) x sqrt(n) lattice in serpentine order, else a line (SPEC §1)."""
    side = math.isqrt(n)
    if side * side != n:
        x = (torch.arange(n, dtype=_F64) + 0.5) / n
        return torch.stack([x, torch.full_like(x, 0.5)], 1)
    lattice = _lattice_positions(side, side).reshape(side, side, 2)
    lattice[1::2] = lattice[1::2].flip(1)  # odd rows run right to left
    return lattice.reshape(n, 2)


def _path_edges(n: int) -> torch.Tensor:
    i = torch.arange(n - 1)
    return torch.stack([i, i + 1], 1)


def _cycle_edges(n: int) -> torch.Tensor:
    i = torch.arange(n)
    return _canonical(torch.stack([i, (i + 1) % n], 1))


_LATTICE_EDGES = {
    "chain": _path_edges,
    "ring": _cycle_edges,
    "grid": lambda l1, l2: _lattice_edges(l1, l2, periodic=False),
    "torus": lambda l1, l2: _lattice_edges(l1, l2, periodic=True),
}
_LATTICE_POSITIONS = {
    "chain": _serpentine_positions,
    "ring": _serpentine_positions,
    "grid": _lattice_positions,
    "torus": _lattice_positions,
}
