"""Regularisation-parameter curves (GCV, L-curve, discrepancy ...), one panel each, with the
chosen and the oracle λ marked."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ._common import _np, _save

__all__ = ["lambda_curves_figure", "plot_lambda_curves"]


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
