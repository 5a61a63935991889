"""Scales and axes of the map figures: round contour levels, colourbars, plain or
longitude/latitude axes, frames that keep every robot inside, robot index lists, the circles
of the read robots and the legend below the panels."""

from __future__ import annotations

import math

import matplotlib.patheffects as pe
import numpy as np
from matplotlib.ticker import FuncFormatter, MaxNLocator, ScalarFormatter

from ._common import _NICE_STEPS, _np

__all__ = ["nice_levels"]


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


def _panel_levels(levels, lo, hi):
    if np.ndim(levels) == 1:
        return np.asarray(levels, float)
    return nice_levels(lo, hi, int(levels))
