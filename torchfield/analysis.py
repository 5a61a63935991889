"""The analysis figures of SPEC §4-§5, each as a PNG with its data beside it (CSV and JSON).

:func:`trace_bounds_figure`      Theorem 1 bounds and the exact trace vs sensor ratio, chain vs grid
                                 (the paper's Fig. "bounds"; exact at N = 10^4 too).
:func:`energy_figure`            first-order Laplacian energy vs N, chain vs grid (Fig. "performance").
:func:`metrics_vs_error_figure`  every degree-of-observability metric against the reconstruction
                                 error over sensor ratios: which metric predicts estimation quality.

Each function returns a JSON-serialisable dict: the numbers drawn plus ``files`` (the paths
written). Non-finite floats become ``None`` in the JSON. Chains and grids of equal N share the
lattice sites (SPEC §1), the accessible robots are the first k (the paper's convention).
"""

from __future__ import annotations

import csv
import io
import json
import math
from contextlib import contextmanager
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

from .fields import gaussian_field
from .io import json_safe, write_text
from .networks import chain, grid, sensor_count
from .observability import gramian_diagonal, laplacian_energy, observability_metrics, trace_bounds
from .observer import Observer
from .placement import place_sensors, placement_criterion
from .plots import _save
from .sampling import sample_count
from .solvers import reconstruct
from .spectra import laplacian_eigh
from .timekernel import sampled_kernel

__all__ = ["energy_figure", "metrics_vs_error_figure", "trace_bounds_figure"]

_COLORS = {"chain": "tab:red", "grid": "tab:blue"}


def _square_side(n: int) -> int:
    n = int(n)
    side = math.isqrt(n)
    if n < 4 or side * side != n:
        raise ValueError(f"chain and grid are compared on a square lattice: N must be a perfect "
                         f"square >= 4, got {n}")
    return side


def _ratios(ratios, default) -> np.ndarray:
    r = np.asarray(default if ratios is None else ratios, dtype=float).reshape(-1)
    if r.size == 0 or not np.all((r > 0) & (r <= 1)):
        raise ValueError(f"sensor ratios must be a non-empty list in (0, 1], got {r.tolist()}")
    return r


def _write_csv(path: Path, header: list, rows: list) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows([[("" if isinstance(x, float) and not math.isfinite(x) else x) for x in r] for r in rows])
    return str(write_text(path, buf.getvalue()))


def _finish(result: dict, outdir: Path, stem: str, fig, header: list, rows: list) -> dict:
    files = {
        "png": str(_save(fig, outdir / f"{stem}.png")),
        "csv": _write_csv(outdir / f"{stem}.csv", header, rows),
    }
    files["json"] = str(outdir / f"{stem}.json")
    result = json_safe({**result, "files": files})
    write_text(Path(files["json"]), json.dumps(result, indent=1))
    return result


# -------------------------------------------------------------------------- Fig. "bounds"
def trace_bounds_figure(outdir, n: int = 100, ratios=None, T: float = 50.0) -> dict:
    """Theorem 1 bounds and the exact ``tr W_O(0, T)`` vs sensor ratio, chain(n) vs grid(√n x √n).

    The exact trace of the first k robots for every k at once: one :func:`gramian_diagonal`
    (O(N log N)) and a cumulative sum. Writes ``trace_bounds_n{n}.{png,csv,json}``.
    Default ratios: 0.01, 0.02, ..., 1. Returns ``ratio``, ``k``, per topology ``lower``,
    ``exact``, ``upper`` (seconds), ``chain_over_grid`` (exact-trace ratio), ``files``.
    """
    side = _square_side(n)
    r = _ratios(ratios, np.linspace(0.01, 1.0, 100))
    ks = torch.tensor([sensor_count(x, n) for x in r])
    result = {"n": n, "T": float(T), "ratio": r.tolist(), "k": ks.tolist()}
    for name, net in (("chain", chain(n)), ("grid", grid(side))):
        lower, upper = trace_bounds(net, ks, T)
        exact = torch.cumsum(gramian_diagonal(net, T), 0)[ks - 1]
        result[name] = {"lower": lower.tolist(), "exact": exact.tolist(), "upper": upper.tolist()}
    result["chain_over_grid"] = (np.array(result["chain"]["exact"]) / np.array(result["grid"]["exact"])).tolist()

    fig, ax = plt.subplots(figsize=(6.4, 4.6), constrained_layout=True)
    for name in ("chain", "grid"):
        d, col = result[name], _COLORS[name]
        ax.fill_between(r, d["lower"], d["upper"], color=col, alpha=0.12)
        ax.plot(r, d["upper"], "--", color=col, lw=1, label=f"{name}: upper bound")
        ax.plot(r, d["exact"], "-", color=col, lw=2, label=f"{name}: exact (first k)")
        ax.plot(r, d["lower"], ":", color=col, lw=1.5, label=f"{name}: lower bound")
    ax.set_yscale("log")
    ax.set_xlabel("sensor ratio k / N")
    ax.set_ylabel(r"tr $W_O(0, T)$  (s)")
    ax.set_title(f"Trace of the observability Gramian, N = {n}, T = {T:g} s")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    header = ["ratio", "k"] + [f"{t}_{q}" for t in ("chain", "grid") for q in ("lower", "exact", "upper")]
    rows = [[r[i], int(ks[i])] + [result[t][q][i] for t in ("chain", "grid") for q in ("lower", "exact", "upper")]
            for i in range(len(r))]
    return _finish(result, Path(outdir), f"trace_bounds_n{n}", fig, header, rows)


# --------------------------------------------------------------------- Fig. "performance"
_DEFAULT_SIDES = (2, 3, 4, 5, 6, 8, 10, 13, 16, 20, 25, 32, 40, 50, 63, 79, 100, 200, 500, 1000)


def _loglog_slope(x, y) -> float:
    half = len(x) // 2  # the large-N half: the asymptotic growth, not the small-N transient
    return float(np.polyfit(np.log(x[half:]), np.log(y[half:]), 1)[0]) if len(x) - half >= 2 else math.nan


def energy_figure(outdir, sizes=None) -> dict:
    """First-order Laplacian energy (SPEC §5) vs N for chain(N) and grid(√N x √N), log axes.

    ``sizes``: perfect squares >= 4 (default 4 .. 10^6). Writes ``energy.{png,csv,json}``.
    Returns ``n``, ``chain``, ``grid`` (seconds), ``chain_over_grid`` and the log-log
    ``slope`` of each over the larger half of the sizes (chain: 2, as (N^2 - 1)/12).
    """
    sizes = [s * s for s in _DEFAULT_SIDES] if sizes is None else [int(s) for s in sizes]
    if not sizes:
        raise ValueError("sizes is empty: give at least one network size")
    sides = [_square_side(s) for s in sizes]
    order = np.argsort(sizes)
    sizes, sides = [sizes[i] for i in order], [sides[i] for i in order]
    hc = np.array([laplacian_energy(chain(s * s)) for s in sides])
    hg = np.array([laplacian_energy(grid(s)) for s in sides])
    n = np.array(sizes, dtype=float)
    result = {"n": sizes, "chain": hc.tolist(), "grid": hg.tolist(),
              "chain_over_grid": (hc / hg).tolist(),
              "slope": {"chain": _loglog_slope(n, hc), "grid": _loglog_slope(n, hg)}}

    fig, ax = plt.subplots(figsize=(6.4, 4.6), constrained_layout=True)
    for name, h in (("chain", hc), ("grid", hg)):
        ax.loglog(n, h, "o-", ms=3, color=_COLORS[name],
                  label=f"{name} (slope {result['slope'][name]:.2f})")
    ax.set_xlabel("number of robots N")
    ax.set_ylabel(r"first-order Laplacian energy $\sum_{\lambda_i>0} 1/(2\lambda_i)$  (s)")
    ax.set_title("Robustness to noise: lower is better")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    rows = [[sizes[i], hc[i], hg[i]] for i in range(len(sizes))]
    return _finish(result, Path(outdir), "energy", fig, ["n", "chain", "grid"], rows)


# ------------------------------------------------------------ metrics vs reconstruction error
# (key, label, log-x): the metrics drawn, one panel each.
_PANELS = [
    ("W_trace", r"tr $W_O$ (s)", True),
    ("W_lambda_min", r"$\lambda_{min}(W_O)$ (noise; $\leq 0$ not drawn)", True),
    ("W_pseudo_logdet", r"$\sum \log\lambda(W_O)$ above floor", False),
    ("W_cond", r"cond $W_O$ (saturated)", True),
    ("W_rank", r"numerical rank of $W_O$", False),
    ("G_lambda_min", r"$\lambda_{min}(G+\lambda I)$", True),
    ("G_logdet", r"log det$(G+\lambda I)$", False),
    ("G_cond", r"cond$(G+\lambda I)$", True),
    ("G_effective_rank", r"#eig$(G) > \lambda$", False),
]


def _few_log_ticks(ax):
    # Log axes over dozens of decades get hundreds of minor tick labels, and laying them out
    # costs matplotlib seconds per panel: a handful of major ticks reads just as well.
    from matplotlib.ticker import LogLocator, NullLocator

    for axis in (ax.xaxis, ax.yaxis):
        if axis.get_scale() == "log":
            axis.set_major_locator(LogLocator(numticks=5))
            axis.set_minor_locator(NullLocator())


def _average_ranks(a: np.ndarray) -> np.ndarray:
    _, inverse, counts = np.unique(a, return_inverse=True, return_counts=True)
    start = np.cumsum(counts) - counts
    return (start + (counts - 1) / 2.0)[inverse]


@contextmanager
def _one_thread():
    """Run small dense LAPACK work on one thread, restoring the caller's setting after.

    Matrices of ~100 rows gain nothing from threads, and on a busy 2-core machine OpenMP
    spin-waiting made a 100x100 eigh 500x slower (0.8 s against 1.5 ms).
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _spearman(x, y) -> float:
    """Spearman rank correlation (average ranks for ties); NaN where it is undefined."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return math.nan
    return float(np.corrcoef(_average_ranks(x[ok]), _average_ranks(y[ok]))[0, 1])


def metrics_vs_error_figure(outdir, n: int = 100, ratios=None, T: float = 50.0, rate: float = 10.0,
                            lam: float = 1e-6) -> dict:
    """Each observability metric against the reconstruction error, chain(n) vs grid(√n x √n).

    For every sensor ratio (default 0.05 .. 0.9): the first k robots, the Gaussian test field
    (SPEC §6), noise-free data, ``reconstruct(method="direct")`` and its relative error, beside
    :func:`~torchfield.observability.observability_metrics`. ``spearman`` is the rank
    correlation of each metric with the error, pooled over both topologies: a metric that
    predicts estimation quality across topologies has a strongly negative value.
    Writes ``metrics_vs_error_n{n}.{png,csv,json}``.
    """
    side = _square_side(n)
    r = _ratios(ratios, [0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9])
    nets = [chain(n), grid(side)]
    x_true = torch.stack([gaussian_field(net.positions) for net in nets])  # (2, N): same lattice, two labellings
    per = {"chain": {"error": []}, "grid": {"error": []}}
    ks = []
    with _one_thread():
        for rho in r:
            k = sensor_count(rho, n)
            ks.append(k)
            obs = Observer(nets, nets[0].first(k), T=T, rate=rate)  # the two topologies as one batch
            err = reconstruct(obs, obs.observe(x_true), lam=lam, method="direct").relative_error(x_true)
            m = observability_metrics(obs, lam)
            for g, name in enumerate(("chain", "grid")):
                per[name]["error"].append(float(err[g]))
                for key, *_ in _PANELS:
                    per[name].setdefault(key, []).append(m[key][g])
    pooled_err = per["chain"]["error"] + per["grid"]["error"]
    spearman = {key: _spearman(per["chain"][key] + per["grid"][key], pooled_err) for key, *_ in _PANELS}
    # The headline comparison at the paper's sensor ratio 0.3 (or the nearest one computed).
    i = int(np.argmin(np.abs(r - 0.3)))
    c, gr = per["chain"], per["grid"]
    note = (f"at sensor ratio {r[i]:g} (k = {ks[i]}), the chain's trace {c['W_trace'][i]:.3g} s is "
            f"{c['W_trace'][i] / gr['W_trace'][i]:.2f}x the grid's {gr['W_trace'][i]:.3g} s, yet its "
            f"reconstruction error is {100 * c['error'][i]:.1f} % against {100 * gr['error'][i]:.2f} %")
    result = {"n": n, "T": float(T), "rate": float(rate), "lam": float(lam), "ratio": r.tolist(), "k": ks,
              "chain": per["chain"], "grid": per["grid"], "spearman": spearman, "note": note}

    fig, axes = plt.subplots(3, 3, figsize=(12, 10), constrained_layout=True)
    for ax, (key, label, logx) in zip(axes.flat, _PANELS):
        for name in ("chain", "grid"):
            x = np.array(per[name][key], float)
            ax.plot(x, per[name]["error"], "o-", ms=4, color=_COLORS[name], label=name)
        if logx:
            ax.set_xscale("log")
        ax.set_yscale("log")
        _few_log_ticks(ax)
        ax.set_xlabel(label)
        ax.set_ylabel("relative error")
        ax.set_title(f"Spearman (pooled) = {spearman[key]:+.2f}", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes.flat[0].legend()
    fig.suptitle(f"Which metric predicts reconstruction error? N = {n}, T = {T:g} s, {rate:g} Hz, "
                 f"lam = {lam:g}, ratios {r.min():g}..{r.max():g}\n{note}", fontsize=9)
    keys = ["error"] + [key for key, *_ in _PANELS]
    header = ["ratio", "k", "topology"] + keys
    rows = [[r[i], ks[i], name] + [per[name][key][i] for key in keys]
            for name in ("chain", "grid") for i in range(len(r))]
    return _finish(result, Path(outdir), f"metrics_vs_error_n{n}", fig, header, rows)


# ------------------------------------------------------------------ which robots to read (SPEC §8)
_SET_COLORS = {"first": "tab:gray", "random": "tab:olive", "spread": "tab:green", "trace": "tab:purple",
               "dopt": "tab:blue", "aopt": "tab:orange", "eopt": "tab:red"}


def _dense_errors(net, acc, X: torch.Tensor, T: float, rate: float, lam: float) -> np.ndarray:
    """Relative errors of the exact minimisers x* (SPEC §3) for noiseless data of fields X (B, N).

    Dense and modal: ``G = V ((V_S^T V_S) o K) V^T`` and ``b = G x0`` (noiseless data), so
    ``x* = (G + lam I)^-1 G x0``; float64, one eigendecomposition of G per set.
    """

    lam_v, V, _ = laplacian_eigh(net.dense_laplacian(), net.component_labels())
    M = sample_count(T, rate)
    K = sampled_kernel(lam_v, lam_v, M, 1.0 / rate)
    VS = V[torch.as_tensor(acc, dtype=torch.long)]
    G = V @ ((VS.T @ VS) * K) @ V.T
    g, U = torch.linalg.eigh(0.5 * (G + G.T))
    g = g.clamp_min(0.0)
    c = X @ U
    x = (c * (g / (g + lam))) @ U.T
    return ((x - X).norm(dim=-1) / X.norm(dim=-1)).numpy()


def _placed_sets(net, k: int, T: float, rate: float, lam: float, criteria, seeds: int) -> dict:
    sets = {"first": net.first(k), "spread": place_sensors(net, k, method="spread").accessible}
    for s in range(seeds):
        sets[f"random{s}"] = net.random(k, seed=s)
    for crit in criteria:
        sets[crit] = place_sensors(net, k, criterion=crit, T=T, rate=rate, lam=lam).accessible
    return sets


def placement_figure(outdir, n: int = 100, k: int = 30, T: float = 50.0, rate: float = 10.0,
                     lam: float = 1e-6) -> dict:
    """The robots each criterion reads, chain(n) and grid(√n x √n), with their reconstruction error.

    Sets: the paper's first k, the spread baseline, and the greedy + swap choice of each
    criterion of SPEC §8 (``trace`` is the continuous W_O of SPEC §4; the others the sampled
    G of SPEC §3). Error: the exact minimiser for the noiseless Gaussian test field (SPEC §6).
    Writes ``placement_n{n}_k{k}.{png,csv,json}``.
    """

    side = _square_side(n)
    names = ["first", "spread", "trace", "dopt", "aopt", "eopt"]
    per = {}
    with _one_thread():
        for net in (chain(n), grid(side)):
            sets = _placed_sets(net, k, T, rate, lam, ["trace", "dopt", "aopt", "eopt"], seeds=0)
            x = gaussian_field(net.positions)[None]
            per[net.kind] = {
                name: {"accessible": sets[name].tolist(),
                       "error": float(_dense_errors(net, sets[name], x, T, rate, lam)[0]),
                       **{c: float(placement_criterion(net, sets[name], c, T, rate, lam))
                          for c in ("trace", "dopt", "aopt", "eopt")}}
                for name in names}
    fig, axes = plt.subplots(2, len(names), figsize=(3.0 * len(names), 6.4), constrained_layout=True)
    for row, net in enumerate((chain(n), grid(side))):
        P = net.positions.numpy()
        E = net.edges.numpy()
        for col, name in enumerate(names):
            ax = axes[row, col]
            ax.plot(P[E].transpose(2, 1, 0)[0], P[E].transpose(2, 1, 0)[1], "-", color="0.85", lw=0.8)
            ax.scatter(P[:, 0], P[:, 1], s=8, color="0.6", zorder=2)
            acc = np.array(per[net.kind][name]["accessible"])
            ax.scatter(P[acc, 0], P[acc, 1], s=30, color=_SET_COLORS[name], zorder=3)
            ax.set_title(f"{net.kind}: {name}\nerror {100 * per[net.kind][name]['error']:.2f} %", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_aspect("equal")
    fig.suptitle(f"Which {k} of {n} robots to read (T = {T:g} s, {rate:g} Hz, lam = {lam:g}; "
                 "Gaussian field, noiseless, exact x*)", fontsize=10)
    result = {"n": n, "k": k, "T": float(T), "rate": float(rate), "lam": float(lam), "sets": per}
    header = ["topology", "set", "error", "trace", "dopt", "aopt", "eopt", "accessible"]
    rows = [[t, name, per[t][name]["error"], per[t][name]["trace"], per[t][name]["dopt"],
             per[t][name]["aopt"], per[t][name]["eopt"], " ".join(map(str, per[t][name]["accessible"]))]
            for t in per for name in names]
    return _finish(result, Path(outdir), f"placement_n{n}_k{k}", fig, header, rows)


def placement_vs_k_figure(outdir, n: int = 100, ks=(10, 20, 30, 40, 50), T: float = 50.0,
                          rate: float = 10.0, lam: float = 1e-6, seeds: int = 5,
                          n_fields: int = 20) -> dict:
    """Criterion and reconstruction error vs k for first-k / random / spread / placed sets.

    chain(n) and grid(√n x √n); placed = greedy + swap for ``dopt`` and ``aopt`` (SPEC §8);
    random = the mean over ``seeds`` seeded sets. Error: mean relative error of the exact
    minimiser over the Gaussian test field and ``n_fields`` random Gaussian bumps (random
    centres in [0.15, 0.85]^2, widths in [0.08, 0.25]), noiseless. ``spearman``: rank
    correlation of each metric (tr W_O, log det, tr inverse, lambda_min of G + lam I) with the
    error over every set, k and topology pooled: which metric predicts the error across *sets*.
    Writes ``placement_vs_k_n{n}.{png,csv,json}``.
    """

    side = _square_side(n)
    ks = [int(k) for k in ks]
    gen = torch.Generator().manual_seed(7)
    crit_keys = ("trace", "dopt", "aopt", "eopt")
    rows, per = [], {}
    with _one_thread():
        for net in (chain(n), grid(side)):
            c = 0.15 + 0.7 * torch.rand(n_fields, 2, generator=gen, dtype=torch.float64)
            w = 0.08 + 0.17 * torch.rand(n_fields, generator=gen, dtype=torch.float64)
            X = torch.cat([gaussian_field(net.positions)[None],
                           torch.exp(-((net.positions[None] - c[:, None]) ** 2).sum(-1) / (2 * w[:, None] ** 2))])
            per[net.kind] = {}
            for k in ks:
                sets = _placed_sets(net, k, T, rate, lam, ["dopt", "aopt"], seeds)
                for name, acc in sets.items():
                    err = float(_dense_errors(net, acc, X, T, rate, lam).mean())
                    vals = {ck: float(placement_criterion(net, acc, ck, T, rate, lam)) for ck in crit_keys}
                    rows.append([net.kind, k, name, err] + [vals[ck] for ck in crit_keys])
                    group = "random" if name.startswith("random") else name
                    per[net.kind].setdefault(group, {}).setdefault(k, []).append({"error": err, **vals})
    spearman = {}
    err_all = [r[3] for r in rows]
    for j, ck in enumerate(crit_keys):
        x = [r[4 + j] for r in rows]
        rho = _spearman(x, err_all)
        spearman[ck] = -rho if ck == "aopt" else rho  # aopt is minimised: flip so negative = predictive
    curves = {t: {g: {"k": ks, **{key: [float(np.mean([d[key] for d in per[t][g][k]])) for k in ks]
                                  for key in ("error",) + crit_keys}}
                  for g in per[t]} for t in per}
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    for row, t in enumerate(("chain", "grid")):
        for g, cur in curves[t].items():
            axes[row, 0].plot(ks, cur["error"], "o-", color=_SET_COLORS[g], label=g, ms=4)
            axes[row, 1].plot(ks, cur["dopt"], "o-", color=_SET_COLORS[g], label=g, ms=4)
        axes[row, 0].set_yscale("log")
        axes[row, 0].set_ylabel(f"{t}: mean relative error")
        axes[row, 1].set_ylabel(f"{t}: log det(G + lam I)")
        for ax in axes[row]:
            ax.set_xlabel("k (robots read)")
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    sp = ", ".join(f"{key} {v:+.2f}" for key, v in spearman.items())
    fig.suptitle(f"N = {n}, T = {T:g} s, {rate:g} Hz, lam = {lam:g}, noiseless, {n_fields + 1} fields. "
                 f"Spearman with the error over all sets (negative = predictive; aopt sign flipped): {sp}",
                 fontsize=9)
    result = {"n": n, "ks": ks, "T": float(T), "rate": float(rate), "lam": float(lam), "seeds": seeds,
              "n_fields": n_fields, "curves": curves, "spearman": spearman}
    header = ["topology", "k", "set", "mean_error"] + list(crit_keys)
    return _finish(result, Path(outdir), f"placement_vs_k_n{n}", fig, header, rows)


__all__ += ["placement_figure", "placement_vs_k_figure"]
