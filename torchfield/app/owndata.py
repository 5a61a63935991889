"""``python -m torchfield data=PATH``: the main job on a swarm's own log (SPEC §13).

The log (a folder of CSV files or a CF timeSeries ``.nc`` file, :func:`torchfield.read_swarm`)
gives the network (or schedule), the read robots and their samples; nothing is simulated and
there is no ground truth. lam is chosen by GCV unless ``lam`` is set on the command line (a
number or a rule), sigma by the evidence unless ``noise.sigma > 0`` is given, and the prior is
the read robots' consensus unless ``prior`` is set (a measured field is rarely near 0); ``data_read``
keeps that many of the log's read robots (``data_pick``: the first ones or a seeded random
set), so a sweep over lam rules or sensor subsets is an ordinary Hydra sweep, with ``resume``
and ``torchfield-collect``.

Files (``outdir``): ``metrics.json`` (no truth: the residual over the received samples, lam,
sigma, the posterior std's summary, the received fraction, the units), ``estimate.nc`` (the
estimate and its std with the log's units and coordinates, CF-1.8), ``result.npz`` and the map
``map.png`` (:func:`torchfield.plots.plot_estimate_map`).

A log whose samples carry a ``window`` column holds a field that changes (SPEC §12): the job
tracks it (:func:`torchfield.track`, each window its own observer) with the ``tracking`` group's
``q`` and ``F`` (``evidence`` by default), sigma by the evidence unless ``noise.sigma > 0``, the
prior mean the read robots' consensus in the first window and the prior std
``tracking.prior_std`` if given, else the spread of the first window's samples. Files:
``metrics.json`` (per window: the residual, the received samples, the smoothed std's summary),
``track.nc`` (smoothed and filtered means and stds per window, CF-1.8), ``result.npz`` and
``map.png`` (the last window's smoothed estimate and std).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import torch

import torchfield as tf
from torchfield import plots
from torchfield.io import write_json, write_npz

from .build import resolve_device
from .datalog import read_log
from .jobs import HASHED, JobIdentity

__all__ = ["owndata_job"]

log = logging.getLogger("torchfield.app")

def _given(ident: JobIdentity | None, key: str) -> bool:
    """Whether the command line set ``key`` (the app's defaults suit simulated fields at 0)."""
    over = ident.overrides if ident else []
    return any(o.split("=", 1)[0].lstrip("+~") == key for o in over)


def _map(metrics: dict, outdir: Path, t_start: float, swarm: tf.SwarmLog, value, std, accessible,
         title: str) -> None:
    """``map.png`` of an estimate and its std on the swarm's area, noted in ``metrics.json``
    (a figure never fails a job: its error is recorded instead)."""
    try:
        plots.plot_estimate_map(swarm.positions, value, outdir / "map.png", std=std,
                                accessible=accessible, quantity=swarm.quantity,
                                units=swarm.units, title=title)
        metrics["figure"] = "map.png"
        metrics["files"] = [*metrics["files"], "map.png"]
    except Exception as e:  # noqa: BLE001 -- a figure never fails a job
        metrics["plot_error"] = f"{type(e).__name__}: {e}"
        log.warning("map.png not written: %s", metrics["plot_error"])
    metrics["wall_seconds"] = time.perf_counter() - t_start
    write_json(outdir / "metrics.json", metrics)


def _observer(conf, swarm: tf.SwarmLog) -> tf.Observer:
    """The log's observer with the job's propagator, dtype and device."""
    opts = {} if conf.propagator.tol is None else {"tol": conf.propagator.tol}
    return swarm.observer(propagator=conf.propagator.name.name, dtype=conf.torch_dtype,
                          device=resolve_device(conf.device), **opts)


def _residual_rms(obs: tf.Observer, x, y) -> float:
    """The RMS of the residual over the received samples (no truth to compare with)."""
    pred = obs.observe(x).detach().cpu().double().numpy()
    yn = y.detach().cpu().double().numpy()
    got = ~np.isnan(yn)
    return float(np.sqrt(np.mean((pred[got] - yn[got]) ** 2)))


def _subset(swarm: tf.SwarmLog, conf) -> tf.SwarmLog:
    if conf.data_read is None:
        return swarm
    if conf.data_read > swarm.k:
        raise ValueError(f"data_read={conf.data_read}: the log reads only {swarm.k} robots")
    acc = swarm.accessible
    if conf.data_pick == "random":
        rng = np.random.default_rng(conf.seed)
        pick = np.sort(rng.choice(acc, conf.data_read, replace=False))
    else:
        pick = acc[:conf.data_read]
    return swarm.select(pick)


def owndata_job(conf, outdir, ident: JobIdentity | None = None, lam_given: bool | None = None) -> dict:
    """The job of the module docstring; returns metrics.json's content."""
    outdir = Path(outdir)
    t_start = time.perf_counter()
    swarm = _subset(read_log(conf.data), conf)
    if len(swarm.windows) > 1:
        return _tracking(conf, swarm, outdir, ident, t_start)
    obs = _observer(conf, swarm)
    y = swarm.y.to(dtype=obs.dtype, device=obs.device)
    model, rate = swarm.model()
    lam_given = _given(ident, "lam") if lam_given is None else lam_given
    lam = conf.lam if lam_given else "gcv"
    # a measured field is rarely near 0: the prior is the read robots' consensus unless given
    prior = conf.prior.name if _given(ident, "prior") else "consensus"
    sigma = conf.noise.sigma if conf.noise.sigma > 0 else None
    units = swarm.units
    grid = (f"on a {rate:g} Hz grid ({100 * swarm.received_fraction():.1f} % of it received)"
            if model == "grid" else "at each robot's own times")
    log.info("%s: %s in %s, positions in %s, N=%d robots, %d links, k=%d read, %d samples %s; "
             "lam %s, sigma %s, prior %s", swarm.source, swarm.quantity, units or "no units",
             swarm.position_units, swarm.n, len(swarm.links), swarm.k, len(swarm.sample_time), grid,
             lam, "by the evidence" if sigma is None else f"{sigma:g} {units}", prior)
    rec = tf.reconstruct(obs, y, lam=lam, prior=prior,
                         **({"sigma": sigma} if sigma is not None and isinstance(lam, str) else {}))
    lam_used = float(rec.lam)
    post = tf.posterior(obs, y, lam=lam_used, sigma=sigma, prior=prior)
    sigma_used = float(post.sigma.reshape(-1)[0])
    std = post.std.detach().cpu().double().numpy().reshape(-1)
    x_hat = rec.x0.detach().cpu().double().numpy()
    yn = y.detach().cpu().double().numpy()
    resid = _residual_rms(obs, rec.x0, y)
    files = []
    write_npz(outdir / "result.npz", x_hat=x_hat, std=std, positions=swarm.positions.numpy(),
              accessible=swarm.accessible, y_obs=yn, lam=np.float64(lam_used),
              sigma=np.float64(sigma_used), run_id=np.array(ident.run_id if ident else ""))
    files.append("result.npz")
    _netcdf(outdir, "estimate.nc", files, lambda path: swarm.write_estimate(
        path, rec, post, attrs=ident.record() if ident else None))
    metrics = _metrics(
        ident, conf, swarm, "reconstruct", files,
        k=swarm.k, ratio=swarm.k / swarm.n, quantity=swarm.quantity,
        units=units, position_units=swarm.position_units, sample_model=model,
        rate=rate, M=obs.M, T=float(obs.T), samples=len(swarm.sample_time),
        received_fraction=swarm.received_fraction(), lam=conf.lam if lam_given else None,
        lam_rule=lam if isinstance(lam, str) else None, lam_used=lam_used,
        sigma=sigma_used, sigma_rule="given" if sigma is not None else "evidence",
        prior=prior, residual_rms=resid,
        posterior_std_mean=float(std.mean()), posterior_std_min=float(std.min()),
        posterior_std_max=float(std.max()),
        posterior_std_read_mean=float(std[swarm.accessible].mean()),
        route=getattr(rec, "route", None), propagator=obs.propagator_name,
        seconds=rec.seconds, wall_seconds=time.perf_counter() - t_start,
        device=str(obs.device), dtype=conf.dtype.name)
    write_json(outdir / "metrics.json", metrics)
    if conf.plot:
        _map(metrics, outdir, t_start, swarm, x_hat, std, swarm.accessible,
             f"{swarm.quantity}: estimate at t = 0, lam = {lam_used:.3g} s, sigma = "
             f"{sigma_used:.3g} {units}")
    log.info("residual %.3g %s (RMS over received samples), lam = %.3g s, sigma = %.3g %s, "
             "posterior std %.3g..%.3g %s (mean %.3g) -> %s", resid, units, lam_used, sigma_used, units,
             metrics["posterior_std_min"], metrics["posterior_std_max"], units,
             metrics["posterior_std_mean"], outdir)
    return metrics



def _tracking(conf, swarm: tf.SwarmLog, outdir: Path, ident: JobIdentity | None, t_start: float) -> dict:
    """A log of several windows: track the field window by window (module docstring)."""
    labels = list(swarm.windows)
    parts = [swarm.window(j) for j in labels]
    observers = [_observer(conf, w) for w in parts]
    ys = [w.y.to(dtype=o.dtype, device=o.device) for w, o in zip(parts, observers)]
    first = np.concatenate([np.asarray(v)[-1:] for v in parts[0].values])  # each robot's last
    p = torch.full((swarm.n,), float(first.mean()), dtype=torch.float64)
    t = conf.tracking
    values0 = np.concatenate([np.asarray(v) for v in parts[0].values])
    tau = float(t.prior_std) if _given(ident, "tracking.prior_std") else float(values0.std() or 1.0)
    sigma = conf.noise.sigma if conf.noise.sigma > 0 else "evidence"
    units = swarm.units
    log.info("%s: %s in %s, N=%d robots, %d windows %s, k=%s read; tracking with q %s, F %s, "
             "sigma %s, prior mean %.4g %s (first window's consensus), prior std %.3g %s",
             swarm.source, swarm.quantity, units or "no units", swarm.n, len(labels), labels[:5],
             sorted({o.k for o in observers}), t.q, t.F,
             "by the evidence" if sigma == "evidence" else f"{sigma:g} {units}", float(p[0]), units,
             tau, units)
    t1 = time.perf_counter()
    tr = tf.track(observers, ys, q=t.q, sigma=sigma, prior=p.to(observers[0].dtype), F=t.F,
                  prior_std=tau)
    seconds = time.perf_counter() - t1
    mean = tr.mean.detach().cpu().double()
    std = tr.std.detach().cpu().double()
    rows = []
    for j, (o, y) in enumerate(zip(observers, ys)):
        rows.append({"window": labels[j], "k": o.k, "received": int((~torch.isnan(y)).sum()),
                     "residual_rms": _residual_rms(o, mean[j].to(o.dtype), y),
                     "std_mean": float(std[j].mean()), "std_max": float(std[j].max())})
    files = []
    write_npz(outdir / "result.npz", mean=mean.numpy(), std=std.numpy(),
              filtered_mean=tr.filtered_mean.detach().cpu().double().numpy(),
              filtered_std=tr.filtered_std.detach().cpu().double().numpy(),
              positions=swarm.positions.numpy(), windows=np.asarray(labels),
              run_id=np.array(ident.run_id if ident else ""))
    files.append("result.npz")
    _netcdf(outdir, "track.nc", files, lambda path: tf.write_track_netcdf(
        path, tr, swarm.network, units=units, position_units="m",
        attrs={**(ident.record() if ident else {}), "data": str(conf.data), "quantity": swarm.quantity}))
    metrics = _metrics(
        ident, conf, swarm, "tracking", files,
        windows=len(labels), quantity=swarm.quantity, units=units,
        position_units=swarm.position_units, samples=len(swarm.sample_time),
        q=t.q, F=t.F, sigma_rule="given" if sigma != "evidence" else "evidence",
        q_used=float(tr.q), sigma_used=float(tr.sigma), a_used=tr.a,
        prior_mean=float(p[0]), prior_std=tau, route=tr.route,
        route_reason=tr.route_reason, log_likelihood=tr.log_likelihood,
        residual_rms=float(np.sqrt(np.mean([r["residual_rms"] ** 2 for r in rows]))),
        posterior_std_mean=float(std.mean()), per_window=rows, seconds=seconds,
        wall_seconds=time.perf_counter() - t_start)
    write_json(outdir / "metrics.json", metrics)
    if conf.plot:
        _map(metrics, outdir, t_start, swarm, mean[-1].numpy(), std[-1].numpy(), parts[-1].accessible,
             f"{swarm.quantity}: window {labels[-1]}, smoothed (q = {tr.q:.3g}, sigma = "
             f"{tr.sigma:.3g} {units})")
    log.info("tracked %d windows: route %s, q = %.3g, sigma = %.3g %s; residual %.3g %s (RMS over "
             "received samples), smoothed std mean %.3g %s -> %s", len(labels), tr.route, tr.q,
             tr.sigma, units, metrics["residual_rms"], units, metrics["posterior_std_mean"],
             units, outdir)
    return metrics


def _netcdf(outdir, name: str, files: list, write) -> None:
    """``write(outdir / name)`` where the NetCDF extra is installed (listed in ``files``); a
    warning in the log where it is not."""
    try:
        write(outdir / name)
        files.append(name)
    except ImportError as e:
        log.warning("%s not written: %s", name, e)


def _metrics(ident, conf, swarm, mode: str, files: list, **fields) -> dict:
    """metrics.json of a job on a swarm log: the run's identity and the log, ``fields``, then
    the versions, the files written and the figure's slots (filled by the map)."""
    return {
        "status": "finished", **(ident.record() if ident else {}), "mode": mode,
        "network": "data", "network_name": swarm.network.name, "data": str(conf.data),
        "N": swarm.n, **fields, "torch": torch.__version__, "torchfield": tf.__version__,
        "seed": conf.seed, "files": files, HASHED[0]: HASHED[1], "plot": bool(conf.plot),
        "figure": None, "plot_error": None,
    }
