"""``mode=tracking``: J windows of a field that changes, tracked and compared (SPEC §12).

    python -m torchfield experiment=tracking
    python -m torchfield experiment=tracking_salinity
    python -m torchfield -m experiment=tracking tracking.drift=0.01,0.02,0.05 tracking.q=evidence,1e-3

The field: a Gaussian bump whose centre drifts ``tracking.drift`` per window (bouncing inside
the unit square) and whose width breathes by ``tracking.breathe`` over ``tracking.period``
windows; or a salinity box whose pattern is moved east by ``tracking.drift`` per window, a
**synthetic drift** (the climatology itself does not move; the files and logs say so). Each
window the robots re-sample the field and the accessible robots are read for ``T`` s with the
noise ``noise.sigma`` (and the lost samples of ``loss``, drawn anew per window).

Per window, three estimates: the window's own posterior (``noise="iid"``, lam
``tracking.per_window_lam``), the filter and the smoother of :func:`torchfield.track`; their
RMSE, mean std and 95 % coverage go to ``metrics.json`` (``windows``: one row per window;
summaries at the top), the track to ``track.nc`` (CF-1.8, dimension ``window``), and the
errors against the window to ``tracking.png``.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from pathlib import Path

import numpy as np
import torch

import torchfield as tf
from torchfield.io import write_json

from .build import build_accessible, build_network, build_observer, optional_module
from .config import AppConfig, ConfigError
from .jobs import HASHED, JobIdentity

__all__ = ["drifting_fields", "tracking_job", "tracking_metrics"]

log = logging.getLogger("torchfield.app")
_Z95 = 1.959963984540054
SYNTHETIC = ("synthetic drift: the box's climatological pattern moved east by tracking.drift "
             "(unit-square units) per window; the data do not move, this is a test of tracking")


def _bounce(x: float) -> float:
    """x reflected into [0.1, 0.9] (a triangle wave): the bump stays on the square."""
    lo, hi = 0.1, 0.9
    span = hi - lo
    r = (x - lo) % (2 * span)
    return lo + (r if r <= span else 2 * span - r)


def drifting_fields(conf: AppConfig, net: tf.Network):
    """``(fields (J, N) float64, units, extent, meta)`` of the changing field (module docstring)."""
    t = conf.tracking
    J, pos = t.windows, net.positions.double()
    f = conf.field
    if f.kind.name == "gaussian":
        out = []
        for j in range(J):
            c = (_bounce(f.center[0] + t.drift * j), f.center[1])
            w = f.width * (1.0 + t.breathe * math.sin(2 * math.pi * j / t.period))
            out.append(tf.gaussian_field(pos, center=c, width=w, amplitude=f.amplitude).double())
        meta = {"field_change": f"Gaussian bump, centre drifts {t.drift:g} per window, width "
                                f"breathes by {t.breathe:g} over {t.period:g} windows"}
        return torch.stack(out), "", None, meta
    ocean = optional_module("ocean", "field=salinity")
    if f.path:
        gf = ocean.open_netcdf(f.path, variable=f.variable, depth=f.depth)
    else:
        gf = ocean.salinity(box=f.box, depth=f.depth)
    out = []
    for j in range(J):
        shifted = pos.clone()
        shifted[:, 0] = (pos[:, 0] - t.drift * j).clamp(0.0, 1.0)  # the pattern moves east
        out.append(torch.as_tensor(gf.at(shifted, land="nearest"), dtype=torch.float64))
    lon, lat = [float(v) for v in gf.lon], [float(v) for v in gf.lat]
    meta = {**dict(getattr(gf, "meta", {}) or {}), "synthetic_drift": SYNTHETIC}
    return torch.stack(out), str(getattr(gf, "units", "") or ""), (lon[0], lon[-1], lat[0], lat[-1]), meta


def _stats(est, std, truth):
    err = est - truth
    return {"rmse": float(np.sqrt((err ** 2).mean())),
            "rel_error": float(np.linalg.norm(err) / max(np.linalg.norm(truth), 1e-300)),
            "std_mean": float(std.mean()),
            "coverage_95": float((np.abs(err) <= _Z95 * std).mean())}


def tracking_metrics(truth, per_mean, per_std, tr) -> tuple[list[dict], dict]:
    """Per-window rows and summaries of the three estimates (numpy (J, N) each)."""
    f_m, f_s = tr.filtered_mean.double().numpy(), tr.filtered_std.double().numpy()
    s_m, s_s = tr.mean.double().numpy(), tr.std.double().numpy()
    rows = []
    for j in range(truth.shape[0]):
        row = {"window": j}
        for name, m, s in (("per_window", per_mean, per_std), ("filter", f_m, f_s), ("smoother", s_m, s_s)):
            row.update({f"{name}_{k}": v for k, v in _stats(m[j], s[j], truth[j]).items()})
        rows.append(row)
    summary = {}
    for name, m, s in (("per_window", per_mean, per_std), ("filter", f_m, f_s), ("smoother", s_m, s_s)):
        summary.update({f"{name}_{k}": v for k, v in _stats(m, s, truth).items()})
    change = np.sqrt(((truth[1:] - truth[:-1]) ** 2).mean()) if truth.shape[0] > 1 else 0.0
    summary["change_per_window_rms"] = float(change)
    # the paper's sentence: how fast the field changes next to what one window resolves
    summary["change_ratio"] = float(change / max(summary["per_window_rmse"], 1e-300))
    summary["filter_gain"] = summary["per_window_rmse"] / max(summary["filter_rmse"], 1e-300)
    summary["smoother_gain"] = summary["per_window_rmse"] / max(summary["smoother_rmse"], 1e-300)
    return rows, summary


def _figure(rows, outdir: Path, units: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    j = [r["window"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4), constrained_layout=True)
    for name, label in (("per_window", "each window alone"), ("filter", "filter"), ("smoother", "smoother")):
        ax[0].plot(j, [r[f"{name}_rmse"] for r in rows], marker=".", label=label)
        ax[1].plot(j, [r[f"{name}_coverage_95"] for r in rows], marker=".", label=label)
    ax[0].set(xlabel="window j", ylabel=f"RMSE{f' ({units})' if units else ''}", yscale="log",
              title="error against window")
    ax[1].axhline(0.95, color="k", lw=0.8, ls="--")
    ax[1].set(xlabel="window j", ylabel="95 % interval coverage", ylim=(0, 1.02), title="coverage")
    ax[0].legend()
    fig.savefig(outdir / "tracking.png", dpi=110)
    plt.close(fig)
    return "tracking.png"


def tracking_job(conf: AppConfig, outdir, ident: JobIdentity | None = None) -> dict:
    """Run one tracking job (module docstring); returns the metrics written to metrics.json."""
    outdir = Path(outdir)
    t0 = time.perf_counter()
    t = conf.tracking
    sigma = conf.noise.sigma
    if not sigma > 0:
        raise ConfigError("mode=tracking needs measurement noise: set noise.sigma > 0 (e.g. noise=gaussian)")
    if conf.motion.kind.name != "none":
        raise ConfigError("mode=tracking runs one fixed network; motion must be none")
    net = build_network(conf.network)
    acc = build_accessible(conf.sensors, net, T=conf.T, rate=conf.rate, lam=1e-3)
    obs = build_observer(conf, net, acc)
    truth, units, extent, meta = drifting_fields(conf, net)
    if "synthetic_drift" in meta:
        log.info("%s", SYNTHETIC)
    J = t.windows
    gen = torch.Generator(device="cpu").manual_seed(conf.seed)
    ys = []
    for j in range(J):
        y = obs.observe(truth[j].to(obs.dtype), noise=sigma, generator=gen)
        if conf.loss > 0:
            from torchfield.sampling import lossy_channel

            mask = lossy_channel(obs.M, obs.k, conf.loss, conf.loss_burst, seed=[conf.seed, 1, j])
            y = y.masked_fill(~mask, float("nan"))
        ys.append(y)
    Y = torch.stack(ys)
    # the prior mean: zero, or the accessible robots' mean at t = T of the first window
    if conf.prior.name == "consensus":
        last = Y[0, -1]
        p = torch.full((net.n,), float(last[~torch.isnan(last)].mean()), dtype=torch.float64)
    else:
        p = torch.zeros(net.n, dtype=torch.float64)
    # each window alone: its own posterior, lam by the rule
    per_m, per_s = [], []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for j in range(J):
            post = tf.posterior(obs, Y[j], lam=t.per_window_lam, sigma=sigma, noise="iid",
                                prior=conf.prior.name)
            per_m.append(post.mean.double().numpy())
            per_s.append(np.broadcast_to(post.std.double().numpy(), (net.n,)))
    for w in caught[:3]:
        log.info("per-window posterior: %s", w.message)
    sig = sigma if t.sigma == "given" else t.sigma
    prior_kw = ({"prior_cov": tf.prior_covariance(net, length=t.length, std=t.prior_std)} if t.prior_cov
                else {"prior_std": t.prior_std})
    t1 = time.perf_counter()
    tr = tf.track(obs, Y, q=t.q, sigma=sig, prior=p, F=t.F, **prior_kw)
    track_seconds = time.perf_counter() - t1
    truth_np = truth.numpy()
    rows, summary = tracking_metrics(truth_np, np.stack(per_m), np.stack(per_s), tr)
    log.info("tracking %d windows on %s (k=%d): route %s; q=%.3g sigma=%.3g a=%s; RMSE per window %.3g, "
             "filter %.3g, smoother %.3g (change per window / per-window error = %.2f)", J, net.name,
             obs.k, tr.route, tr.q, tr.sigma, tr.a, summary["per_window_rmse"], summary["filter_rmse"],
             summary["smoother_rmse"], summary["change_ratio"])
    files = []
    try:
        field_obj = type("TrackTruth", (), {"values": truth, "units": units, "extent": extent,
                                            "meta": meta})()
        record = ident.record() if ident else {}
        tf.write_track_netcdf(outdir / "track.nc", tr, obs, field=field_obj,
                              times=conf.T * torch.arange(J, dtype=torch.float64),
                              attrs={**record, **({"synthetic_drift": SYNTHETIC}
                                                  if "synthetic_drift" in meta else {})})
        files.append("track.nc")
    except ImportError as e:
        log.warning("track.nc not written: %s", e)
    metrics = {
        "status": "finished", **(ident.record() if ident else {}), "mode": "tracking",
        "network": conf.network.kind.name, "network_name": net.name, "N": net.n, "k": obs.k,
        "ratio": obs.k / net.n, "field": conf.field.kind.name, "T": conf.T, "rate": conf.rate,
        "M": obs.M, "noise": sigma, "loss": conf.loss, "windows": J, "drift": t.drift,
        "breathe": t.breathe, "q": t.q, "sigma_asked": t.sigma, "F": t.F, "prior_cov": t.prior_cov,
        "q_used": float(tr.q), "sigma_used": float(tr.sigma), "a_used": tr.a,
        "route": tr.route, "route_reason": tr.route_reason, "log_likelihood": tr.log_likelihood,
        "per_window_lam": t.per_window_lam, **summary, "units": units,
        # the smoother's numbers under the names torchfield-collect summarises
        "rel_error": summary["smoother_rel_error"], "rmse": summary["smoother_rmse"],
        "max_abs_error": float(np.abs(tr.mean.double().numpy() - truth_np).max()),
        "posterior_std_mean": summary["smoother_std_mean"],
        "posterior_coverage_95": summary["smoother_coverage_95"], "seconds": track_seconds,
        "track_seconds": track_seconds, "seed": conf.seed, "torchfield": tf.__version__,
        "per_window": rows, "files": files, HASHED[0]: HASHED[1], "plot": bool(conf.plot),
        "figure": None, "plot_error": None,
    }
    if meta:
        metrics["field_meta"] = meta
    write_json(outdir / "metrics.json", metrics)
    if conf.plot:
        try:
            metrics["figure"] = _figure(rows, outdir, units)
            metrics["files"] = [*files, metrics["figure"]]
        except Exception as e:  # noqa: BLE001 -- a figure never fails a job
            metrics["plot_error"] = f"{type(e).__name__}: {e}"
            log.warning("tracking.png not written: %s", metrics["plot_error"])
    metrics["wall_seconds"] = time.perf_counter() - t0
    write_json(outdir / "metrics.json", metrics)
    return metrics

