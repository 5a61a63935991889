"""The actual field, the estimate, ``|error|`` and the posterior standard deviation side by side
(the paper's Figs. "estimate chain/grid"): contours on a lattice, dots on irregular positions,
or value against robot index where the positions cannot be drawn in 2-D."""

from __future__ import annotations

from pathlib import Path

import matplotlib.colors as mcolors
import matplotlib.pyplot as plt
import matplotlib.tri as mtri
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator, ScalarFormatter

from ._common import _NICE_STEPS, _cmap, _np, _save, field_colormap
from .axes import (
    _CIRCLE,
    _accessible_label,
    _apply_frame,
    _bottom_legend,
    _colorbar,
    _data_aspect,
    _finite_range,
    _frame,
    _indices,
    _map_axes,
    _nn_distance,
    _panel_levels,
    _to_map,
    _xy_units,
    nice_levels,
)
from .layout import _delaunay, _detect

__all__ = ["SHARED_SCALE_MIN_OVERLAP", "field_comparison_figure", "plot_field_comparison"]

#: actual/estimate share a colour scale by default when each spans at least this share of
#: their common range (see :func:`field_comparison_figure`).
SHARED_SCALE_MIN_OVERLAP = 0.5


def _share_by_default(a, e) -> bool:
    lo, hi = _finite_range(a, e)
    union = hi - lo
    if union == 0:
        return True
    ra, re = np.subtract(*_finite_range(a)[::-1]), np.subtract(*_finite_range(e)[::-1])
    return min(ra, re) >= SHARED_SCALE_MIN_OVERLAP * union


def field_comparison_figure(positions, actual, estimate, *, extent=None, units: str = "",
                            title: str | None = None, cmap=None, levels=15, accessible=None,
                            std=None, std_units: str | None = None, shared_scale: bool | None = None,
                            style: str = "auto", position_units: str | None = None):
    """The figure of :func:`plot_field_comparison`, not written anywhere (close it when done)."""
    pos = np.asarray(_np(positions), dtype=float)
    e = np.asarray(_np(estimate), dtype=float)
    a = None if actual is None else np.asarray(_np(actual), dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] == 0 or e.shape != (pos.shape[0],) \
            or (a is not None and a.shape != e.shape):
        raise ValueError(f"positions (N, 2) and fields (N,) expected, got {pos.shape}, "
                         f"{'no actual field' if a is None else a.shape}, {e.shape}")
    n = len(e)
    s = None
    if std is not None:
        s = np.asarray(_np(std), dtype=float)
        if s.shape != (n,):
            raise ValueError(f"std must have shape ({n},) like the fields, got {s.shape}")
    if extent is not None and len(tuple(extent)) != 4:
        raise ValueError(f"extent must be (lon_min, lon_max, lat_min, lat_max), got {extent!r}")
    if style not in ("auto", "contour", "scatter", "line"):
        raise ValueError(f"style must be 'auto', 'contour', 'scatter' or 'line', got {style!r}")
    acc = None if accessible is None else _indices(accessible, n)
    layout = _detect(pos)
    kind = layout.kind
    tri = None
    if style == "line" or kind == "line":
        kind = "line"
    elif style == "scatter":
        kind = "scatter"
    elif kind == "scatter" and style == "contour":
        x, y = _to_map(pos, extent)
        tri = _delaunay(x, y)
        kind = "scatter" if tri is None else "contour"
    elif kind == "lattice":
        kind = "contour"
    if shared_scale is None:
        shared_scale = a is None or _share_by_default(a, e)
    err = None if a is None else np.abs(e - a)
    std_units = units if std_units is None else std_units
    if kind == "line":
        fig = _line_figure(a, e, err, s, acc, units, std_units)
    else:
        if tri is None and kind == "contour":
            x, y = _to_map(pos, extent)
            tri = mtri.Triangulation(x, y, layout.triangles)
        fig = _map_figure(pos, a, e, err, s, acc, kind, tri, layout, extent, units, std_units, cmap,
                          levels, bool(shared_scale), title, _xy_units(pos, position_units))
    if title:
        fig.suptitle(title)
    return fig


def _map_figure(pos, a, e, err, s, acc, kind, tri, layout, extent, units, std_units, cmap, levels,
                shared, title, xy_units=""):
    x, y = _to_map(pos, extent)
    cmap = _cmap(cmap or field_colormap(units))
    if a is None:  # no ground truth: the estimate (and its std) alone
        panels = [(e, "Estimated field", _panel_levels(levels, *_finite_range(e)), cmap, units)]
    else:
        if shared:
            lev_a = lev_e = _panel_levels(levels, *_finite_range(a, e))
        else:
            lev_a, lev_e = _panel_levels(levels, *_finite_range(a)), _panel_levels(levels, *_finite_range(e))
        own = "" if shared else " (own scale)"
        panels = [(a, "Actual field" + own, lev_a, cmap, units),
                  (e, "Estimated field" + own, lev_e, cmap, units),
                  (err, "Absolute value of error", nice_levels(0.0, _finite_range(err)[1] or 1.0, 10),
                   _cmap("magma"), units)]
    if s is not None:
        panels.append((s, "Posterior standard deviation", nice_levels(*_finite_range(s), 10),
                       _cmap("cividis"), std_units))
    spacing = _nn_distance(x, y)
    if kind == "contour" and layout.kind == "lattice":
        sx, sy = layout.spacing
        if extent is not None:
            sx *= abs(extent[1] - extent[0])
            sy *= abs(extent[3] - extent[2])
        # a quarter cell, at least 2.5 % of the span: room for the circles on the outer robots
        pad_x, pad_y = max(0.25 * sx, 0.025 * np.ptp(x)), max(0.25 * sy, 0.025 * np.ptp(y))
    else:
        pad_x = max(0.04 * np.ptp(x), 0.6 * spacing)
        pad_y = max(0.04 * np.ptp(y), 0.6 * spacing)
    frame = _frame(x, y, pad_x, pad_y, _data_aspect(extent))
    # Panels a little taller than their boxes need: a fixed-aspect box that fills its cell's
    # height would push its title and labels out of the constrained layout.
    height = 3.0 * frame[2] + 1.0 + (0.35 if title else 0.0) + (0.35 if acc is not None else 0.0)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.4 * len(panels), height), layout="constrained",
                             squeeze=False)
    axes = axes[0]
    # scatter marker diameter in points: ~80 % of the typical spacing on a ~3.1 in wide box
    diam = float(np.clip(0.8 * spacing / (frame[0][1] - frame[0][0]) * 3.1 * 72, 3.0, 14.0))
    for ax, (v, name, lev, cm, label) in zip(axes, panels):
        finite = np.isfinite(v)
        mappable = None
        if kind == "contour" and finite.any():
            bad = ~finite
            tmask = bad[tri.triangles].any(1)
            if tri.mask is not None:
                tmask |= tri.mask
            if not tmask.all():
                t = mtri.Triangulation(tri.x, tri.y, tri.triangles, mask=tmask)
                mappable = ax.tricontourf(t, np.where(finite, v, 0.0), levels=lev, cmap=cm,
                                          extend="neither")
            ax.plot(x, y, ".", color="k", ms=1.5, alpha=0.4)
        if mappable is None:
            mappable = ax.scatter(x, y, c=v, cmap=cm, norm=mcolors.Normalize(vmin=lev[0], vmax=lev[-1]),
                                  s=diam ** 2, edgecolors="0.3", linewidths=0.3, plotnonfinite=True,
                                  zorder=3)
        if acc is not None and len(acc):
            ms = 5.0 if kind == "contour" else diam + 3.5
            ax.plot(x[acc], y[acc], ms=ms, **_CIRCLE)
        ax.set_title(name)
        _map_axes(ax, extent, xy_units)
        _apply_frame(ax, frame)
        _colorbar(fig, mappable, ax, lev, label)
    if acc is not None:
        ms = 5.0 if kind == "contour" else diam + 3.5
        handle = Line2D([], [], ms=ms, label=_accessible_label(len(acc)), **_CIRCLE)
        handle.set_mfc("0.6")
        _bottom_legend(fig, [handle])
    return fig


def _line_estimate(fig, axes, idx, e, s, acc, unit, std_units, mk):
    ax = axes[0]
    ax.plot(idx, e, "-", color="C1", lw=1.4, label="estimated", **mk)
    if s is not None:
        ax.fill_between(idx, e - 2 * s, e + 2 * s, color="C1", alpha=0.2, lw=0, label="estimate ± 2 std")
        axes[1].plot(idx, s, "-", color="C4", lw=1.2, **mk)
        axes[1].set_title("Posterior standard deviation")
        axes[1].set_ylabel("std" + (f" ({std_units})" if std_units else ""))
    ax.set_title("Estimated field")
    ax.set_ylabel("value" + unit)
    if acc is not None and len(acc):
        ax.plot(acc, e[acc], marker="o", ls="none", mfc="none", mec="k", mew=0.9, ms=6,
                label=_accessible_label(len(acc)))
    for a_ in axes:
        a_.grid(True, alpha=0.3)
    axes[-1].set_xlabel("robot index")
    _bottom_legend(fig, ax.get_legend_handles_labels()[0])
    return fig


def _line_figure(a, e, err, s, acc, units, std_units):
    n = len(e)
    idx = np.arange(n)
    rows = (3 if s is not None else 2) if a is not None else (2 if s is not None else 1)
    fig, axes = plt.subplots(rows, 1, figsize=(9.5, 2.5 * rows + 0.9), sharex=True,
                             layout="constrained", squeeze=False)
    axes = axes[:, 0]
    unit = f" ({units})" if units else ""
    mk = {"marker": "." if n <= 200 else None, "ms": 3}
    ax = axes[0]
    if a is None:  # no ground truth: the estimate's row, and the std's
        return _line_estimate(fig, axes, idx, e, s, acc, unit, std_units, mk)
    ax.plot(idx, a, "-", color="C0", lw=1.4, label="actual", **mk)
    ax.plot(idx, e, "--", color="C1", lw=1.4, label="estimated", **mk)
    if s is not None:
        ax.fill_between(idx, e - 2 * s, e + 2 * s, color="C1", alpha=0.2, lw=0,
                        label="estimate ± 2 std")
    ax.set_title("Actual and estimated field")
    ax.set_ylabel("value" + unit)
    axes[1].plot(idx, err, "-", color="C3", lw=1.2, **mk)
    axes[1].set_title("Absolute value of error")
    axes[1].set_ylabel("|error|" + unit)
    axes[1].set_ylim(bottom=0)
    if s is not None:
        axes[2].plot(idx, s, "-", color="C4", lw=1.2, **mk)
        axes[2].set_title("Posterior standard deviation")
        axes[2].set_ylabel("std" + (f" ({std_units})" if std_units else ""))
    if acc is not None and len(acc):
        circ = {"marker": "o", "ls": "none", "mfc": "none", "mec": "k", "mew": 0.9, "ms": 6, "clip_on": False, "zorder": 4}
        ax.plot(acc, a[acc], label=_accessible_label(len(acc)), **circ)
        axes[1].plot(acc, err[acc], **circ)
        if s is not None:
            axes[2].plot(acc, s[acc], **circ)
    for a_ in axes:
        a_.margins(x=0.02, y=0.08)
        a_.grid(True, alpha=0.3)
        a_.yaxis.set_major_formatter(ScalarFormatter(useOffset=False))
        a_.yaxis.set_major_locator(MaxNLocator(nbins=6, steps=_NICE_STEPS))
        a_.xaxis.set_major_locator(MaxNLocator(nbins=10, steps=_NICE_STEPS, integer=True))
    axes[1].set_ylim(bottom=0)
    axes[-1].set_xlabel("robot index")
    axes[-1].set_xlim(-0.5 - 0.02 * n, n - 0.5 + 0.02 * n)
    _bottom_legend(fig, ax.get_legend_handles_labels()[0])
    return fig


def plot_field_comparison(positions, actual, estimate, path, *, extent=None, units: str = "",
                          title: str | None = None, cmap=None, levels=15, accessible=None,
                          std=None, std_units: str | None = None, shared_scale: bool | None = None,
                          style: str = "auto", position_units: str | None = None) -> Path:
    """The actual field, the estimate, ``|estimate - actual|`` and, given ``std``, the posterior
    standard deviation, side by side; written as a PNG.

    Parameters
    ----------
    positions : (N, 2) robot positions (x east, y north): on the unit square (the networks'
        default), or in ``position_units``.
    actual, estimate : (N,) field values at the robots; NaN values are left blank (grey dots).
        ``actual=None`` (no ground truth, e.g. a swarm's own log): the estimate and, given
        ``std``, its standard deviation alone (:func:`plot_estimate_map` draws them as surfaces
        over the swarm's area).
    path : where the PNG goes (parent folders are created; written atomically).
    extent : optional ``(lon_min, lon_max, lat_min, lat_max)``: the unit square is drawn as
        that box (SPEC §6 mapping), with longitude (°W/°E) and latitude (°S/°N) axes.
    units : colourbar label, e.g. ``"psu"``.
    title : figure title.
    cmap : colormap of the field panels (default :func:`field_colormap`).
    levels : about how many contour levels (round values, :func:`nice_levels`), or the levels.
    accessible : optional indices (or a boolean mask) of the robots that are read; drawn as
        circles, with a legend entry, so the error can be read against the sensor placement.
    std : optional (N,) posterior standard deviation of the estimate: a fourth panel with its
        own colour scale (a band of ± 2 std around the estimate in the line layout).
    std_units : its colourbar label (default ``units``).
    shared_scale : ``True``: actual and estimate share one colour scale (their joint range);
        ``False``: each has its own. Default (``None``): shared when each of the two fields
        spans at least half (:data:`SHARED_SCALE_MIN_OVERLAP`) of their joint range, separate
        otherwise, so a spike or an offset in one does not flatten the other to one colour.
        The error and the standard deviation always have their own scales.
    style : ``"auto"`` (by :func:`plot_layout`: lattice -> contours, collinear/degenerate ->
        line, irregular -> scatter), ``"contour"`` (also on irregular positions where their
        Delaunay triangulation is valid and well-shaped, else scatter), ``"scatter"`` or
        ``"line"``. Positions that cannot be drawn in 2-D always give the line layout.
    position_units : the units of the x/y axes, e.g. ``"m"`` (default: ``"unit square"`` for
        positions on it, else none); not with ``extent``.
    """
    return _save(field_comparison_figure(positions, actual, estimate, extent=extent, units=units,
                                         title=title, cmap=cmap, levels=levels, accessible=accessible,
                                         std=std, std_units=std_units, shared_scale=shared_scale,
                                         style=style, position_units=position_units), path)
