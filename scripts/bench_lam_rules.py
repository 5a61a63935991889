"""choose_lam beyond the matrix forms: the kernel-SVD and band routes, the low-rank one, the floor.

Grid l x l (default 100: N = 10^4, beyond the matrix limit of ``route="auto"``), T = 50 s at
10 Hz, one Gaussian bump with noise sigma = 0.01 on every sample, k robots at random (seed 0),
the GCV rule. For each k it reports

* the route ``auto`` takes and why (``info["route"]``, ``info["route_reason"]``);
* ``choose_lam(obs, y, "gcv", route=R)`` end to end for the kernel-SVD route (``kernel-svd``,
  where it applies: r k < N) and the low-rank one (``lowrank``), each on a
  fresh observer (nothing cached: the kernel form, the factorisation or the Lanczos basis are
  part of the time), the two alternated ``--repeat`` times so that both see the same load;
  median seconds, the ratio, the chosen lam of each and their relative difference;
* where ``auto`` takes the band route (``r k >= N``), that route, and with ``--floor``
  its floor measured in the same run: ``torch.linalg.eigvalsh`` of the same modal G (G's
  eigenvalues alone, without the data's coordinates: the least any exact route computes),
  timed after it, as often; with ``--lowrank`` also the low-rank route (minutes there);
* with ``--exact``, the exact route's lam and std (one dense eigendecomposition of the
  N x N Gramian: minutes; kept in ``--cache`` so that reruns are quick) and the posterior std
  of the kernel-SVD route at the same lam: stated ``std_error`` against the measured one.

    python scripts/bench_lam_rules.py [--l 100] [--ks 100,1000] [--repeat 2] [--threads 1]
                                      [--exact] [--force-svd] [--floor] [--lowrank]
                                      [--out docs/bench_lam_rules.txt]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
import warnings

import torch
from benchutil import emit

import torchfield as tf
from torchfield.noise import choose_lam, resolve_route, route_reason
from torchfield.posterior import posterior


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--l", type=int, default=100, help="grid side (N = l^2)")
    ap.add_argument("--ks", default="100,1000", help="accessible sets: k robots at random (seed 0)")
    ap.add_argument("--sigma", type=float, default=0.01)
    ap.add_argument("--tol", type=float, default=1e-2, help="lowrank_tol (both routes)")
    ap.add_argument("--repeat", type=int, default=2, help="alternated pairs per k")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--exact", action="store_true", help="also the exact route (cached in --cache)")
    ap.add_argument("--force-svd", action="store_true",
                    help="also time kernel-svd where r k >= N (auto does not take it there)")
    ap.add_argument("--floor", action="store_true",
                    help="with the band route: also time G's eigenvalues alone (the floor)")
    ap.add_argument("--lowrank", action="store_true",
                    help="where auto takes the band route, also time the low-rank one")
    ap.add_argument("--cache", default="outputs/bench_lam_rules", help="folder for the exact reference")
    ap.add_argument("--out", default=None, help="also write the table here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore", tf.AccuracyWarning)
    net = tf.grid(args.l)
    N = net.n
    x = tf.gaussian_field(net.positions)
    # Warm-up: torch's lazily imported modules and kernels, out of every timed call.
    small = tf.Observer(tf.grid(8), [0, 9, 30], T=2.0)
    choose_lam(small, small.observe(tf.gaussian_field(small.network.positions), noise=0.01), "gcv")
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [f"# bench_lam_rules: grid({args.l}) N = {N}, T = 50 s, 10 Hz, sigma = {args.sigma}, gcv, "
             f"lowrank_tol = {args.tol}, float64, {args.threads} thread(s), {args.repeat} alternated "
             f"pair(s); torch {torch.__version__}, {cpu}, {os.cpu_count()} cores, load average "
             f"{load:.1f} at the start",
             "| k | auto takes | route | choose_lam (s), median | time terms / rank | lam | "
             "rel. diff. to the other route | to exact |",
             "| ---: | --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    notes = []
    for k in (int(s) for s in args.ks.split(",")):
        acc = net.random(k, seed=0)
        make = lambda: tf.Observer(net, acc, T=50.0, rate=10.0)
        y = make().observe(x, noise=args.sigma, generator=torch.Generator().manual_seed(0))
        probe = make()
        auto, why = resolve_route(probe, rules_only=True), route_reason(probe, rules_only=True)
        notes.append(f"k = {k}: auto takes {auto}: {why}")
        print(notes[-1], flush=True)
        routes = ["kernel-svd", "lowrank"] if (auto == "kernel-svd" or args.force_svd) else ["lowrank"]
        if auto == "band":  # low rank only when asked: minutes at r k >= N
            routes = ["band", *(["lowrank"] if args.lowrank else [])]
        times = {r: [] for r in routes}
        last = {}
        for rep in range(args.repeat):
            order = routes if rep % 2 == 0 else routes[::-1]
            for r in order:
                t, c = _timed(lambda: choose_lam(make(), y, "gcv", route=r, lowrank_tol=args.tol))
                times[r].append(t)
                last[r] = c
                print(f"  k = {k} {r}: {t:.2f} s, lam {float(c.lam):.6g}", flush=True)
        ref = None
        if args.exact:
            os.makedirs(args.cache, exist_ok=True)
            path = os.path.join(args.cache, f"exact_l{args.l}_k{k}_random_s{args.sigma}.pt")
            if os.path.exists(path):
                ref = torch.load(path)
            else:
                obs = make()
                t, ce = _timed(lambda: choose_lam(obs, y, "gcv", route="exact"))
                pe = posterior(obs, y, float(ce.lam), args.sigma, route="exact")
                ref = {"lam": float(ce.lam), "std": pe.std.clone(), "t_choose": t,
                       "threads": args.threads}
                torch.save(ref, path)
        for r in routes:
            c = last[r]
            lam = float(c.lam)
            other = [o for o in routes if o != r]
            diff = (f"{abs(lam - float(last[other[0]].lam)) / lam:.1e}" if other else "-")
            to_exact = "-" if ref is None else f"{abs(lam - ref['lam']) / ref['lam']:.1e}"
            size = (f"{c.info['time_terms']} / {c.info['rank']}" if r == "kernel-svd"
                    else f"- / {N}" if r == "band" else f"- / {c.info['rank']}")
            lines.append(f"| {k} | {auto if r == routes[0] else ''} | {r} | "
                         f"{statistics.median(times[r]):.1f} ({', '.join(f'{t:.1f}' for t in times[r])}) | "
                         f"{size} | {lam:.5g} | {diff} | {to_exact} |")
        if len(routes) == 2:
            ratios = [b / a for a, b in zip(times[routes[0]], times[routes[1]])]
            notes.append(f"k = {k}: {routes[1]} / {routes[0]} time ratio per pair: "
                         + ", ".join(f"{q:.1f}" for q in ratios))
        if args.floor and "band" in routes:
            # The floor: G's eigenvalues alone (no data), torch.linalg.eigvalsh of the same modal
            # G, each after the same build; as often as the route, medians compared.
            floors = []
            for _ in range(args.repeat):
                obs = make()
                G = obs.normal_equations(0.0, "modal").blocks()[0, 0]
                t, _ = _timed(lambda: torch.linalg.eigvalsh(G))
                floors.append(t)
                print(f"  k = {k} floor (eigvalsh of the modal G): {t:.2f} s", flush=True)
                del G, obs
            f_med, t_med = statistics.median(floors), statistics.median(times["band"])
            lines.append(f"| {k} | | floor: torch.linalg.eigvalsh of G (eigenvalues only, no data) | "
                         f"{f_med:.1f} ({', '.join(f'{t:.1f}' for t in floors)}) | - / {N} | - | - | - |")
            notes.append(f"k = {k}: band / floor (medians) = {t_med / f_med:.2f}")
        if ref is not None:
            lines.append(f"| {k} | | exact (dense eigh, cached run, {ref['threads']} thread(s)) | "
                         f"{ref['t_choose']:.1f} | - / {N} | {ref['lam']:.5g} | - | reference |")
            if "kernel-svd" in routes:
                obs = make()
                t, post = _timed(lambda: posterior(obs, y, ref["lam"], args.sigma, route="kernel-svd",
                                                   lowrank_tol=args.tol))
                rel = float(((post.std - ref["std"]).abs() / ref["std"]).max())
                notes.append(f"k = {k}: kernel-svd posterior at the exact lam: {t:.1f} s, std error "
                             f"stated {float(post.std_error.max()):.1e} / measured {rel:.1e}, mean "
                             f"error bound {float(post.info['mean_error_bound'].max()):.1e}")
        print("\n".join(lines[-len(routes) - (ref is not None):]), flush=True)
    emit("\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes), args.out)


if __name__ == "__main__":
    main()
