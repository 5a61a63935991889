"""Figures: actual, estimated and |error| fields side by side (the paper's Figs. "estimate chain/grid").

matplotlib with the non-interactive Agg backend; every function writes a PNG and returns
the figure's path. Geographic fields pass ``extent=(lon_min, lon_max, lat_min, lat_max)``
to get lon/lat axes; ``units`` labels the colorbars (e.g. ``"psu"``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt
import matplotlib.tri as mtri
import numpy as np

from .io import atomic_write

__all__ = ["field_colormap", "plot_field_comparison", "plot_sweep"]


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
                          title: str | None = None, cmap=None, levels: int = 15,
                          accessible=None) -> Path:
    """Contour plots of the actual field, the estimate and ``|estimate - actual|``.

    Parameters
    ----------
    positions : (N, 2) robot positions on the unit square (x east, y north).
    actual, estimate : (N,) field values at the robots.
    path : where the PNG goes (parent folders are created; written atomically).
    extent : optional ``(lon_min, lon_max, lat_min, lat_max)``: the unit square is drawn as
        that box (SPEC §6 mapping), with degree axes.
    units : colorbar label, e.g. ``"psu"``.
    accessible : optional indices of the robots that are read; drawn as open circles (the
        paper's yellow region) so the error can be read against the sensor placement.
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
        if accessible is not None:
            acc = _np(accessible).astype(int).reshape(-1)
            ax.plot(x[acc], y[acc], "o", mfc="none", mec="w", mew=0.8, ms=4, alpha=0.9)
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
