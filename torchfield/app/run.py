"""One job of the app: a reconstruction, or the observability figures, written to a folder.

Files of a reconstruction job (``outdir``):

- ``result.npz``: x_true, x_hat, x_exact (when computed), positions, accessible, t, y_obs,
  edges, weights, and the scalars T, rate, lam, sigma -- enough to rebuild the network and
  the observer and recompute every number in metrics.json;
- ``field.png``: actual, estimated and |error| contour plots (the paper's figure);
- ``metrics.json``: written last, so its presence means the job finished.

A job that fails writes ``error.json`` (type, message, traceback) instead, which is how
``torchfield-collect`` tells a failed job from one still running or killed.
"""

from __future__ import annotations

import logging
import time
import traceback
from pathlib import Path

import numpy as np
import torch

import torchfield as tf
from torchfield.io import write_json, write_npz

from .build import build_accessible, build_field, build_network, build_observer, optional_module
from .config import AppConfig, Figure, Method, Mode

__all__ = ["error_metrics", "observability_job", "reconstruction_job", "run_job"]

log = logging.getLogger("torchfield.app")


def error_metrics(x_true: np.ndarray, x_hat: np.ndarray, x_exact: np.ndarray | None = None) -> dict:
    """rel_error, rmse, max_abs_error vs the truth; dist_to_exact = ||x_hat - x*|| / ||x*||.

    rel_anomaly_error = ||x_hat - x|| / ||x - mean(x)||: the error against the field's
    variation, the informative number for a field far from 0 (salinity ~36 psu makes
    rel_error tiny whatever the estimate's shape)."""
    e = x_hat - x_true
    anomaly = np.linalg.norm(x_true - x_true.mean())
    out = {
        "rel_error": float(np.linalg.norm(e) / np.linalg.norm(x_true)),
        "rel_anomaly_error": float(np.linalg.norm(e) / anomaly) if anomaly > 0 else None,
        "rmse": float(np.sqrt(np.mean(e**2))),
        "max_abs_error": float(np.max(np.abs(e))),
        "dist_to_exact": None,
    }
    if x_exact is not None:
        out["dist_to_exact"] = float(np.linalg.norm(x_hat - x_exact) / np.linalg.norm(x_exact))
    return out


def _set_threads(n: int):
    if n > 0 and torch.get_num_threads() != n:
        torch.set_num_threads(n)


def reconstruction_job(conf: AppConfig, outdir) -> dict:
    outdir = Path(outdir)
    t_start = time.perf_counter()
    net = build_network(conf.network)
    acc = build_accessible(conf.sensors, net)
    truth = build_field(conf.field, net)
    obs = build_observer(conf, net, acc)
    log.info("%s, k=%d accessible (%s), %s field, T=%g s at %g Hz (M=%d), propagator %s",
             net.name, obs.k, conf.sensors.kind.name, conf.field.kind.name, conf.T, conf.rate, obs.M,
             obs.propagator_name)

    x_true = truth.values.to(dtype=obs.dtype, device=obs.device)
    gen = torch.Generator(device="cpu").manual_seed(conf.seed)
    y = obs.observe(x_true, noise=conf.noise.sigma, generator=gen)
    method = conf.solver.method
    rec = tf.reconstruct(obs, y, lam=conf.lam, method=method.name, prior=conf.prior.name,
                         **conf.solver.options())

    x_exact = None
    if method is Method.direct:
        x_exact = rec.x0
    elif net.n <= conf.exact_max_n:
        # The exact minimiser of the same J: how far the optimiser is from where it should end.
        x_exact = tf.reconstruct(obs, y, lam=conf.lam, method="direct", prior=conf.prior.name).x0
    np_ = lambda t: t.detach().cpu().double().numpy()
    x_true_np, x_hat_np = np_(x_true), np_(rec.x0)
    x_exact_np = None if x_exact is None else np_(x_exact)

    arrays = {"x_true": x_true_np, "x_hat": x_hat_np, "positions": np_(net.positions),
                  "accessible": obs.accessible.numpy(), "t": np_(obs.t), "y_obs": np_(y),
                  "edges": net.edges.numpy(), "weights": np_(net.weights),
                  "T": np.float64(conf.T), "rate": np.float64(conf.rate), "lam": np.float64(conf.lam),
                  "sigma": np.float64(conf.noise.sigma)}
    if x_exact_np is not None:
        arrays["x_exact"] = x_exact_np
    write_npz(outdir / "result.npz", **arrays)

    if conf.plot:
        from torchfield.plots import plot_field_comparison

        em = error_metrics(x_true_np, x_hat_np)
        title = (f"{net.name}, k = {obs.k}, T = {conf.T:g} s at {conf.rate:g} Hz, {method.name}: "
                 f"relative error {100 * em['rel_error']:.2f} %")
        if truth.units and em["rel_anomaly_error"] is not None:
            title += f" ({100 * em['rel_anomaly_error']:.1f} % of the anomaly)"
        plot_field_comparison(net.positions, x_true_np, x_hat_np, outdir / "field.png",
                              extent=truth.extent, units=truth.units, title=title,
                              accessible=obs.accessible)

    metrics = {
        "status": "finished",
        "mode": "reconstruct",
        "network": conf.network.kind.name,
        "network_name": net.name,
        "N": net.n,
        "k": obs.k,
        "ratio": obs.k / net.n,
        "sensors": conf.sensors.kind.name,
        "field": conf.field.kind.name,
        "T": conf.T,
        "rate": conf.rate,
        "M": obs.M,
        "lam": conf.lam,
        "prior": conf.prior.name,
        "noise": conf.noise.sigma,
        "method": method.name,
        "propagator": obs.propagator_name,
        **error_metrics(x_true_np, x_hat_np, x_exact_np),
        "iterations": int(rec.iterations),
        "converged": bool(rec.converged),
        "grad_norm": float(rec.grad_norm),
        "objective": float(rec.objective),
        "seconds": rec.seconds,
        "wall_seconds": time.perf_counter() - t_start,
        "device": str(obs.device),
        "dtype": conf.dtype.name,
        "torch": torch.__version__,
        "torchfield": tf.__version__,
        "seed": conf.seed,
        "units": truth.units,
    }
    if truth.meta:
        metrics["field_meta"] = truth.meta
    write_json(outdir / "metrics.json", metrics)  # last: its presence marks a finished job
    dist = metrics["dist_to_exact"]
    log.info("rel_error %.3f %%, rmse %.3g, max |error| %.3g, dist_to_exact %s; %s: %d iterations "
             "in %.2f s -> %s", 100 * metrics["rel_error"], metrics["rmse"], metrics["max_abs_error"],
             "n/a" if dist is None else f"{dist:.2e}", method.name, metrics["iterations"],
             metrics["seconds"], outdir)
    return metrics


def observability_job(conf: AppConfig, outdir) -> dict:
    """The observability figures (trace bounds, Laplacian energy, metrics vs error) into ``outdir``."""
    analysis = optional_module("analysis", "mode=observability")
    o = conf.observability
    t_start = time.perf_counter()
    results = {}
    for fig in o.figures:
        t0 = time.perf_counter()
        if fig is Figure.trace_bounds:
            results[fig.name] = analysis.trace_bounds_figure(outdir, n=o.n, ratios=o.ratios, T=conf.T)
        elif fig is Figure.energy:
            results[fig.name] = analysis.energy_figure(outdir, sizes=o.sizes)
        else:
            results[fig.name] = analysis.metrics_vs_error_figure(outdir, n=o.n, ratios=o.ratios, T=conf.T,
                                                                 rate=conf.rate, lam=conf.lam)
        log.info("%s figure (n=%d) in %.1f s", fig.name, o.n, time.perf_counter() - t0)
    metrics = {"status": "finished", "mode": "observability", "n": o.n, "T": conf.T, "rate": conf.rate,
               "lam": conf.lam, "figures": results, "wall_seconds": time.perf_counter() - t_start,
               "torch": torch.__version__, "torchfield": tf.__version__, "seed": conf.seed}
    write_json(Path(outdir) / "metrics.json", metrics)
    return metrics


def run_job(conf: AppConfig, outdir) -> dict:
    """Run the job ``conf.mode`` asks for; on failure write ``error.json`` and re-raise."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    for stale in ("metrics.json", "error.json"):  # a rerun into the same folder starts clean
        (outdir / stale).unlink(missing_ok=True)
    _set_threads(conf.threads)
    try:
        if conf.mode is Mode.observability:
            return observability_job(conf, outdir)
        return reconstruction_job(conf, outdir)
    except Exception as e:
        write_failure(outdir, e)
        raise


def write_failure(outdir, e: BaseException):
    write_json(Path(outdir) / "error.json", {
        "status": "failed", "type": type(e).__name__, "message": str(e),
        "traceback": traceback.format_exception(type(e), e, e.__traceback__)})
