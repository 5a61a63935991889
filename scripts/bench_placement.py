#!/usr/bin/env python
"""Sensor placement (SPEC §8): speed, gaps to the exhaustive optimum, and whether it matters.

    python scripts/bench_placement.py                           # every section, prints the tables
    python scripts/bench_placement.py --sections speed --large  # include k = 250 at N = 2500
    python scripts/bench_placement.py --sections exhaustive,matter --json out.json

Sections:

``speed``       greedy and swap-refinement times (one intra-op thread), the lazy greedy beside
                the default (every gain kept current by rank-r updates), the relaxation bound
                (time, gap) of every row, and the topology batch (G = 32 random geometric
                graphs of N = 100) against one call per graph.
``exhaustive``  grid(4x4), chain(16), rgg(16) at k = 4, 6: greedy, greedy + swap, the default
                (greedy + swap + restarts="auto") and the rounded relaxation against the optimum
                over all subsets, per criterion, with the default's bound and gap.
``large``       grid(50x50), k = 250 alone: the greedy's wall and CPU time with the load average,
                and the relaxation bound of its set.
``noise``       rgg(N=400, r=0.1, seed 0), k = 20, sigma = 0.01: first-k, random, spread and
                placed sets (lam = 1e-6; the white Bayesian criteria, prior_std 1 and 0.3; the
                smooth-prior criteria, SPEC §8, prior_length 0.2 and 0.1, prior_std 0.3), each
                reconstructed by the same estimators: lam I at lam = sigma^2 h / 0.3^2, lam I
                with lam by GCV (when ``torchfield.noise.choose_lam`` is present), and the
                posterior mean with the squared-exponential prior (ell = 0.2, tau = 0.3); mean
                and std of the relative error over 5 noise draws of the Gaussian bump, and over
                20 random bumps (one draw each).
``matter``      the paper's case (chain(100), grid(10x10), k = 30, lam = 1e-6): reconstruction
                error of first-k / random / spread / placed sets on the Gaussian bump (noiseless)
                and, with noise sigma = 1e-3, 1e-2, the mean over 20 random smooth fields (one
                Gaussian bump each, random centre and width) and noise seeds, at the fixed lam
                and at the lam chosen by GCV (SPEC §7) when ``torchfield.noise.choose_lam`` is
                present. Optional: PySensors' SSPOR (QR pivoting on a POD basis of 500 random
                smooth fields), when ``pysensors`` is installed.
``swarms``      placement on lossy links and moving robots (SPEC §9), k = 6: a moving swarm
                (random waypoint, 60 robots, speed 0.02/s, radius 0.25, links every 5 s), a
                grid(8x8) with 30 % of samples lost i.i.d. (one drawn pattern) and a grid(8x8)
                whose robots' batteries die at random times (uniform on [0, 50] s). Sets: placed
                knowing the swarm (dopt on the schedule / the reception pattern), placed on the
                network at t = 0 with every sample, first-k, spread, random (5 seeds): their
                log det(G_S + lam I) on the true swarm, the bound and gap, and the median relative
                error over 20 random smooth fields (noiseless, lam = 1e-6).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import torchfield as tf
from torchfield.timekernel import sampled_kernel
from torchfield.placement import place_sensors, placement_criterion, relaxation_bound
from torchfield.sampling import lossy_channel

T, RATE, LAM = 50.0, 10.0, 1e-6


def _median_time(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _load():
    try:
        return float(open("/proc/loadavg").read().split()[0])
    except (OSError, ValueError, IndexError):
        return float("nan")


def large():
    """grid(50x50), k = 250: the greedy alone (wall and CPU time of this process, one thread;
    the machine's load average beside it) and the relaxation bound of its set."""
    net, k = tf.grid(50), 250
    load0, c0, t0 = _load(), time.process_time(), time.perf_counter()
    g = place_sensors(net, k, refine=None, bound=False)
    wall, cpu, load1 = time.perf_counter() - t0, time.process_time() - c0, _load()
    c0, t0 = time.process_time(), time.perf_counter()
    b = relaxation_bound(net, k, "dopt", T, RATE, LAM)
    row = {"network": net.name, "N": net.n, "k": k, "rank": g.rank, "greedy_wall_s": wall,
           "greedy_cpu_s": cpu, "load_before": load0, "load_after": load1, "logdet": g.value,
           "bound": b.bound, "gap": b.bound - g.value, "bound_wall_s": time.perf_counter() - t0,
           "bound_cpu_s": time.process_time() - c0, "bound_iterations": b.iterations}
    print(f"  {row}", flush=True)
    return row


def large_table(r) -> str:
    return ("| network | N | k | rank r | greedy wall | greedy CPU | load average (before, after) | "
            "log det | bound (wall, CPU, iterations) | gap |\n|---|---:|---:|---:|---:|---:|---|---:|---|---:|\n"
            f"| {r['network']} | {r['N']} | {r['k']} | {r['rank']} | {r['greedy_wall_s']:.1f} s | "
            f"{r['greedy_cpu_s']:.1f} s | {r['load_before']:.1f}, {r['load_after']:.1f} | "
            f"{r['logdet']:.2f} | {r['bound']:.2f} ({r['bound_wall_s']:.0f} s, {r['bound_cpu_s']:.0f} s, "
            f"{r['bound_iterations']}) | {r['gap']:.1f} |")


# ------------------------------------------------------------------------------ speed
def speed(large: bool, repeats: int):
    rows = []
    cases = [(tf.chain(100), 30), (tf.grid(10), 30), (tf.random_geometric(100, 0.2, seed=0), 30),
             (tf.chain(400), 40), (tf.grid(20), 40), (tf.random_geometric(400, 0.1, seed=0), 40)]
    if large:
        cases.append((tf.grid(50), 250))
    for net, k in cases:
        big = net.n > 1000
        reps = 1 if net.n >= 400 else repeats
        tg, g = _median_time(lambda: place_sensors(net, k, refine=None, bound=False), reps)
        row = {"network": net.name, "N": net.n, "k": k, "rank": g.rank, "greedy_s": tg,
               "greedy_evaluations": g.evaluations, "logdet_greedy": g.value}
        # the certificate of the greedy's set: the relaxation bound, timed alone
        tb0 = time.perf_counter()
        b = relaxation_bound(net, k, "dopt", T, RATE, LAM)
        row.update(bound_s=time.perf_counter() - tb0, bound=b.bound, gap=b.bound - g.value,
                   bound_iterations=b.iterations, bound_converged=b.converged)
        if not big:
            tl, lz = _median_time(lambda: place_sensors(net, k, refine=None, lazy=True,
                                                        bound=False), reps)
            row.update(lazy_s=tl, lazy_evaluations=lz.evaluations,
                       lazy_same=lz.order.tolist() == g.order.tolist())
        if net.n <= 100:
            ts, s = _median_time(lambda: place_sensors(net, k, bound=False), 1)
            row.update(swap_extra_s=ts - tg, swaps=s.swaps, passes=s.passes, logdet_swap=s.value,
                       gap_swap=b.bound - s.value)
        rows.append(row)
        print(f"  {row}", flush=True)
    # topology batch
    nets = [tf.random_geometric(100, 0.2, seed=s) for s in range(32)]
    tb, batch = _median_time(lambda: place_sensors(nets, 30, refine=None, bound=False), 1)
    tl, loop = _median_time(lambda: [place_sensors(n, 30, refine=None, bound=False) for n in nets], 1)
    same = all(a.accessible.tolist() == b.accessible.tolist() for a, b in zip(batch, loop))
    tbs, bs = _median_time(lambda: place_sensors(nets, 30), 1)
    batch_row = {"G": 32, "N": 100, "k": 30, "batch_greedy_s": tb, "loop_greedy_s": tl,
                 "batch_greedy_swap_bound_s": tbs, "same_sets": same,
                 "gap_min": min(b.gap for b in bs), "gap_max": max(b.gap for b in bs)}
    print(f"  {batch_row}", flush=True)
    return {"rows": rows, "batch": batch_row}


def speed_table(res) -> str:
    out = ["| network | N | k | rank r | greedy | evaluations | lazy greedy | swap extra | "
           "swaps (passes) | log det greedy -> swap | bound (time, iterations) | gap greedy | gap swap |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|"]
    for r in res["rows"]:
        lazy = (f"{r['lazy_s']:.2f} s" + ("" if r["lazy_same"] else " (differs)")) if "lazy_s" in r else "—"
        swap = f"{r['swap_extra_s']:.2f} s" if "swap_extra_s" in r else "not run"
        sw = f"{r['swaps']} ({r['passes']})" if "swaps" in r else "—"
        ld = (f"{r['logdet_greedy']:.2f} -> {r['logdet_swap']:.2f}" if "logdet_swap" in r
              else f"{r['logdet_greedy']:.2f}")
        bd = (f"{r['bound']:.2f} ({r['bound_s']:.1f} s, {r['bound_iterations']}"
              + ("" if r["bound_converged"] else ", stopped") + ")")
        gs = f"{r['gap_swap']:.1f}" if "gap_swap" in r else "—"
        out.append(f"| {r['network']} | {r['N']} | {r['k']} | {r['rank']} | {r['greedy_s']:.2f} s | "
                   f"{r['greedy_evaluations']} | {lazy} | {swap} | {sw} | {ld} | {bd} | "
                   f"{r['gap']:.1f} | {gs} |")
    b = res["batch"]
    out.append("")
    out.append(f"Topology batch, G = {b['G']} random geometric graphs (N = {b['N']}, radius 0.2), "
               f"k = {b['k']}: greedy as one call {b['batch_greedy_s']:.2f} s, one call per graph "
               f"{b['loop_greedy_s']:.2f} s (same sets: {b['same_sets']}); with swap refinement and "
               f"the bound {b['batch_greedy_swap_bound_s']:.2f} s, gaps {b['gap_min']:.1f}–"
               f"{b['gap_max']:.1f} nats.")
    return "\n".join(out)


# ------------------------------------------------------------------------- exhaustive
def exhaustive():
    rows = []
    nets = [tf.grid(4), tf.chain(16), tf.random_geometric(16, 0.45, seed=1)]
    for net in nets:
        for k in (4, 6):
            sets = torch.tensor(list(itertools.combinations(range(net.n), k)))
            for crit in ("dopt", "aopt", "eopt", "trace"):
                v = placement_criterion(net, sets, crit, T, RATE, LAM)
                best = float(v.min() if crit == "aopt" else v.max())
                row = {"network": net.name, "k": k, "criterion": crit, "optimum": best}
                runs = {"greedy": dict(refine=None, restarts=0), "greedy+swap": dict(restarts=0),
                        "default": dict()}
                if crit != "trace":
                    runs["relaxation"] = dict(method="relaxation", refine=None, restarts=0)
                for name, kw in runs.items():
                    t0 = time.perf_counter()
                    p = place_sensors(net, k, criterion=crit, T=T, rate=RATE, lam=LAM, **kw)
                    row[name + " s"] = time.perf_counter() - t0
                    row[name] = p.value
                    row[name + " gap"] = (best - p.value if crit != "aopt" else p.value - best)
                    row[name + " rel"] = row[name + " gap"] / abs(best)
                    if name == "default":
                        row["bound"], row["cert_gap"] = p.bound, p.gap
                        row["restarts"] = len(p.info.get("starts", [])) - 1
                rows.append(row)
    return rows


def exhaustive_table(rows) -> str:
    out = ["| network | k | criterion | optimum | greedy | greedy + swap | default | "
           "relaxation (rounded) | bound | gap = abs(bound - value) (default) |",
           "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|"]

    def cell(r, name):
        if name not in r:
            return "—"
        rel, gap = r[name + " rel"], r[name + " gap"]
        if rel <= 1e-9:
            return "optimal"
        if r["criterion"] == "dopt":  # a log det: report the gap in nats and as a det ratio
            return f"-{gap:.3g} (det x{math.exp(-gap):.3g})"
        return f"{100 * rel:.3g} % worse"

    def gap(r):
        if r["criterion"] == "dopt":
            return f"{r['cert_gap']:.3g} nats"
        return f"{r['cert_gap']:.3g} ({100 * r['cert_gap'] / abs(r['default']):.3g} %)"

    for r in rows:
        out.append(f"| {r['network']} | {r['k']} | {r['criterion']} | {r['optimum']:.6g} | "
                   f"{cell(r, 'greedy')} | {cell(r, 'greedy+swap')} | {cell(r, 'default')} | "
                   f"{cell(r, 'relaxation')} | {r['bound']:.6g} | {gap(r)} |")
    return "\n".join(out)


# ----------------------------------------------------------------------------- matter
def _smooth_fields(pos: torch.Tensor, B: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    c = 0.15 + 0.7 * torch.rand(B, 2, generator=g, dtype=torch.float64)
    w = 0.08 + 0.17 * torch.rand(B, generator=g, dtype=torch.float64)
    return torch.exp(-((pos[None] - c[:, None]) ** 2).sum(-1) / (2 * w[:, None] ** 2))


def _solver(net, acc):
    """Exact dense solve of (G + lam I) x = b from the modal form (SPEC §3, §4)."""
    lam_v, V = torch.linalg.eigh(net.dense_laplacian())
    M, h = round(T * RATE), 1.0 / RATE
    t = torch.arange(M + 1, dtype=torch.float64) * h
    w = torch.full((M + 1,), h, dtype=torch.float64)
    w[0] = w[-1] = h / 2
    E = torch.exp(-t[:, None] * lam_v[None])  # (M+1, N)
    VS = V[acc]
    K = sampled_kernel(lam_v, lam_v, M, h)
    G = V @ ((VS.T @ VS) * K) @ V.T
    g, U = torch.linalg.eigh(0.5 * (G + G.T))

    def solve(y, lam):  # y (B, M+1, k); lam float or (B,)
        b = ((w[:, None] * E)[None] * (y @ VS)).sum(1) @ V.T  # (B, N)
        lam = torch.as_tensor(lam, dtype=torch.float64).reshape(-1, 1)
        return ((b @ U) / (g[None] + lam)) @ U.T

    return solve


def _pysensors_set(net, k, seed=0):
    try:
        import pysensors as ps
    except ImportError:
        return None
    X = _smooth_fields(net.positions, 500, seed=1000 + seed).numpy()
    model = ps.SSPOR(basis=ps.basis.SVD(n_basis_modes=k), n_sensors=k)
    model.fit(X)
    return torch.as_tensor(np.sort(model.get_selected_sensors()[:k]), dtype=torch.long)


def matter(n_fields: int = 20, sigmas=(1e-3, 1e-2)):
    try:
        from torchfield.noise import choose_lam
    except ImportError:
        choose_lam = None
    out = {"noiseless": [], "noisy": [], "gcv": choose_lam is not None}
    for net in (tf.chain(100), tf.grid(10)):
        k = 30
        sets = {"first": net.first(k)}
        for s in range(5):
            sets[f"random{s}"] = net.random(k, seed=s)
        sets["spread"] = place_sensors(net, k, method="spread").accessible
        for crit in ("dopt", "aopt", "eopt", "trace"):
            sets[crit] = place_sensors(net, k, criterion=crit, T=T, rate=RATE, lam=LAM).accessible
        pys = _pysensors_set(net, k)
        if pys is not None:
            sets["pysensors"] = pys
        x_bump = tf.gaussian_field(net.positions)[None]
        X = _smooth_fields(net.positions, n_fields, seed=7)
        dbound = relaxation_bound(net, k, "dopt", T, RATE, LAM).bound  # certificate of every row
        for name, acc in sets.items():
            obs = tf.Observer(net, acc, T=T, rate=RATE)
            solve = _solver(net, acc)
            metrics = {c: float(placement_criterion(net, acc, c, T, RATE, LAM))
                       for c in ("dopt", "aopt", "eopt", "trace")}
            xb = solve(obs.observe(x_bump), LAM)
            eb = float((xb - x_bump).norm() / x_bump.norm())
            ef = ((solve(obs.observe(X), LAM) - X).norm(dim=1) / X.norm(dim=1)).mean().item()
            out["noiseless"].append({"network": net.name, "set": name, "bump": eb, "fields": ef,
                                     "gap": dbound - metrics["dopt"], **metrics})
            for sigma in sigmas:
                gen = torch.Generator().manual_seed(11)
                y = obs.observe(X, noise=sigma, generator=gen)
                e_fix = ((solve(y, LAM) - X).norm(dim=1) / X.norm(dim=1))
                row = {"network": net.name, "set": name, "sigma": sigma,
                       "fixed_mean": e_fix.mean().item(), "fixed_std": e_fix.std().item()}
                if choose_lam is not None:
                    lam_g = choose_lam(obs, y, "gcv").lam
                    e_g = ((solve(y, lam_g) - X).norm(dim=1) / X.norm(dim=1))
                    row.update(gcv_mean=e_g.mean().item(), gcv_std=e_g.std().item(),
                               gcv_lam_median=float(lam_g.median()))
                out["noisy"].append(row)
            print(f"  {net.name} {name}: bump {100 * eb:.3f} %, fields {100 * ef:.3f} %", flush=True)
    return out


def _collapse_random(rows, keys):
    """Rows of random0..random4 -> one 'random (mean of 5)' row per network (and sigma)."""
    out, groups = [], {}
    for r in rows:
        if r["set"].startswith("random"):
            groups.setdefault((r["network"], r.get("sigma")), []).append(r)
        else:
            out.append(r)
    for (net, sigma), rs in groups.items():
        agg = {"network": net, "set": f"random (mean of {len(rs)})"}
        if sigma is not None:
            agg["sigma"] = sigma
        for key in keys:
            if key in rs[0]:
                agg[key] = statistics.fmean(r[key] for r in rs)
        out.append(agg)
    order = ["first", "random", "spread", "trace", "dopt", "aopt", "eopt", "pysensors"]
    return sorted(out, key=lambda r: (r["network"], r.get("sigma", 0),
                                      next(i for i, o in enumerate(order) if r["set"].startswith(o))))


def matter_tables(res) -> str:
    out = ["Noiseless (lam = 1e-6): error on the paper's bump and mean over 20 random bumps; the "
           "set's criteria.", "",
           "| network | set | bump error | 20 fields, mean error | tr W_O (s) | log det(G+λI) | "
           "tr (G+λI)^-1 | λ_min(G+λI) | gap to the D bound (nats) |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in _collapse_random(res["noiseless"], ["bump", "fields", "dopt", "aopt", "eopt", "trace",
                                                 "gap"]):
        out.append(f"| {r['network']} | {r['set']} | {100 * r['bump']:.3f} % | {100 * r['fields']:.3f} % | "
                   f"{r['trace']:.2f} | {r['dopt']:.1f} | {r['aopt']:.3g} | {r['eopt']:.3g} | "
                   f"{r['gap']:.1f} |")
    out += ["", "Noisy, mean relative error (± std) over 20 random bumps, one noise seed each:", ""]
    head = "| network | set | sigma | lam = 1e-6 |" + (" lam by GCV | median GCV lam |" if res["gcv"] else "")
    out += [head, "|---|---|---:|---:|" + ("---:|---:|" if res["gcv"] else "")]
    for r in _collapse_random(res["noisy"], ["fixed_mean", "fixed_std", "gcv_mean", "gcv_std",
                                             "gcv_lam_median"]):
        line = (f"| {r['network']} | {r['set']} | {r['sigma']:g} | {100 * r['fixed_mean']:.2f} % "
                f"± {100 * r['fixed_std']:.2f} |")
        if res["gcv"]:
            line += f" {100 * r['gcv_mean']:.2f} % ± {100 * r['gcv_std']:.2f} | {r['gcv_lam_median']:.2g} |"
        out.append(line)
    return "\n".join(out)


# ------------------------------------------------------------------------------ noise
def _prior_solver(net, acc, C, s2):
    """Posterior mean with the prior x0 ~ N(0, C) (SPEC §8, smooth priors): the exact dense
    solve of (G + Lam) x = b, Lam = s2 C^-1, G and b as in :func:`_solver`."""
    lam_v, V = torch.linalg.eigh(net.dense_laplacian())
    M, h = round(T * RATE), 1.0 / RATE
    t = torch.arange(M + 1, dtype=torch.float64) * h
    w = torch.full((M + 1,), h, dtype=torch.float64)
    w[0] = w[-1] = h / 2
    E = torch.exp(-t[:, None] * lam_v[None])
    VS = V[acc]
    G = V @ ((VS.T @ VS) * sampled_kernel(lam_v, lam_v, M, h)) @ V.T
    Lam = s2 * torch.cholesky_inverse(torch.linalg.cholesky(C))
    R = torch.linalg.cholesky(0.5 * (G + G.T) + 0.5 * (Lam + Lam.T))

    def solve(y):  # y (B, M+1, k) -> (B, N)
        b = ((w[:, None] * E)[None] * (y @ VS)).sum(1) @ V.T
        return torch.cholesky_solve(b.T, R).T

    return solve


def noise(sigma: float = 0.01, k: int = 20, draws: int = 5, n_fields: int = 20,
          tau: float = 0.3, ell: float = 0.2):
    """rgg(N=400, r=0.1, seed=0), k = 20, sigma per sample: first-k, random and placed sets
    (white-prior criteria and the smooth-prior criteria of SPEC §8), every set reconstructed by
    the same estimators: the lam I posterior mean at lam = sigma^2 h / tau^2 (what
    tf.reconstruct computes), lam I with lam by GCV, and the posterior mean with the
    squared-exponential prior (ell, tau)."""
    try:
        from torchfield.noise import choose_lam
    except ImportError:
        choose_lam = None
    net = tf.random_geometric(400, 0.1, seed=0)
    h = 1.0 / RATE
    s2 = sigma**2 * h
    lam_w = s2 / tau**2
    x = tf.gaussian_field(net.positions)[None]
    X = _smooth_fields(net.positions, n_fields, seed=7)
    C = tf.placement.prior_covariance(net, ell, tau)
    sets = {"first": (net.first(k), None)}
    for s in range(5):
        sets[f"random{s}"] = (net.random(k, seed=s), None)
    sets["spread"] = (place_sensors(net, k, method="spread").accessible, None)
    t0 = time.perf_counter()
    p = place_sensors(net, k, criterion="dopt", lam=LAM, refine=None)
    sets["dopt, lam = 1e-6 (noise ignored)"] = (p.accessible, p)
    for t_w in (1.0, tau):
        for crit in ("dopt", "aopt"):
            p = place_sensors(net, k, criterion=crit, sigma=sigma, prior_std=t_w, refine=None)
            sets[f"{crit}, white prior_std = {t_w:g}"] = (p.accessible, p)
    for crit, length in (("aopt", ell), ("dopt", ell), ("aopt", ell / 2)):
        p = place_sensors(net, k, criterion=crit, sigma=sigma, prior_std=tau, prior_length=length,
                          refine=None)
        sets[f"**{crit}, smooth prior_length = {length:g}, prior_std = {tau:g}**"] = (p.accessible, p)
    print(f"  placements {time.perf_counter() - t0:.0f} s", flush=True)
    rows = []
    for name, (acc, p) in sets.items():
        obs = tf.Observer(net, acc, T=T, rate=RATE)
        solve, psolve = _solver(net, acc), _prior_solver(net, acc, C, s2)
        row = {"set": name, "network": net.name, "k": k, "sigma": sigma,
               "gap": None if p is None else p.gap, "bound": None if p is None else p.bound,
               "value": None if p is None else p.value,
               "criterion": None if p is None else p.criterion,
               "expected_error": float(placement_criterion(
                   net, acc, "aopt", T, RATE, sigma=sigma, prior_std=tau, prior_length=ell))}
        errs = {"white": [], "gcv": [], "smooth": []}
        for d in range(draws):
            gen = torch.Generator().manual_seed(100 + d)
            y = obs.observe(x, noise=sigma, generator=gen)
            errs["white"].append(float((solve(y, lam_w) - x).norm() / x.norm()))
            errs["smooth"].append(float((psolve(y) - x).norm() / x.norm()))
            if choose_lam is not None:
                try:
                    lam_g = choose_lam(obs, y, "gcv").lam
                    errs["gcv"].append(float((solve(y, lam_g) - x).norm() / x.norm()))
                except Exception as exc:  # noqa: BLE001 (a module under concurrent change)
                    print(f"  (GCV unavailable: {exc})", flush=True)
                    choose_lam = None
        gen = torch.Generator().manual_seed(11)
        y = obs.observe(X, noise=sigma, generator=gen)
        errs["fields_white"] = ((solve(y, lam_w) - X).norm(dim=1) / X.norm(dim=1)).tolist()
        errs["fields_smooth"] = ((psolve(y) - X).norm(dim=1) / X.norm(dim=1)).tolist()
        row["errs"] = errs
        rows.append(row)
        print(f"  {name}: " + ", ".join(f"{key} {statistics.fmean(v):.4f}"
                                         for key, v in errs.items() if v), flush=True)
    return {"rows": rows, "tau": tau, "ell": ell, "draws": draws, "n_fields": n_fields,
            "lam_white": lam_w, "sigma": sigma}


_NOISE_COLS = (("white", "bump, λI, λ = σ²h/τ²"), ("gcv", "bump, λI, λ by GCV"),
               ("smooth", "bump, smooth-prior mean"), ("fields_white", "20 bumps, λI, λ = σ²h/τ²"),
               ("fields_smooth", "20 bumps, smooth-prior mean"))


def _noise_cell(v):
    if not v:
        return "—"
    sd = statistics.stdev(v) if len(v) > 1 else 0.0
    return f"{100 * statistics.fmean(v):.2f} % ± {100 * sd:.2f}"


def noise_table(res) -> str:
    cols = [(key, head) for key, head in _NOISE_COLS if any(r["errs"][key] for r in res["rows"])]
    out = ["| set | " + " | ".join(head for _, head in cols)
           + " | predicted error | criterion value | bound | gap |",
           "|---|" + "---:|" * (len(cols) + 4)]
    rows, rnd = [], [r for r in res["rows"] if r["set"].startswith("random")]
    for r in res["rows"]:
        if r["set"].startswith("random"):
            if r is rnd[0]:  # one row for the 5 random sets: every (set, draw) pooled
                rows.append({"set": f"random (mean of {len(rnd)} sets)", "gap": None,
                             "expected_error": statistics.fmean(q["expected_error"] for q in rnd),
                             "errs": {key: [e for q in rnd for e in q["errs"][key]]
                                      for key in r["errs"]}})
            continue
        rows.append(r)
    xn2 = float((tf.gaussian_field(tf.random_geometric(400, 0.1, seed=0).positions) ** 2).sum())
    for r in rows:
        cells = " | ".join(_noise_cell(r["errs"][key]) for key, _ in cols)
        pred = f"{100 * math.sqrt(r['expected_error'] / xn2):.2f} %"
        tail = ("— | — | —" if r.get("gap") is None
                else f"{r['value']:.6g} | {r['bound']:.6g} | {r['gap']:.3g}")
        out.append(f"| {r['set']} | {cells} | {pred} | {tail} |")
    # paired comparisons (same noise draws, same fields): how often a new set beats the baselines
    first = next(r for r in res["rows"] if r["set"] == "first")
    out.append("")
    for r in res["rows"]:
        if not r["set"].startswith("**"):
            continue
        parts = []
        for key, what in (("smooth", f"{res['draws']} bump draws"),
                          ("fields_smooth", f"{res['n_fields']} bumps")):
            mine = r["errs"][key]
            vs_first = sum(a < b for a, b in zip(mine, first["errs"][key]))
            vs_rand = sum(a < b for q in rnd for a, b in zip(mine, q["errs"][key]))
            parts.append(f"{what}: below first-k in {vs_first}/{len(mine)}, below a random set in "
                         f"{vs_rand}/{len(mine) * len(rnd)}")
        out.append(f"- {r['set'].strip('*')}, smooth-prior mean, paired: " + "; ".join(parts) + ".")
    return "\n".join(out)


def _swarm_cases():
    """(name, network at t = 0, schedule or network, reception mask or None)."""
    M = round(T * RATE)
    tr = tf.random_waypoint(60, 0.02, T, seed=1, rate=0.2)
    sched = tf.proximity_schedule(tr, 0.25)
    grid = tf.grid(8)
    lossy = lossy_channel(M, grid.n, 0.3, seed=2)
    g = torch.Generator().manual_seed(3)
    death = (torch.rand(grid.n, generator=g) * (M + 1)).long()
    battery = torch.arange(M + 1)[:, None] < death[None, :]
    return [("moving swarm (random waypoint, N = 60)", sched.networks[0], sched, None),
            ("grid 8x8, 30 % i.i.d. loss", grid, grid, lossy),
            ("grid 8x8, batteries die", grid, grid, battery)]


def swarms(k: int = 6, n_fields: int = 20, seeds: int = 5):
    rows = []
    for name, net0, src, mask in _swarm_cases():
        sets = {}
        t0 = time.perf_counter()
        placed = place_sensors(src, k, "dopt", T=T, rate=RATE, lam=LAM, mask=mask)
        t_placed = time.perf_counter() - t0
        sets["placed (knows the swarm)"] = placed.accessible
        sets["placed on the t = 0 network, every sample"] = place_sensors(
            net0, k, "dopt", T=T, rate=RATE, lam=LAM).accessible
        for method in ("first", "spread"):
            sets[method] = place_sensors(net0, k, method=method, T=T, rate=RATE, bound=False).accessible
        for sd in range(seeds):
            sets[f"random {sd}"] = place_sensors(net0, k, method="random", seed=sd, T=T, rate=RATE,
                                                 bound=False).accessible
        X = _smooth_fields(src.positions.double(), n_fields, seed=7)
        row = {"case": name, "seconds": t_placed, "bound": placed.bound, "rank": placed.rank,
               "sets": {}}
        for label, acc in sets.items():
            value = float(placement_criterion(src, acc, "dopt", T=T, rate=RATE, lam=LAM, mask=mask))
            m = None if mask is None else mask[:, acc]
            obs = tf.Observer(src, acc, T=T, rate=RATE, mask=m)
            res = tf.reconstruct(obs, obs.observe(X), lam=LAM)
            err = ((res.x0 - X).norm(dim=-1) / X.norm(dim=-1)).median()
            row["sets"][label] = {"robots": acc.tolist(), "logdet": value, "error": float(err),
                                  "certified": bool(torch.as_tensor(res.converged).all())}
        rows.append(row)
    return rows


def swarms_table(rows) -> str:
    out = ["| case | set | log det(G_S + lam I) | gap to the bound | median error (20 fields) |",
           "|---|---|---:|---:|---:|"]
    for r in rows:
        rnd = [v for lab, v in r["sets"].items() if lab.startswith("random")]
        cells = [(lab, v) for lab, v in r["sets"].items() if not lab.startswith("random")]
        cells.append((f"random (median of {len(rnd)})",
                      {"logdet": statistics.median(v["logdet"] for v in rnd),
                       "error": statistics.median(v["error"] for v in rnd)}))
        for lab, v in cells:
            gap = f"{r['bound'] - v['logdet']:.1f}" if math.isfinite(r["bound"]) else "—"
            out.append(f"| {r['case']} | {lab} | {v['logdet']:.2f} | {gap} | "
                       f"{100 * v['error']:.2f} % |")
    out.append("")
    out.extend(f"- {r['case']}: placement {r['seconds']:.1f} s (rank {r['rank']}, bound "
               f"{r['bound']:.2f})" for r in rows)
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sections", default="speed,exhaustive,noise,matter")
    ap.add_argument("--large", action="store_true", help="speed: include k = 250 at N = 2500")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="also write the raw numbers here")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    print(f"# torch {torch.__version__}, {platform.processor() or platform.machine()}, 1 thread")
    res = {}
    for section in a.sections.split(","):
        t0 = time.perf_counter()
        print(f"[{section}]", flush=True)
        if section == "speed":
            res[section] = speed(a.large, a.repeats)
            print(speed_table(res[section]))
        elif section == "exhaustive":
            res[section] = exhaustive()
            print(exhaustive_table(res[section]))
        elif section == "large":
            res[section] = large()
            print(large_table(res[section]))
        elif section == "noise":
            res[section] = noise()
            print(noise_table(res[section]))
        elif section == "matter":
            res[section] = matter()
            print(matter_tables(res[section]))
        elif section == "swarms":
            res[section] = swarms()
            print(swarms_table(res[section]))
        else:
            raise SystemExit(f"unknown section {section!r}")
        print(f"[{section}] {time.perf_counter() - t0:.0f} s", flush=True)
    if a.json:
        a.json.write_text(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
