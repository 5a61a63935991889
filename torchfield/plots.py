"""Figures: actual, estimated and |error| fields side by side (the paper's Figs. "estimate chain/grid"),
a network's sensor sets, and regularisation-parameter curves.

matplotlib with the non-interactive Agg backend; every ``plot_*`` function writes a PNG
atomically (:func:`torchfield.io.atomic_write`) and returns its path, and every ``*_figure``
function builds the same :class:`matplotlib.figure.Figure` without writing it (for notebooks
and tests; close it with ``plt.close(fig)``). Inputs are numpy arrays, tensors or lists.

How a field is drawn depends on where the robots are (:func:`plot_layout`):

* ``"lattice"`` -- positions on a regular lattice (grids, tori, chains and rings laid on the
  square serpentine lattice, lattices with missing cells): filled contours on the lattice's
  own triangulation;
* ``"line"`` -- collinear positions (chains and rings of non-square length), duplicate or
  non-finite positions, fewer than 3 robots: value against robot index, actual and estimate
  on one axis, ``|error|`` (and the standard deviation) below;
* ``"scatter"`` -- any other layout (random geometric graphs, irregular positions): robots as
  dots coloured by value.

Geographic fields pass ``extent=(lon_min, lon_max, lat_min, lat_max)`` to get longitude and
latitude axes (°W/°E, °S/°N); ``units`` labels the colourbars (e.g. ``"psu"``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.colors as mcolors
import matplotlib.patheffects as pe
import matplotlib.pyplot as plt
import matplotlib.tri as mtri
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, MaxNLocator, ScalarFormatter

from .io import atomic_write

__all__ = ["estimate_map_figure", "field_colormap", "field_comparison_figure", "lambda_curves_figure",
           "nice_levels", "plot_estimate_map", "plot_field_comparison", "plot_lambda_curves", "plot_layout", "plot_sensor_sets",
           "plot_sweep", "sensor_sets_figure"]

#: Steps MaxNLocator may use between ticks and levels: 1, 2, 2.5, 5 times a power of ten.
_NICE_STEPS = [1, 2, 2.5, 5, 10]
#: actual/estimate share a colour scale by default when each spans at least this share of
#: their common range (see :func:`field_comparison_figure`).
SHARED_SCALE_MIN_OVERLAP = 0.5


def field_colormap(units: str | None = None):
    """cmocean's ``haline`` for salinity where installed, else the perceptual ``viridis``."""
    if units and "psu" in units:
        try:
            import cmocean

            return cmocean.cm.haline
        except ImportError:
            pass
    return "viridis"


def _np(a):
    return a.detach().cpu().numpy() if hasattr(a, "detach") else np.asarray(a)


def _cmap(cmap):
    cm = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap
    return cm.with_extremes(bad="0.8")


# --------------------------------------------------------------------------- layout detection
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


# --------------------------------------------------------------------------- scales and axes
def nice_levels(lo: float, hi: float, n: int = 15) -> np.ndarray:
    """About ``n`` equally spaced round levels (steps of 1, 2, 2.5 or 5 x 10^k) covering [lo, hi]."""
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        lo, hi = 0.0, 1.0
    if hi < lo:
        lo, hi = hi, lo
    if hi == lo:
        pad = abs(lo) * 1e-3 if lo != 0 else 1.0
        lo, hi = lo - pad, hi + pad
    lev = MaxNLocator(nbins=max(int(n), 1), steps=_NICE_STEPS).tick_values(lo, hi)
    step = lev[1] - lev[0]
    lev = lev[(lev >= lo - step * (1 - 1e-9)) & (lev <= hi + step * (1 - 1e-9))]
    return _round_ticks(lev)


def _round_ticks(v: np.ndarray) -> np.ndarray:
    """Strip float noise (0.30000000000000004 -> 0.3) from locator output."""
    if len(v) < 2:
        return v
    step = abs(v[1] - v[0])
    digits = max(0, -math.floor(math.log10(step)) + 3) if step > 0 else 12
    return np.round(v, digits) + 0.0


def _finite_range(*arrays):
    vals = np.concatenate([np.asarray(a, float).ravel() for a in arrays])
    vals = vals[np.isfinite(vals)]
    return (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)


def _share_by_default(a, e) -> bool:
    lo, hi = _finite_range(a, e)
    union = hi - lo
    if union == 0:
        return True
    ra, re = np.subtract(*_finite_range(a)[::-1]), np.subtract(*_finite_range(e)[::-1])
    return min(ra, re) >= SHARED_SCALE_MIN_OVERLAP * union


def _colorbar(fig, mappable, ax, levels, label: str):
    # an inset beside the panel: exactly the box's height whatever the figure's shape
    cb = fig.colorbar(mappable, cax=ax.inset_axes([1.04, 0.0, 0.05, 1.0]))
    ticks = MaxNLocator(nbins=6, steps=_NICE_STEPS).tick_values(levels[0], levels[-1])
    eps = 1e-9 * (levels[-1] - levels[0])
    cb.set_ticks(_round_ticks(ticks[(ticks >= levels[0] - eps) & (ticks <= levels[-1] + eps)]))
    fmt = ScalarFormatter(useOffset=False, useMathText=True)
    fmt.set_powerlimits((-3, 4))
    cb.ax.yaxis.set_major_formatter(fmt)
    cb.minorticks_off()
    if label:
        cb.set_label(label)
    return cb


def _lon_label(v, _pos=None):
    v = (float(v) + 180.0) % 360.0 - 180.0
    if abs(v) < 1e-9:
        return "0°"
    return f"{abs(v):g}°{'W' if v < 0 else 'E'}"


def _lat_label(v, _pos=None):
    v = float(v)
    if abs(v) < 1e-9:
        return "0°"
    return f"{abs(v):g}°{'S' if v < 0 else 'N'}"


def _data_aspect(extent) -> float:
    """Display length of a y unit over that of an x unit: 1, or 1/cos(latitude) on a map (a
    degree of longitude is shorter than one of latitude)."""
    if extent is None:
        return 1.0
    lat = 0.5 * (float(extent[2]) + float(extent[3]))
    return 1.0 / max(math.cos(math.radians(lat)), 0.1)


def _xy_units(pos: np.ndarray, position_units: str | None) -> str:
    """The label of plain x/y axes: the units given, else "unit square" for positions on it
    (the networks' default, dimensionless), else none (units unknown)."""
    if position_units is not None:
        return str(position_units)
    ok = np.isfinite(pos).all(1)
    on_square = ok.any() and bool(((pos[ok] >= -1e-9) & (pos[ok] <= 1 + 1e-9)).all())
    return "unit square" if on_square else ""


def _map_axes(ax, extent, xy_units: str = ""):
    """Plain x/y axes labelled with ``xy_units``, or longitude/latitude axes with hemisphere
    letters for ``extent``."""
    if extent is None:
        u = f" ({xy_units})" if xy_units else ""
        ax.set_xlabel(f"x{u}")
        ax.set_ylabel(f"y{u}")
        return
    ax.set_xlabel("longitude")
    ax.set_ylabel("latitude")
    ax.xaxis.set_major_formatter(FuncFormatter(_lon_label))
    ax.yaxis.set_major_formatter(FuncFormatter(_lat_label))
    ax.xaxis.set_major_locator(MaxNLocator(nbins=7, steps=_NICE_STEPS))
    ax.yaxis.set_major_locator(MaxNLocator(nbins=7, steps=_NICE_STEPS))


def _to_map(pos, extent):
    x, y = pos[:, 0].copy(), pos[:, 1].copy()
    if extent is not None:
        lon0, lon1, lat0, lat1 = (float(v) for v in extent)
        x, y = lon0 + x * (lon1 - lon0), lat0 + y * (lat1 - lat0)
    return x, y


def _frame(x, y, pad_x, pad_y, aspect: float = 1.0):
    """Limits that keep every robot (and its circle) inside the axes, and the box aspect
    (height / width) that draws them at ``aspect`` (display length of a y unit over an x unit)."""
    ok = np.isfinite(x) & np.isfinite(y)
    if not ok.any():
        return (0.0, 1.0), (0.0, 1.0), 1.0
    xl = (x[ok].min() - pad_x, x[ok].max() + pad_x)
    yl = (y[ok].min() - pad_y, y[ok].max() + pad_y)
    box = float(np.clip((yl[1] - yl[0]) * aspect / max(xl[1] - xl[0], 1e-300), 0.2, 5.0))
    return xl, yl, box


def _apply_frame(ax, frame):
    xl, yl, box = frame
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_box_aspect(box)


def _nn_distance(x, y) -> float:
    p = np.stack([x, y], 1)
    if len(p) < 2:
        return 1.0
    sub = p[:: max(1, len(p) // 500)]  # a sample is enough for the median spacing
    d = np.sqrt(((sub[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    d[d == 0] = np.inf
    m = np.median(d.min(1))
    return float(m) if np.isfinite(m) and m > 0 else 1.0


def _indices(accessible, n: int, what: str = "accessible") -> np.ndarray:
    idx = np.asarray(_np(accessible)).reshape(-1)
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise ValueError(f"a boolean {what} mask must have shape ({n},), got {idx.shape}")
        return np.flatnonzero(idx)
    if idx.size and not np.all(np.asarray(idx, float) == np.rint(np.asarray(idx, float))):
        raise ValueError(f"{what} robots must be integer indices")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"{what} indices must lie in 0..{n - 1}")
    return np.unique(idx)


_CIRCLE = {"marker": "o", "ls": "none", "mfc": "none", "mec": "w", "mew": 1.1, "clip_on": False, "zorder": 5,
               "path_effects": [pe.withStroke(linewidth=2.4, foreground="k")]}


def _accessible_label(k: int) -> str:
    return f"accessible robots (k = {k})"


def _bottom_legend(fig, handles, ncols: int | None = None):
    """One legend for the whole figure, centred below the panels."""
    return fig.legend(handles=handles, loc="outside lower center", ncols=ncols or len(handles),
                      frameon=False)


# --------------------------------------------------------------------------- field comparison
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


def _panel_levels(levels, lo, hi):
    if np.ndim(levels) == 1:
        return np.asarray(levels, float)
    return nice_levels(lo, hi, int(levels))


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


# --------------------------------------------------------------------------- maps without truth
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


# --------------------------------------------------------------------------- sensor sets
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


# --------------------------------------------------------------------------- lambda curves
def _fmt_lam(v: float) -> str:
    m, ex = f"{float(v):.1e}".split("e")
    m = m.removesuffix(".0")
    return f"{m}e{int(ex)}"


def _interp_log(lams, vals, at):
    """Value of a curve at λ = ``at``, linear in log λ (and in log value where positive)."""
    ok = np.isfinite(vals) & (lams > 0)
    if ok.sum() < 1 or not (at > 0):
        return np.nan
    lx, v = np.log(lams[ok]), vals[ok]
    if ok.sum() == 1:
        return float(v[0])
    pos = (v > 0).all()
    f = np.interp(np.log(at), lx, np.log(v) if pos else v, left=np.nan, right=np.nan)
    return float(np.exp(f)) if pos else float(f)


def lambda_curves_figure(lams, curves: dict, chosen: dict | None = None, oracle: float | None = None,
                         *, title: str | None = None, xlabel: str = "regularisation parameter λ"):
    """The figure of :func:`plot_lambda_curves`, not written anywhere (close it when done)."""
    lam = np.asarray(_np(lams), dtype=float).reshape(-1)
    if lam.size == 0 or not isinstance(curves, dict) or not curves:
        raise ValueError("lams must be non-empty and curves a non-empty dict {name: values}")
    order = np.argsort(lam)
    lam = lam[order]
    data = {}
    for name, c in curves.items():
        v = np.asarray(_np(c), dtype=float)
        if v.shape == (len(lam),) or v.shape == (len(lam), 2):
            data[str(name)] = v[order]
        else:
            raise ValueError(f"curve {name!r} must have shape ({len(lam)},) (against λ) or "
                             f"({len(lam)}, 2) (residual norm, solution norm), got {v.shape}")
    chosen = {str(k): float(v) for k, v in (chosen or {}).items() if v is not None and np.isfinite(v)}
    oracle = None if oracle is None or not np.isfinite(oracle) else float(oracle)
    extra = [k for k in chosen if k not in data]  # chosen λ of no plotted curve: on every panel
    fig, axes = plt.subplots(1, len(data), figsize=(4.6 * len(data), 4.0), layout="constrained",
                             squeeze=False)
    colours = {k: f"C{i + 1}" for i, k in enumerate(extra)}
    for ax, (name, v) in zip(axes[0], data.items()):
        marks = ([(name, chosen[name], "C3", f"chosen λ = {_fmt_lam(chosen[name])}")] if name in chosen else [])
        marks += [(k, chosen[k], colours[k], f"{k}: λ = {_fmt_lam(chosen[k])}") for k in extra]
        if v.ndim == 1:
            ok = np.isfinite(v) & (lam > 0)
            ax.plot(lam[ok], v[ok], "-", color="C0", lw=1.5, marker="." if ok.sum() <= 60 else None)
            ax.set_xscale("log")
            if ok.any() and (v[ok] > 0).all():
                ax.set_yscale("log")
            for _, at, col, label in marks:
                ax.axvline(at, color=col, ls="--", lw=1.2, label=label)
                ax.plot([at], [_interp_log(lam, v, at)], "o", color=col, ms=6, zorder=4)
            if oracle is not None:
                ax.axvline(oracle, color="k", ls=":", lw=1.4, label=f"oracle λ = {_fmt_lam(oracle)}")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(name)
        else:
            r, sn = v[:, 0], v[:, 1]
            ok = np.isfinite(r) & np.isfinite(sn) & (r > 0) & (sn > 0)
            ax.plot(r[ok], sn[ok], "-", color="C0", lw=1.5, marker="." if ok.sum() <= 60 else None)
            ax.set_xscale("log")
            ax.set_yscale("log")
            for _, at, col, label in marks:
                ax.plot([_interp_log(lam, r, at)], [_interp_log(lam, sn, at)], "o", color=col, ms=7,
                        zorder=4, label=label)
            if oracle is not None:
                ax.plot([_interp_log(lam, r, oracle)], [_interp_log(lam, sn, oracle)], "*", color="k",
                        ms=11, zorder=5, label=f"oracle λ = {_fmt_lam(oracle)}")
            ax.set_xlabel("residual norm")
            ax.set_ylabel("solution norm")
        ax.set_title(name)
        ax.grid(True, which="major", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def plot_lambda_curves(lams, curves: dict, chosen: dict | None, oracle: float | None, path, *,
                       title: str | None = None, xlabel: str = "regularisation parameter λ") -> Path:
    """Regularisation-parameter curves (GCV, L-curve, discrepancy ...), one panel each, with the
    chosen and the oracle λ marked; written as a PNG.

    Parameters
    ----------
    lams : (n,) the λ values the curves were evaluated at (any order; drawn on a log axis).
    curves : ``{name: values}``; values of shape (n,) are drawn against λ (log y axis where all
        are positive, linear otherwise, e.g. a signed discrepancy); shape (n, 2) is an L-curve,
        ``(residual norm, solution norm)`` per λ, drawn log-log.
    chosen : ``{name: λ}`` (or None): a λ named like a curve is marked on that curve's panel (dashed line
        and dot, or a dot on an L-curve, placed by interpolation in log λ); other names are
        marked on every panel with their name in the legend.
    oracle : the λ of least true error, marked on every panel (dotted line, or a star on an
        L-curve); None to leave it out.
    path : where the PNG goes (parent folders are created; written atomically).
    """
    return _save(lambda_curves_figure(lams, curves, chosen, oracle, title=title, xlabel=xlabel), path)


# --------------------------------------------------------------------------- writing
def _save(fig, path) -> Path:
    """Write atomically: a crash never leaves a half-written PNG under the final name."""
    path = Path(path)
    try:
        return atomic_write(path, lambda f: fig.savefig(f, dpi=110, format=path.suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)


def plot_sweep(groups, path, *, metric: str = "rel_error", x: str = "_ratio",
               xlabel: str = "sensor ratio k / N", title: str | None = None) -> Path:
    """Error vs sensor ratio from a collected sweep: one line per topology and N.

    ``groups`` are rows of :func:`torchfield.app.collect.group_stats`: dicts with the group's
    override values, ``_network``/``_N``/``_ratio`` (from the jobs' metrics) and
    ``{metric}_mean``, ``{metric}_ci_low``, ``{metric}_ci_high``. Rows that differ in other
    swept keys (``solver``, ``noise.sigma``...) get lines of their own. Intervals (over seeds)
    are drawn as error bars where a group has more than one member.
    """
    rows = [g for g in groups if g.get(x) is not None and g.get(f"{metric}_mean") is not None]
    if not rows:
        raise ValueError(f"no rows with {x!r} and {metric}_mean to plot")
    skip = {"sensors.ratio", "sensors.count", "network", "network.n", "n", "plot", "threads"}
    keys = {k for g in rows for k in g if not k.startswith("_") and k not in skip
            and not k.startswith(tuple(f"{m}_" for m in _METRIC_PREFIXES))}
    # Only keys that vary name a line; a constant (solver=direct everywhere) goes to the title.
    other = sorted(k for k in keys if len({str(g.get(k)) for g in rows}) > 1)
    fixed = ", ".join(f"{k}={rows[0][k]}" for k in sorted(keys - set(other)) if rows[0].get(k) not in (None, ""))
    lines: dict = {}
    for g in rows:
        extra = ", ".join(f"{k}={g[k]}" for k in other if g.get(k) not in (None, ""))
        label = f"{g.get('_network')} N={g.get('_N')}" + (f", {extra}" if extra else "")
        lines.setdefault(label, []).append(g)
    fig, ax = plt.subplots(figsize=(7, 4.8), constrained_layout=True)
    for label in sorted(lines, key=lambda s: (s.split()[0], len(s), s)):
        pts = sorted(lines[label], key=lambda g: g[x])
        xs = np.array([g[x] for g in pts], float)
        ys = np.array([g[f"{metric}_mean"] for g in pts], float)
        lo = np.array([g.get(f"{metric}_ci_low", np.nan) for g in pts], float)
        hi = np.array([g.get(f"{metric}_ci_high", np.nan) for g in pts], float)
        style = "-o" if str(pts[0].get("_network")) == "grid" else "--s"
        if np.isfinite(lo).any():
            yerr = np.vstack([np.nan_to_num(ys - lo), np.nan_to_num(hi - ys)])
            ax.errorbar(xs, ys, yerr=yerr, fmt=style, ms=4, capsize=3, label=label)
        else:
            ax.plot(xs, ys, style, ms=4, label=label)
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(metric.replace("_", " "))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or f"{metric.replace('_', ' ')} vs sensor ratio" + (f" ({fixed})" if fixed else ""),
                 fontsize=10)
    return _save(fig, path)


# Columns group_stats derives from each metric (``rel_error_mean`` ...): not line identities.
_METRIC_PREFIXES = ("rel_error", "rmse", "max_abs_error", "dist_to_exact", "iterations", "seconds")
