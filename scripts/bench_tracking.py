"""Tracking benchmarks and the model-choice study of docs/tracking.md (SPEC §12). Tables only.

    python scripts/bench_tracking.py                 # reduced sizes (minutes on 2 cores)
    python scripts/bench_tracking.py --full          # the full sizes (N = 10^4, 2500)
    python scripts/bench_tracking.py --study         # which model choices are safe

``fixed``: one observer on an l x l grid (the first k robots read, T = 50 s at 10 Hz), J windows:
``tf.track`` (filter + smoother) against one ``tf.posterior`` of one window, with the tracker's
noise model (noise="iid") and with the default one, each on a fresh observer; against the J
windows' data terms ``H^T y_j`` alone (the floor of any filter); and against J default posteriors
on one observer (the windows one by one). The fastest of 3 runs each. ``moving``: a random-waypoint swarm, each window its own proximity schedule:
``tf.track`` on the J observers against the J windows' own posteriors. ``online``: one
``Tracker.update`` after the basis is built (median of repeats). ``study``: anomalies about a
known climatology that revert towards it; per-window posteriors (GCV) against random-walk and
mean-reverting models with white and smooth priors, q (and a) chosen by the evidence.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import emit, median_time  # noqa: E402

import torchfield as tf  # noqa: E402
from torchfield.tracking.windows import data_terms  # noqa: E402

F64 = torch.float64


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def warm_up():
    """Both sides once on a tiny problem: torch's lazily imported modules are not timed."""
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(4), T=2.0, rate=5.0)
    y = obs.observe(tf.gaussian_field(net.positions).double())
    tf.posterior(obs, y, lam=1e-3, sigma=0.01, noise="iid")
    tf.track(tf.Observer(net, net.first(4), T=2.0, rate=5.0), torch.stack([y, y]), q=1e-4,
             sigma=0.01, prior_std=1.0)


def fixed(l: int, k: int, J: int, T: float = 50.0, rate: float = 10.0) -> str:
    net = tf.grid(l)
    acc = net.first(k)
    make = lambda: tf.Observer(net, acc, T=T, rate=rate)  # noqa: E731
    obs = make()
    g = torch.Generator().manual_seed(0)
    x = tf.gaussian_field(net.positions).double()
    y = torch.stack([obs.observe(x * (1 + 0.01 * j), noise=0.01, generator=g) for j in range(J)])
    # the fastest of 3 runs, each on fresh observers (both sides cache their Gramians on them)
    t_post = t_weighted = t_track = t_data = t_each = float("inf")
    for _ in range(3):
        o1, o2, o3, o4, o5 = make(), make(), make(), make(), make()
        # the same noise model as the tracker's (i.i.d. on every sample, SPEC §7 noise="iid")
        t, _ = _timed(lambda: tf.posterior(o1, y[0], lam=1e-3, sigma=0.01, noise="iid"))
        t_post = min(t_post, t)
        # the default posterior (trapezoid-weighted noise): no rank-2k downdate
        t, _ = _timed(lambda: tf.posterior(o5, y[0], lam=1e-3, sigma=0.01))
        t_weighted = min(t_weighted, t)
        t, tr = _timed(lambda: tf.track(o2, y, q=1e-4, sigma=0.01, prior_std=1.0))
        t_track = min(t_track, t)
        # the floor of any filter: H^T y of every window (J adjoint sums), nothing else
        t, _ = _timed(lambda: data_terms(o3, {j: y[j][None] for j in range(J)}))
        t_data = min(t_data, t)
        # what the windows cost one by one: J default posteriors on one observer (G kept)
        t, _ = _timed(lambda: [tf.posterior(o4, y[j], lam=1e-3, sigma=0.01) for j in range(J)])
        t_each = min(t_each, t)
    return (f"| grid {l}x{l}, k = {k}, M = {obs.M} | {J} | {t_track:.2f} | {t_post:.2f} | "
            f"{t_track / t_post:.2f} | {t_weighted:.3f} | {t_track / t_weighted:.1f} | {t_data:.2f} | "
            f"{t_track / (t_weighted + t_data):.2f} | {t_each:.2f} | {t_track / t_each:.2f} | "
            f"{tr.route} |")


def moving(n: int, k: int, J: int, T: float = 5.0, rate: float = 10.0) -> str:
    net = tf.random_geometric(n, radius=2.0 * (1.0 / n) ** 0.5, seed=0)
    acc = list(range(k))

    def observers():
        out = []
        for j in range(J):
            tracks = tf.random_waypoint(n, 0.01, T, seed=j, rate=rate, start=net.positions)
            sched = tf.proximity_schedule(tracks, 2.0 * (1.0 / n) ** 0.5)
            out.append(tf.Observer(sched, acc, T=T, rate=rate))
        return out

    obs_a = observers()
    obs_b = observers()
    g = torch.Generator().manual_seed(0)
    x = tf.gaussian_field(net.positions).double()
    ys = [o.observe(x * (1 + 0.01 * j), noise=0.01, generator=g) for j, o in enumerate(obs_a)]
    t_post, _ = _timed(lambda: [tf.posterior(o, y, lam=1e-3, sigma=0.01, noise="iid")
                                for o, y in zip(obs_a, ys)])
    t_track, tr = _timed(lambda: tf.track(obs_b, ys, q=1e-4, sigma=0.01, prior_std=1.0))
    return (f"| moving | N = {n}, k = {k}, M = {obs_a[0].M}, own schedules | {J} | {t_track:.2f} | "
            f"{t_post:.2f} | {t_track / t_post:.2f} | {tr.route} |")


def online(l: int, k: int, T: float = 50.0, rate: float = 10.0) -> str:
    net = tf.grid(l)
    obs = tf.Observer(net, net.first(k), T=T, rate=rate)
    x = tf.gaussian_field(net.positions).double()
    y = obs.observe(x, noise=0.01, generator=torch.Generator().manual_seed(0))
    tr = tf.Tracker(obs, q=1e-4, sigma=0.01, prior_std=1.0)
    t_first, _ = _timed(lambda: tr.update(y))  # builds H^T H and its eigenbasis
    t_step, _ = median_time(lambda: tr.update(y), 5)
    return f"| grid {l}x{l} (N = {l * l}), k = {k} | {1e3 * t_step:.1f} | {t_first:.2f} |"


def _anomalies(net, J, a, length, std, seed):
    """AR(1) anomalies x_j = a x_{j-1} + sqrt(1 - a^2) e_j, e_j ~ N(0, C): stationary N(0, C)."""
    C = tf.prior_covariance(net, length=length, std=std).double()
    L = torch.linalg.cholesky(C)
    g = torch.Generator().manual_seed(seed)
    x = L @ torch.randn(net.n, generator=g, dtype=F64)
    out = []
    for _ in range(J):
        out.append(x)
        x = a * x + (1 - a * a) ** 0.5 * (L @ torch.randn(net.n, generator=g, dtype=F64))
    return torch.stack(out)


def study(l: int = 8, k: int = 6, J: int = 30, seeds: int = 3) -> str:
    """Which model choices are safe: rows of RMSE (smoother), coverage, chosen q and a."""
    net = tf.grid(l)
    obs = tf.Observer(net, net.first(k), T=5.0, rate=10.0)
    clim = 0.5 + 0.3 * tf.gaussian_field(net.positions, center=(0.3, 0.6), width=0.3).double()
    C = tf.prior_covariance(net, length=0.25, std=0.2).double()
    rows = {}
    for seed in range(seeds):
        X = clim + _anomalies(net, J, a=0.8, length=0.25, std=0.2, seed=seed)
        g = torch.Generator().manual_seed(100 + seed)
        Y = torch.stack([obs.observe(X[j], noise=0.01, generator=g) for j in range(J)])
        per = torch.stack([tf.posterior(obs, Y[j], lam="gcv", sigma=0.01, noise="iid", prior=clim).mean
                           for j in range(J)])
        z = 1.959963984540054
        rows.setdefault("each window alone (GCV)", []).append(
            (float((per - X).pow(2).mean().sqrt()), float("nan"), None, None, float("nan")))
        for name, kw in (("random walk, white prior", dict(F=None, prior_std=0.2)),
                         ("random walk, smooth prior_cov", dict(F=None, prior_cov=C)),
                         ("mean-reverting, white prior", dict(F="evidence", prior_std=0.2)),
                         ("mean-reverting, smooth prior_cov", dict(F="evidence", prior_cov=C))):
            tr = tf.track(obs, Y, q="evidence", sigma=0.01, prior=clim, **kw)
            err = tr.mean - X
            cover = float((err.abs() <= z * tr.std).double().mean())
            rows.setdefault(name, []).append((float(err.pow(2).mean().sqrt()), cover, tr.q, tr.a,
                                              tr.log_likelihood))
    base = sum(r[0] for r in rows["each window alone (GCV)"]) / seeds
    lines = [f"Anomalies about a known climatology on grid {l}x{l} (N = {l * l}), k = {k}, T = 5 s "
             f"at 10 Hz, J = {J}, sigma = 0.01; truth: a = 0.8, smooth C (length 0.25, std 0.2); "
             f"mean of {seeds} seeds; q (and a) chosen by the evidence.", "",
             "| model | smoother RMSE | / per-window | 95 % coverage | q chosen | a chosen | "
             "log-evidence |", "|---|---|---|---|---|---|---|"]
    for name, rs in rows.items():
        e = sum(r[0] for r in rs) / seeds
        cov = sum(r[1] for r in rs) / seeds
        qs = [r[2] for r in rs if r[2] is not None]
        as_ = [r[3] for r in rs if r[3] is not None]
        q = f"{sum(qs) / len(qs):.3g}" if qs else "-"
        a = f"{sum(as_) / len(as_):.2f}" if as_ else "-"
        cv = "-" if cov != cov else f"{100 * cov:.1f} %"
        ev = sum(r[4] for r in rs) / seeds
        ev = "-" if ev != ev else f"{ev:.1f}"
        lines.append(f"| {name} | {e:.4f} | {e / base:.2f} | {cv} | {q} | {a} | {ev} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the full sizes (slow on a shared machine)")
    ap.add_argument("--study", action="store_true", help="only the model-choice study")
    ap.add_argument("--fixed", default=None, help="l,k,J of the fixed-observer case (overrides the size)")
    ap.add_argument("--moving", default=None, help="N,k,J of the moving-swarm case (overrides the size)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds of the study (default 3)")
    ap.add_argument("--out", default=None, help="also write the tables here")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    parts = []
    if not args.study:
        sizes = [(100, 1000, 100), (2500, 100, 20), (100, 1000)] if args.full else \
            [(20, 40, 100), (150, 10, 10), (30, 90)]
        for i, given in ((0, args.fixed), (1, args.moving)):
            if given:
                sizes[i] = tuple(int(v) for v in given.split(","))
        warm_up()
        head_f = ("| fixed observer | J | track (filter + smoother) s | one posterior, noise='iid' s | "
                  "ratio | one posterior, weighted s | ratio | J data terms H^T y s | "
                  "track / (weighted posterior + data terms) | J weighted posteriors s | "
                  "track / J posteriors | route |\n|---|---|---|---|---|---|---|---|---|---|---|---|")
        fx = fixed(*sizes[0])
        print(head_f + "\n" + fx, flush=True)
        head_m = ("| case | problem | J | track (filter + smoother) s | the J windows' posteriors s | "
                  "ratio | route |\n|---|---|---|---|---|---|---|")
        mv = moving(*sizes[1])
        print(head_m + "\n" + mv, flush=True)
        on = online(*sizes[2])
        parts.append(f"torch threads: {torch.get_num_threads()}\n\n{head_f}\n{fx}\n\n{head_m}\n{mv}")
        parts.append("| online: Tracker.update | ms per window (basis built) | first window s "
                     "(H^T H, eigenbasis) |\n|---|---|---|\n" + on)
    else:
        parts.append(study(seeds=args.seeds))
    emit("\n\n".join(parts), args.out)


if __name__ == "__main__":
    main()
