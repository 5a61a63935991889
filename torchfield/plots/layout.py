"""How a field is drawn on given robot positions: a regular lattice (contours on its own
triangulation), a line (collinear or degenerate positions) or a scatter (irregular positions);
and a well-shaped Delaunay triangulation of irregular positions for contours."""

from __future__ import annotations

from typing import NamedTuple

import matplotlib.tri as mtri
import numpy as np

from ._common import _np

__all__ = ["plot_layout"]


class _Layout(NamedTuple):
    kind: str  # "lattice" | "line" | "scatter"
    reason: str
    triangles: np.ndarray | None = None  # (T, 3) for "lattice"
    spacing: tuple = (0.0, 0.0)  # lattice spacing (dx, dy)


def _lattice_axis(v: np.ndarray, tol: float):
    """Index of each value on an equally spaced axis (gaps allowed), and the spacing; None if irregular."""
    u = np.sort(v)
    starts = np.concatenate([[True], np.diff(u) > tol])
    centres = np.array([g.mean() for g in np.split(u, np.flatnonzero(starts)[1:])])
    if len(centres) == 1:
        return np.zeros(len(v), dtype=int), 0.0
    d = np.diff(centres)
    step = d.min()
    mult = d / step
    if np.abs(mult - np.rint(mult)).max() > 1e-6 or np.rint(mult).max() > 4 * len(v):
        return None
    idx = np.rint((v - centres[0]) / step).astype(int)
    if np.abs(centres[0] + idx * step - v).max() > max(tol, 1e-6 * step):
        return None
    return idx, float(step)


def _lattice_triangles(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """Two triangles per complete lattice cell, one per cell with three robots."""
    nx, ny = ix.max() + 1, iy.max() + 1
    at = np.full((ny + 1, nx + 1), -1, dtype=np.int64)
    at[iy, ix] = np.arange(len(ix))
    p00, p10, p01, p11 = at[:-1, :-1], at[:-1, 1:], at[1:, :-1], at[1:, 1:]
    tris = []
    for a, b, c in [(p00, p10, p11), (p00, p11, p01)]:  # both halves of a full cell
        ok = (p00 >= 0) & (p10 >= 0) & (p01 >= 0) & (p11 >= 0)
        tris.append(np.stack([a[ok], b[ok], c[ok]], 1))
    for a, b, c, miss in [(p10, p11, p01, p00), (p00, p11, p01, p10), (p00, p10, p11, p01),
                          (p00, p10, p01, p11)]:  # cells missing exactly one corner
        ok = (miss < 0) & (a >= 0) & (b >= 0) & (c >= 0)
        tris.append(np.stack([a[ok], b[ok], c[ok]], 1))
    return np.concatenate(tris).astype(np.int64)


def _detect(pos: np.ndarray) -> _Layout:
    n = len(pos)
    if n < 3:
        return _Layout("line", f"{n} robot{'s' if n != 1 else ''}: too few for a 2-D figure")
    if not np.isfinite(pos).all():
        return _Layout("line", "some robot positions are not finite")
    scale = float(np.ptp(pos, axis=0).max())
    if scale == 0.0:
        return _Layout("line", "all robots share one position")
    tol = 1e-9 * scale
    if len(np.unique(np.rint(pos / tol), axis=0)) < n:
        return _Layout("line", "several robots share a position")
    s = np.linalg.svd(pos - pos.mean(0), compute_uv=False)
    if s[1] <= 1e-9 * s[0]:
        return _Layout("line", "the robots are collinear")
    ax, ay = _lattice_axis(pos[:, 0], tol), _lattice_axis(pos[:, 1], tol)
    if ax is not None and ay is not None and ax[1] > 0 and ay[1] > 0:
        tris = _lattice_triangles(ax[0], ay[0])
        if len(tris) and len(np.unique(tris)) == n:
            return _Layout("lattice", "robots on a regular lattice", tris, (ax[1], ay[1]))
    return _Layout("scatter", "irregular positions")


def plot_layout(positions) -> str:
    """How :func:`plot_field_comparison` draws a field on these (N, 2) positions.

    ``"lattice"`` (contours), ``"line"`` (value against robot index: collinear, duplicate or
    non-finite positions, fewer than 3 robots) or ``"scatter"`` (robots coloured by value).
    """
    pos = np.asarray(_np(positions), dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {pos.shape}")
    return _detect(pos).kind


def _delaunay(x, y, boundary_ratio: float = 0.05, interior_ratio: float = 0.01):
    """A Delaunay triangulation with its flat boundary triangles masked, or None where it is
    invalid or badly shaped: qhull fails, a remaining triangle is a sliver (circle ratio below
    ``interior_ratio``), or a robot is left out of every triangle."""
    try:
        tri = mtri.Triangulation(x, y)
        tri.set_mask(mtri.TriAnalyzer(tri).get_flat_tri_mask(boundary_ratio))
        kept = tri.get_masked_triangles()
    except (RuntimeError, ValueError):
        return None
    if len(kept) == 0 or len(np.unique(kept)) < len(x):
        return None
    ratios = mtri.TriAnalyzer(tri).circle_ratios(rescale=False).compressed()  # in true shape
    if ratios.size == 0 or ratios.min() < interior_ratio:
        return None
    return tri
