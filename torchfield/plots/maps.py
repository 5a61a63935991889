"""Maps of an estimate without ground truth (a swarm's own log): filled contours of the estimate
and its posterior standard deviation on the Delaunay triangulation of the robots."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import matplotlib.tri as mtri
import numpy as np
from matplotlib.lines import Line2D

from ._common import _cmap, _np, _save, field_colormap
from .axes import (
    _CIRCLE,
    _apply_frame,
    _bottom_legend,
    _colorbar,
    _finite_range,
    _frame,
    _indices,
    _map_axes,
    _nn_distance,
    _panel_levels,
    _xy_units,
)
from .fields import field_comparison_figure
from .layout import _detect

__all__ = ["estimate_map_figure", "plot_estimate_map"]


def _label(quantity: str, units: str) -> str:
    return f"{quantity} ({units})" if quantity and units else (quantity or units)


def estimate_map_figure(positions, estimate, std=None, *, accessible=None, quantity: str = "",
                        units: str = "", std_units: str | None = None, position_units: str | None = "m",
                        title: str | None = None, cmap=None, levels=15):
    """The figure of :func:`plot_estimate_map`, not written anywhere (close it when done)."""
    pos = np.asarray(_np(positions), dtype=float)
    e = np.asarray(_np(estimate), dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2 or e.shape != (len(pos),) or len(pos) == 0:
        raise ValueError(f"positions (N, 2) and estimate (N,) expected, got {pos.shape}, {e.shape}")
    s = None if std is None else np.asarray(_np(std), dtype=float)
    if s is not None and s.shape != e.shape:
        raise ValueError(f"std must have shape {e.shape} like the estimate, got {s.shape}")
    n = len(e)
    acc = None if accessible is None else _indices(accessible, n)
    std_units = units if std_units is None else std_units
    x, y = pos[:, 0], pos[:, 1]
    try:  # Delaunay: the triangles tile exactly the convex hull of the robots
        tri = mtri.Triangulation(x, y)
        tri.get_masked_triangles()
    except (RuntimeError, ValueError):
        tri = None
    if tri is None or _detect(pos).kind == "line" or not (np.isfinite(e).all()):
        return field_comparison_figure(pos, None, e, std=s, accessible=acc, units=_label(quantity, units),
                                       std_units=std_units, title=title, position_units=position_units)
    panels = [(e, "Estimate", _label(quantity, units), _cmap(cmap or field_colormap(units)))]
    if s is not None:
        panels.append((s, "Posterior standard deviation", _label("std", std_units), _cmap("cividis")))
    spacing = _nn_distance(x, y)
    frame = _frame(x, y, max(0.04 * np.ptp(x), 0.3 * spacing), max(0.04 * np.ptp(y), 0.3 * spacing))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.0 * len(panels), 3.4 * frame[2] + 1.4),
                             layout="constrained", squeeze=False)
    xy_units = _xy_units(pos, position_units)
    for ax, (v, name, label, cm) in zip(axes[0], panels):
        lev = _panel_levels(levels, *_finite_range(v))
        cs = ax.tricontourf(tri, v, levels=lev, cmap=cm, extend="neither")
        ax.triplot(tri, color="w", lw=0.25, alpha=0.35)
        ax.plot(x, y, ".", color="k", ms=2.5, alpha=0.7)
        if acc is not None and len(acc):
            ax.plot(x[acc], y[acc], ms=6.0, **_CIRCLE)
        ax.set_title(name)
        _map_axes(ax, None, xy_units)
        _apply_frame(ax, frame)
        _colorbar(fig, cs, ax, lev, label)
    handles = [Line2D([], [], marker=".", ls="none", color="k", ms=5, label=f"robots (N = {n})")]
    if acc is not None:
        h = Line2D([], [], ms=6.0, label=f"read robots (k = {len(acc)})", **_CIRCLE)
        h.set_mfc("0.6")
        handles.append(h)
    _bottom_legend(fig, handles)
    if title:
        fig.suptitle(title)
    return fig


def plot_estimate_map(positions, estimate, path, std=None, *, accessible=None, quantity: str = "",
                      units: str = "", std_units: str | None = None, position_units: str | None = "m",
                      title: str | None = None, cmap=None, levels=15) -> Path:
    """A map of an estimate without ground truth, and its posterior standard deviation: filled
    contours on the Delaunay triangulation of the robots (so nothing is drawn outside their
    convex hull), every robot a dot, the read robots circled; written as a PNG.

    Parameters
    ----------
    positions : (N, 2) robot positions in ``position_units`` (default metres, x east, y north;
        e.g. :attr:`torchfield.SwarmLog.positions`).
    estimate : (N,) estimated values (``units``); ``std`` : optional (N,) posterior standard
        deviation (``std_units``, default ``units``): a second panel with its own scale.
    path : where the PNG goes (written atomically).
    accessible : the read robots (indices or a boolean mask), circled.
    quantity, units : the colour bar's label, e.g. ``"water temperature"``, ``"degC"``.
    Positions a triangulation cannot cover (collinear, fewer than 3 robots) give the line
    layout of :func:`plot_field_comparison` instead.
    """
    return _save(estimate_map_figure(positions, estimate, std, accessible=accessible, quantity=quantity,
                                     units=units, std_units=std_units, position_units=position_units,
                                     title=title, cmap=cmap, levels=levels), path)
