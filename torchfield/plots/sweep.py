"""Error against sensor ratio from a collected sweep (:mod:`torchfield.app.collect`): one line
per topology and N, intervals over seeds as error bars."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ._common import _save

__all__ = ["plot_sweep"]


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
