"""One job of the app: a reconstruction, or the observability figures, written to a folder.

Files of a reconstruction job (``outdir``):

- ``run.json``: written first: the job's identity (run id, overrides, config hash), its
  composed config, process id, host and start time; written again after the job's last
  file, with the SHA-256 of every file of the result (``sha256``: metrics.json, result.npz,
  estimate.nc, the figures), the end time and the job's threads (``torch_threads``, ``cores``,
  ``parallel_jobs``): a file altered later makes the job *damaged*
  (:func:`torchfield.app.jobs.folder_status`), and a resume runs it again;
- ``result.npz``: x_true, x_hat, x_exact (when computed), positions, accessible, t, y_obs,
  edges, weights, the scalars T, rate, lam, sigma and the run id -- enough to rebuild the
  network and the observer and recompute every number in metrics.json;
- ``estimate.nc`` (salinity fields): the true, estimated and posterior-std salinity on the
  robots' lat/lon as CF-1.8 NetCDF, with the run's identity as global attributes;
- ``metrics.json``: written once the numbers are known (before any figure), again once the
  figure is drawn; it carries the identity, lists the files of the run and says whether a
  figure was asked for (``plot``); the job is finished when everything it was asked to
  write is there (:func:`torchfield.app.jobs.folder_status`): a job stopped while drawing
  its figure is unfinished, and a resume runs it again;
- ``field.png``: actual, estimated and |error| contour plots (the paper's figure). A figure
  that fails is logged as a warning and recorded in metrics.json (``plot_error``); the job
  still counts as finished.

A job that fails, or is stopped by SIGTERM, writes ``error.json`` (identity, type, message,
traceback) instead, which is how ``torchfield-collect`` tells a failed job from one still
running or killed. Where even that cannot be written (a full disk), the failure is logged.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import socket
import time
import traceback
import warnings
from pathlib import Path

import numpy as np
import torch

import torchfield as tf
from torchfield.io import write_json, write_npz
from torchfield.memory import MemoryLimitError, check_memory
from torchfield.threads import threads_per_job, usable_cores

from .build import (
    build_accessible,
    build_field,
    build_mask,
    build_network,
    build_observer,
    build_schedule,
    check_job_memory,
    optional_module,
    reference_memory,
)
from .config import AppConfig, Figure, Method, Mode
from .jobs import (
    HASHED,
    JobIdentity,
    clean_stray_temporaries,
    folder_lock,
    move_aside,
    record_hashes,
)
from .owndata import owndata_job
from .tracking import tracking_job

__all__ = ["Interrupted", "config_container", "error_metrics", "job_threads", "observability_job",
           "reconstruction_job", "run_job", "start_job", "write_failure"]

log = logging.getLogger("torchfield.app")


class Interrupted(SystemExit):
    """The process was told to stop (SIGTERM): exit status ``code``, ``message`` for error.json."""

    def __init__(self, code: int, message: str):
        super().__init__(code)
        self.message = message

    def __str__(self) -> str:
        return self.message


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


# ------------------------------------------------------------------------------ threads
def parallel_jobs(launcher, cores: int) -> int:
    """How many jobs of the sweep share this machine's ``cores`` at once, from the Hydra
    launcher's config (a mapping; None: a single run): joblib's ``n_jobs`` (negative counts
    back from the cores as joblib does: -1 is all of them); 1 for the basic launcher, which
    runs one job after another, and for submitit, whose jobs each get their own
    ``cpus_per_task``."""
    if not launcher:
        return 1
    target = str(launcher.get("_target_", ""))
    if "joblib" in target.lower():
        n = launcher.get("n_jobs")
        if not isinstance(n, int) or isinstance(n, bool) or n == 0:
            return 1
        return n if n > 0 else max(1, cores + 1 + n)
    return 1


def job_threads(requested: int, launcher=None, cores: int | None = None, env=None) -> dict:
    """The intra-op threads of one job: ``{"torch_threads", "cores", "parallel_jobs"}``.

    ``requested`` > 0 is taken as given. 0 (the default, ``threads=0``) gives each job its
    share of the cores, ``max(1, cores // parallel_jobs)``, so a sweep of ``n_jobs`` parallel
    jobs never runs more threads than there are cores (not 2 jobs x 2 threads on 2 cores,
    which then wait on each other); submitit's ``cpus_per_task`` caps it, and so does an
    ``OMP_NUM_THREADS`` set in the environment (the user's choice, or joblib's own share)."""
    cores = usable_cores() if cores is None else max(1, int(cores))
    n_jobs = parallel_jobs(launcher, cores)
    if requested > 0:
        return {"torch_threads": int(requested), "cores": cores, "parallel_jobs": n_jobs}
    n = threads_per_job(n_jobs, cores)
    cpus = (launcher or {}).get("cpus_per_task")
    if isinstance(cpus, int) and not isinstance(cpus, bool) and cpus > 0:
        n = min(n, cpus)
    omp = (os.environ if env is None else env).get("OMP_NUM_THREADS", "")
    if omp.strip().isdigit() and int(omp) > 0:
        n = min(n, int(omp))
    return {"torch_threads": n, "cores": cores, "parallel_jobs": n_jobs}


def _hydra_launcher(outdir: Path):
    """The launcher config of the Hydra job writing ``outdir``, or None (a direct call, or a
    Hydra config left in this process by another job)."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from omegaconf import OmegaConf

        if not HydraConfig.initialized():
            return None
        hc = HydraConfig.get()
        if Path(str(hc.runtime.output_dir)).resolve() != Path(outdir).resolve():
            return None
        return OmegaConf.to_container(hc.launcher, resolve=True)
    except Exception:  # noqa: BLE001 -- no Hydra, or a config without a launcher: one job
        return None


@contextlib.contextmanager
def _threads(n: int):
    """Run with ``n`` torch intra-op threads (and as many BLAS threads where threadpoolctl is
    installed); the earlier counts are restored after."""
    old = torch.get_num_threads()
    limits = None
    with contextlib.suppress(ImportError):
        from threadpoolctl import threadpool_limits

        limits = threadpool_limits(limits=n)
    if old != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != old:
            torch.set_num_threads(old)
        if limits is not None:
            limits.restore_original_limits()


def _reference(conf: AppConfig, obs, y, n: int, rec, method: Method, lam: float):
    """``(x*, None)``, or ``(None, reason)`` where x* = argmin J is undefined, unaffordable or failed.

    x* is the yardstick of the optimiser (``dist_to_exact``), never a condition of the job:
    whatever happens here, the job's own result is written."""
    route = str(getattr(rec, "info", {}).get("route", ""))
    if method is Method.direct or route.startswith("direct"):
        return None, ("the solve was the direct solve of x* itself: its distance to x* is "
                      "bounded by error_bound")
    if not lam > 0:
        return None, "lam=0: x* = argmin J is not unique (G is singular for k < N)"
    if n > conf.exact_max_n:
        return None, f"N={n} > exact_max_n={conf.exact_max_n}"
    itemsize = torch.finfo(obs.dtype).bits // 8
    try:
        check_memory(reference_memory(n, itemsize), f"the direct solve behind dist_to_exact (N={n})")
    except MemoryLimitError as e:
        return None, str(e)
    try:
        return tf.reconstruct(obs, y, lam=lam, method="direct", prior=conf.prior.name).x0, None
    except Exception as e:  # noqa: BLE001 -- a failed yardstick is a warning, not a failed job
        log.warning("dist_to_exact not computed: the direct solve failed: %s: %s", type(e).__name__, e)
        return None, f"the direct solve failed: {type(e).__name__}: {e}"


def _plot(conf, net, obs, truth, method, x_true_np, x_hat_np, outdir: Path,
          std=None) -> tuple[str | None, str | None]:
    """Draw field.png; ``(file name, None)`` or ``(None, error)`` -- a figure never fails a job."""
    try:
        from torchfield.plots import plot_field_comparison

        em = error_metrics(x_true_np, x_hat_np)
        title = (f"{net.name}, k = {obs.k}, T = {conf.T:g} s at {conf.rate:g} Hz, {method.name}: "
                 f"relative error {100 * em['rel_error']:.2f} %")
        if truth.units and em["rel_anomaly_error"] is not None:
            title += f" ({100 * em['rel_anomaly_error']:.1f} % of the anomaly)"
        plot_field_comparison(net.positions, x_true_np, x_hat_np, outdir / "field.png",
                              extent=truth.extent, units=truth.units, title=title,
                              accessible=obs.accessible, std=std)
        return "field.png", None
    except Exception as e:  # noqa: BLE001
        log.warning("field.png not written: %s: %s", type(e).__name__, e)
        return None, f"{type(e).__name__}: {e}"


def _float(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _diagnostics(rec) -> dict:
    """The solver's own accuracy report, where the library gives one: the recomputed residual of
    the normal equations, a bound on ||x_hat - x*|| / ||x*||, and the route it took."""
    out = {}
    for name in ("residual", "error_bound"):
        v = getattr(rec, name, None)
        if v is not None:
            with contextlib.suppress(TypeError, ValueError, RuntimeError):
                out[name] = _float(v)
    info = getattr(rec, "info", None)
    if isinstance(info, dict) and info.get("route") is not None:
        out["route"] = str(info["route"])
    return out


def _float64(t) -> np.ndarray:
    """A tensor as a float64 numpy array on the CPU."""
    return t.detach().cpu().double().numpy()


def _posterior_std(conf: AppConfig, obs, y, lam_used: float, x_true_np: np.ndarray,
                   x_hat_np: np.ndarray) -> tuple[dict, np.ndarray | None, object]:
    """``(metrics, std (N,) or None, Posterior or None)`` of the estimate, where asked for or
    where there is noise; a posterior that cannot run without being asked for is a note."""
    post, std, p_out = {}, None, None
    if conf.posterior or conf.noise.sigma > 0:
        # SPEC §7: with noise, every robot's estimate gets its posterior std (and field.png a
        # fourth panel); beyond the matrix forms from the low-rank route, with its stated
        # relative error. Where even that cannot run this is skipped, with the reason.
        try:
            p_out = tf.posterior(obs, y, lam_used, conf.noise.sigma, prior=conf.prior.name)
            std, std_err = _float64(p_out.std), float(p_out.std_error.max())
        except (ValueError, MemoryError) as e:
            if conf.posterior:
                raise
            post = {"posterior_note": f"posterior std not computed: {e}"}
        if std is not None:
            std = std.reshape(-1)
            inside = np.abs(x_hat_np - x_true_np) <= 1.959963984540054 * std
            post = {"posterior_std_mean": float(std.mean()), "posterior_std_max": float(std.max()),
                    "posterior_std_error": std_err, "posterior_coverage_95": float(inside.mean())}
    return post, std, p_out


def _figures(conf: AppConfig, net, obs, truth, method: Method, x_true_np, x_hat_np, outdir: Path,
             std, schedule, tracks, metrics: dict) -> None:
    """Draw field.png (and tracks.png for moving robots) and record them in ``metrics``."""
    figure, plot_error = _plot(conf, net, obs, truth, method, x_true_np, x_hat_np, outdir, std)
    metrics.update(figure=figure, plot_error=plot_error)
    if figure:
        metrics["files"] = [*metrics["files"], figure]
    if schedule is not None:
        try:  # the robots' tracks and when their links switched
            tf.plot_tracks(tracks, outdir / "tracks.png", schedule=schedule, accessible=obs.accessible)
            metrics["files"] = [*metrics["files"], "tracks.png"]
        except Exception as e:  # noqa: BLE001 -- a figure never fails a job
            log.warning("tracks.png not written: %s: %s", type(e).__name__, e)


def _log_result(metrics: dict, method: Method, outdir: Path) -> None:
    """The job's result in one line of the log."""
    dist = metrics["dist_to_exact"]
    bound = metrics.get("error_bound")
    log.info("rel_error %.3f %%, rmse %.3g, max |error| %.3g, dist_to_exact %s; %s (%s): %d iterations "
             "in %.2f s, error bound %s, converged %s -> %s", 100 * metrics["rel_error"], metrics["rmse"],
             metrics["max_abs_error"], "n/a" if dist is None else f"{dist:.2e}", method.name,
             metrics.get("route", method.name), metrics["iterations"], metrics["seconds"],
             "n/a" if bound is None else f"{bound:.1e}", metrics["converged"], outdir)


def reconstruction_job(conf: AppConfig, outdir, ident: JobIdentity | None = None) -> dict:
    outdir = Path(outdir)
    t_start = time.perf_counter()
    check_job_memory(conf)  # before building anything: refuse what cannot fit
    net = build_network(conf.network)
    schedule, tracks = build_schedule(conf, net)  # moving robots: links follow proximity (SPEC §9)
    # placed robots are chosen for the swarm as it will be: its schedule, its expected loss
    acc = build_accessible(conf.sensors, net, T=conf.T, rate=conf.rate, lam=conf.lam,
                           schedule=schedule, loss=conf.loss or None)
    if schedule is not None:
        net = schedule.networks[0]  # where the robots are at t = 0: the field is sampled there
    truth = build_field(conf.field, net)
    obs = build_observer(conf, schedule or net, acc)
    log.info("%s, k=%d accessible (%s), %s field, T=%g s at %g Hz (M=%d), propagator %s",
             net.name, obs.k, conf.sensors.kind.name, conf.field.kind.name, conf.T, conf.rate, obs.M,
             obs.propagator_name)

    x_true = truth.values.to(dtype=obs.dtype, device=obs.device)
    gen = torch.Generator(device="cpu").manual_seed(conf.seed)
    y = obs.observe(x_true, noise=conf.noise.sigma, generator=gen)
    mask = build_mask(conf, obs)
    if mask is not None:  # NaN: a lost sample (SPEC §9)
        y = y.masked_fill(~mask.to(y.device), float("nan"))
    method = conf.solver.method
    rule = conf.lam if isinstance(conf.lam, str) else None
    extra = {"sigma": conf.noise.sigma} if rule and conf.noise.sigma > 0 else {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", tf.AccuracyWarning)
        # A lam rule solves through G's eigendecomposition: no iterative options apply.
        options = {} if rule else conf.solver.options()
        rec = tf.reconstruct(obs, y, lam=conf.lam, method=method.name, prior=conf.prior.name,
                             **extra, **options)
    for w in caught:  # one log line each, not Python's warning with its source line
        (log.warning if issubclass(w.category, tf.AccuracyWarning) else log.info)("%s", w.message)
    lam_used = float(getattr(rec, "lam", conf.lam)) if rule else conf.lam
    if rule:
        log.info("lam=%s chose lam = %.3g", rule, lam_used)

    x_exact, exact_note = _reference(conf, obs, y, net.n, rec, method, lam_used)
    x_true_np, x_hat_np = _float64(x_true), _float64(rec.x0)
    x_exact_np = None if x_exact is None else _float64(x_exact)
    run_id = ident.run_id if ident else ""

    arrays = {"x_true": x_true_np, "x_hat": x_hat_np, "positions": _float64(net.positions),
              "accessible": obs.accessible.numpy(), "t": _float64(obs.t), "y_obs": _float64(y),
              "edges": net.edges.numpy(), "weights": _float64(net.weights),
              "T": np.float64(conf.T), "rate": np.float64(conf.rate), "lam": np.float64(lam_used),
              "sigma": np.float64(conf.noise.sigma), "run_id": np.array(run_id)}
    if x_exact_np is not None:
        arrays["x_exact"] = x_exact_np
    post, std, p_out = _posterior_std(conf, obs, y, lam_used, x_true_np, x_hat_np)
    if std is not None:
        arrays["std"] = std
    write_npz(outdir / "result.npz", **arrays)
    files = ["result.npz"]
    if conf.field.kind.name == "salinity":  # CF-1.8 NetCDF, for xarray, ncview and Panoply
        tf.write_netcdf(outdir / "estimate.nc", rec, obs, posterior=p_out if std is not None else None,
                        field=truth, attrs=ident.record() if ident else None)
        files.append("estimate.nc")

    metrics = {
        "status": "finished",
        **(ident.record() if ident else {}),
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
        "lam_used": lam_used,
        "lam_rule": rule,
        "prior": conf.prior.name,
        "noise": conf.noise.sigma,
        "loss": conf.loss,
        "loss_burst": conf.loss_burst,
        "received_fraction": 1.0 if mask is None else float(mask.double().mean()),
        "motion": conf.motion.kind.name,
        "speed": conf.motion.speed if schedule is not None else 0.0,
        "switches": 0 if schedule is None else schedule.switches,
        "method": method.name,
        "propagator": obs.propagator_name,
        **error_metrics(x_true_np, x_hat_np, x_exact_np),
        "dist_to_exact_note": exact_note,
        **post,
        **_diagnostics(rec),
        "iterations": int(rec.iterations),
        "converged": bool(rec.converged),
        "grad_norm": _float(rec.grad_norm),
        "objective": _float(rec.objective),
        "seconds": rec.seconds,
        "wall_seconds": time.perf_counter() - t_start,
        "device": str(obs.device),
        "dtype": conf.dtype.name,
        "torch": torch.__version__,
        "torchfield": tf.__version__,
        "seed": conf.seed,
        "torch_threads": torch.get_num_threads(),
        "units": truth.units,
        "files": files,
        HASHED[0]: HASHED[1],  # run.json records every file's SHA-256 once the job ends
        "plot": bool(conf.plot),  # a figure is asked for: finished once it is drawn (or failed)
        "figure": None,
        "plot_error": None,
    }
    if truth.meta:
        metrics["field_meta"] = truth.meta
    # Written before any figure: the numbers and result.npz are the job; a figure is extra.
    write_json(outdir / "metrics.json", metrics)
    if conf.plot:
        _figures(conf, net, obs, truth, method, x_true_np, x_hat_np, outdir, std, schedule, tracks,
                 metrics)
        metrics["wall_seconds"] = time.perf_counter() - t_start
        write_json(outdir / "metrics.json", metrics)
    _log_result(metrics, method, outdir)
    return metrics


def observability_job(conf: AppConfig, outdir, ident: JobIdentity | None = None) -> dict:
    """The observability figures (trace bounds, Laplacian energy, metrics vs error) into ``outdir``."""
    analysis = optional_module("analysis", "mode=observability")
    o = conf.observability
    outdir = Path(outdir)
    before = {p.name for p in outdir.iterdir()}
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
    written = sorted(p.name for p in outdir.iterdir() if p.is_file() and p.name not in before
                     and not p.name.startswith("."))
    metrics = {"status": "finished", **(ident.record() if ident else {}), "mode": "observability",
               "n": o.n, "T": conf.T, "rate": conf.rate, "lam": conf.lam, "figures": results,
               "wall_seconds": time.perf_counter() - t_start, "torch": torch.__version__,
               "torchfield": tf.__version__, "seed": conf.seed,
               "torch_threads": torch.get_num_threads(), "files": written, HASHED[0]: HASHED[1]}
    write_json(outdir / "metrics.json", metrics)
    return metrics


def config_container(conf) -> dict:
    """A plain dict of a config (AppConfig or DictConfig), enums as their names."""
    from omegaconf import DictConfig, OmegaConf

    from .config import job_config

    cfg = job_config(conf) if isinstance(conf, DictConfig) else OmegaConf.structured(conf)
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


def start_job(outdir, ident: JobIdentity, container: dict | None = None) -> Path | None:
    """Make ``outdir`` hold this run only: move an earlier run's outputs into ``previous/``
    and write ``run.json``. Returns where the earlier outputs went (None: there were none)."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    stray = clean_stray_temporaries(outdir)  # a writer killed mid-write (kill -9) left these
    if stray:
        log.info("removed %d temporary file(s) an earlier run left unfinished: %s", len(stray),
                 ", ".join(stray))
    moved = move_aside(outdir)
    if moved is not None:
        log.info("moved the outputs of an earlier run into %s", moved)
    write_json(outdir / "run.json", {
        **ident.record(), "raw_overrides": ident.raw_overrides, "pid": os.getpid(),
        "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "config": container, "files": []})
    return moved


def _job_of(conf: AppConfig):
    """The job function ``conf`` asks for: a swarm's own log (``data=PATH``, SPEC §13), a field
    that changes (``mode=tracking``, SPEC §12), the observability study, or a reconstruction."""
    if conf.data is not None:
        return owndata_job
    if conf.mode is Mode.tracking:
        return tracking_job
    if conf.mode is Mode.observability:
        return observability_job
    return reconstruction_job


def run_job(conf: AppConfig, outdir, ident: JobIdentity | None = None, *, prepared: bool = False) -> dict:
    """Run the job ``conf.mode`` asks for; on failure write ``error.json`` and re-raise.

    ``prepared=False`` (a direct call): lock the folder and clear an earlier run's outputs
    first (what the command line does before validating the config); ``ident`` defaults to
    a fresh identity with no overrides."""
    outdir = Path(outdir)
    if not prepared:
        container = config_container(conf)
        ident = ident or JobIdentity.create(container)
        with folder_lock(outdir, ident):
            start_job(outdir, ident, container)
            return run_job(conf, outdir, ident, prepared=True)
    threads = job_threads(conf.threads, _hydra_launcher(outdir))
    try:
        with _threads(threads["torch_threads"]):
            metrics = _job_of(conf)(conf, outdir, ident)
        # the job's last write: from now on an altered file is detected (jobs.folder_status)
        record_hashes(outdir, metrics.get("files", []), extra=threads)
        return metrics
    except (Exception, Interrupted) as e:
        write_failure(outdir, e, ident)
        raise


def write_failure(outdir, e: BaseException, ident: JobIdentity | None = None) -> bool:
    """Write ``error.json`` for ``e``; False (and a log line) where it cannot be written: the
    job's own error is what the caller reports, not that one."""
    message = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
    try:
        write_json(Path(outdir) / "error.json", {
            "status": "failed", **(ident.record() if ident else {}), "type": type(e).__name__,
            "message": str(message),
            "traceback": traceback.format_exception(type(e), e, e.__traceback__)})
        return True
    except OSError as w:
        log.error("error.json not written in %s: %s", outdir, w.strerror or w)
        return False

