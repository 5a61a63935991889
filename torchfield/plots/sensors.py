"""A network with its chosen sensor sets, one panel per set: the robots, their links and the
chosen robots circled (a row of robots in index order where the positions are degenerate)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from ._common import _NICE_STEPS, _np, _save
from .axes import (
    _apply_frame,
    _bottom_legend,
    _data_aspect,
    _frame,
    _indices,
    _map_axes,
    _nn_distance,
    _to_map,
    _xy_units,
)
from .layout import _detect

__all__ = ["plot_sensor_sets", "sensor_sets_figure"]


def sensor_sets_figure(positions, sets: dict, *, edges=None, title: str | None = None, extent=None,
                       ncols: int | None = None, position_units: str | None = None):
    """The figure of :func:`plot_sensor_sets`, not written anywhere (close it when done)."""
    pos = np.asarray(_np(positions), dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] == 0:
        raise ValueError(f"positions must have shape (N, 2), got {pos.shape}")
    if not isinstance(sets, dict) or not sets:
        raise ValueError("sets must be a non-empty dict {name: robot indices}")
    n = len(pos)
    chosen = {str(k): _indices(v, n, f"sensor set {k!r}") for k, v in sets.items()}
    ed = None
    if edges is not None:
        ed = np.asarray(_np(edges)).reshape(-1, 2).astype(np.int64)
        if ed.size and (ed.min() < 0 or ed.max() >= n):
            raise ValueError(f"edge endpoints must lie in 0..{n - 1}")
    line = _detect(pos).kind == "line"
    if line:  # robots in index order on a row; edges that skip robots arc above it
        x, y = np.arange(n, dtype=float), np.zeros(n)
    else:
        x, y = _to_map(pos, extent)
    ncols = int(ncols) if ncols else (1 if line else min(len(chosen), 3))
    nrows = math.ceil(len(chosen) / ncols)
    spacing = _nn_distance(x, y)
    frame = None
    if line:
        size = (max(4.2 * ncols, 9.0) if ncols == 1 else 4.2 * ncols, 1.5 * nrows + 0.6)
    else:
        frame = _frame(x, y, 0.6 * spacing, 0.6 * spacing, _data_aspect(extent))
        # rows a little taller than the boxes need (see _map_figure)
        size = (4.2 * ncols, (3.3 * frame[2] + 1.1) * nrows + 0.4 + (0.35 if title else 0.0))
    fig, axes = plt.subplots(nrows, ncols, figsize=size, layout="constrained", squeeze=False)
    dot = 2.0 if n > 400 else 3.5
    for ax, (name, idx) in zip(axes.ravel(), chosen.items()):
        if ed is not None and len(ed):
            if line:
                _arc_edges(ax, ed, n)
            else:
                segs = np.stack([np.stack([x[ed[:, 0]], y[ed[:, 0]]], 1),
                                 np.stack([x[ed[:, 1]], y[ed[:, 1]]], 1)], 1)
                ax.add_collection(LineCollection(segs, colors="0.6", linewidths=0.6, alpha=0.6,
                                                 zorder=1))
        ax.plot(x, y, "o", color="0.25", ms=dot, mew=0, zorder=2)
        ax.plot(x[idx], y[idx], "o", mfc="none", mec="C3", mew=1.4, ms=dot + 4.5, clip_on=False,
                zorder=3)
        ax.set_title(f"{name} (k = {len(idx)})")
        if line:
            ax.set_yticks([])
            ax.set_xlabel("robot index")
            ax.xaxis.set_major_locator(MaxNLocator(nbins=8, steps=_NICE_STEPS, integer=True))
            ax.set_xlim(-1.0 - 0.01 * n, n + 0.01 * n)
            ax.set_ylim(-0.35, 0.8 if ed is not None and len(ed) else 0.35)
            for side in ("left", "right", "top"):
                ax.spines[side].set_visible(False)
        else:
            _map_axes(ax, extent, _xy_units(pos, position_units))
            _apply_frame(ax, frame)
    for ax in axes.ravel()[len(chosen):]:
        ax.set_visible(False)
    handles = [Line2D([], [], marker="o", ls="none", color="0.25", ms=dot, mew=0, label="robots"),
               Line2D([], [], marker="o", ls="none", mfc="none", mec="C3", mew=1.4, ms=dot + 4.5,
                      label="chosen sensors")]
    if ed is not None and len(ed):
        handles.insert(1, Line2D([], [], color="0.6", lw=0.8, label="communication links"))
    _bottom_legend(fig, handles)
    if title:
        fig.suptitle(title)
    return fig


def _arc_edges(ax, ed, n):
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MPath

    near = np.abs(ed[:, 0] - ed[:, 1]) == 1
    if near.any():
        a, b = ed[near, 0].astype(float), ed[near, 1].astype(float)
        ax.add_collection(LineCollection(np.stack([np.stack([a, 0 * a], 1), np.stack([b, 0 * b], 1)], 1),
                                         colors="0.6", linewidths=0.8, zorder=1))
    for i, j in ed[~near]:
        h = 0.15 + 0.55 * abs(int(j) - int(i)) / max(n - 1, 1)
        verts = [(i, 0.0), ((i + j) / 2, 2 * h), (j, 0.0)]  # quadratic Bezier peaking at h
        ax.add_patch(PathPatch(MPath(verts, [MPath.MOVETO, MPath.CURVE3, MPath.CURVE3]), fc="none",
                               ec="0.6", lw=0.7, alpha=0.7, zorder=1))


def plot_sensor_sets(positions, sets: dict, path, edges=None, title: str | None = None, *,
                     extent=None, ncols: int | None = None, position_units: str | None = None) -> Path:
    """A network with its chosen sensor sets: one panel per named set; written as a PNG.

    Parameters
    ----------
    positions : (N, 2) robot positions (numpy, tensor or list); degenerate layouts (collinear,
        duplicate or non-finite positions, fewer than 3 robots) are drawn as a row of robots in
        index order, with links that skip robots as arcs.
    sets : ``{name: indices}`` (or boolean masks of length N), one panel each, titled with the
        name and the set's size; the chosen robots are circled.
    path : where the PNG goes (parent folders are created; written atomically).
    edges : optional (E, 2) robot pairs, drawn as light lines.
    title : figure title.
    extent : optional ``(lon_min, lon_max, lat_min, lat_max)`` as in :func:`plot_field_comparison`.
    ncols : panels per row (default up to 3; one for the row-of-robots layout).
    position_units : the units of the x/y axes, e.g. ``"m"`` (default: ``"unit square"`` for
        positions on it, else none).
    """
    return _save(sensor_sets_figure(positions, sets, edges=edges, title=title, extent=extent,
                                    ncols=ncols, position_units=position_units), path)
