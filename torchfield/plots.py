"""Figures: actual, estimated and |error| fields side by side (the paper's Figs. "estimate chain/grid").

matplotlib with the non-interactive Agg backend; every function writes a PNG and returns
the figure's path. Geographic fields pass ``extent=(lon_min, lon_max, lat_min, lat_max)``
to get lon/lat axes; ``units`` labels the colorbars (e.g. ``"psu"``).
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.tri as mtri  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_field_comparison", "field_colormap"]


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


def plot_field_comparison(positions, actual, estimate, path, *, extent=None, units: str = "",
                          title: str | None = None, cmap=None, levels: int = 15) -> Path:
    """Contour plots of the actual field, the estimate and ``|estimate - actual|``.

    Parameters
    ----------
    positions : (N, 2) robot positions on the unit square (x east, y north).
    actual, estimate : (N,) field values at the robots.
    path : where the PNG goes (parent folders are created; written atomically).
    extent : optional ``(lon_min, lon_max, lat_min, lat_max)``: the unit square is drawn as
        that box (SPEC §6 mapping), with degree axes.
    units : colorbar label, e.g. ``"psu"``.
    """
    pos, a, e = _np(positions).astype(float), _np(actual).astype(float), _np(estimate).astype(float)
    if pos.ndim != 2 or pos.shape[1] != 2 or a.shape != (pos.shape[0],) or e.shape != a.shape:
        raise ValueError(f"positions (N, 2) and fields (N,) expected, got {pos.shape}, {a.shape}, {e.shape}")
    x, y = pos[:, 0], pos[:, 1]
    xlabel, ylabel = "x (m)", "y (m)"
    if extent is not None:
        lon0, lon1, lat0, lat1 = extent
        x, y = lon0 + x * (lon1 - lon0), lat0 + y * (lat1 - lat0)
        xlabel, ylabel = "longitude (°E)", "latitude (°N)"
    tri = mtri.Triangulation(x, y)
    cmap = cmap or field_colormap(units)
    lo, hi = min(a.min(), e.min()), max(a.max(), e.max())
    if hi <= lo:
        hi = lo + 1e-12
    field_levels = np.linspace(lo, hi, levels)
    err = np.abs(e - a)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    panels = [(a, "Actual field", field_levels, cmap), (e, "Estimated field", field_levels, cmap),
              (err, "Absolute value of error", levels, "magma")]
    for ax, (v, name, lev, cm) in zip(axes, panels):
        cs = ax.tricontourf(tri, v, levels=lev, cmap=cm)
        ax.plot(x, y, ".", color="k", ms=1.5, alpha=0.4)
        ax.set_title(name)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_aspect("equal" if extent is None else "auto")
        cb = fig.colorbar(cs, ax=ax, shrink=0.85)
        if units:
            cb.set_label(units)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _save(fig, path) -> Path:
    """Write atomically: a crash never leaves a half-written PNG under the final name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    os.replace(tmp, path)
    return path
