#!/usr/bin/env python
"""Benchmarks of lost samples and switching networks (docs/real_swarms.md): prints tables.

    python scripts/bench_swarms.py                     # every table
    python scripts/bench_swarms.py --only masked       # masked | schedule | large
    python scripts/bench_swarms.py --out docs/bench_swarms.txt

1. ``masked``: a reconstruction with lost samples against the same reconstruction with every
   sample, on the paper's grid (10 x 10, first 30 robots read, T = 50 s at 10 Hz, lam = 1e-6),
   each from a fresh observer (its forms of G built inside the timing: a new mask is a new G);
   the two calls alternate, min and median of 9.
2. ``schedule``: S intervals of switching networks against one fixed network (same grid and
   sampling): S alternating copies of two networks (two propagators) and S distinct networks.
3. ``large``: N = 10^4 (100 x 100 grid, first 100 robots read) with 10 % and 30 % of the
   samples lost, its memory stated before it runs.
"""

from __future__ import annotations

import argparse
import time

import torch
from benchutil import emit, paired_times

import torchfield as tf
from torchfield.memory import observer_memory
from torchfield.propagators import resolve_propagator

LAM = 1e-6


def _lose(y, frac, seed=0):
    lost = torch.rand(y.shape, generator=torch.Generator().manual_seed(seed)) < frac
    out = y.clone()
    out[lost] = float("nan")
    return out


def bench_masked(lines, repeats=9):
    net = tf.grid(10)
    acc = net.first(30)
    x = tf.gaussian_field(net.positions).double()
    y = tf.Observer(net, acc).observe(x)
    lines.append("## lost samples vs every sample: paper's grid (10 x 10, k = 30, T = 50 s, 10 Hz, "
                 f"lam = {LAM:g}), fresh observer per call; {repeats} alternating repeats")
    lines.append(f"{'lost':>6}{'full ms':>9}{'lossy ms':>10}{'ratio':>7}{'| median':>10}{'ratio':>7}"
                 f"{'route':>16}{'error':>9}{'bound':>9}")
    for frac in (0.1, 0.3, 0.5):
        yl = _lose(y, frac)
        full = lambda: tf.reconstruct(tf.Observer(net, acc), y, lam=LAM)
        lossy = lambda: tf.reconstruct(tf.Observer(net, acc), yl, lam=LAM)
        a, b, ma, mb = paired_times(full, lossy, repeats)
        res = lossy()
        err = float((res.x0 - x).norm() / x.norm())
        lines.append(f"{frac:>6.0%}{a * 1e3:>9.0f}{b * 1e3:>10.0f}{b / a:>7.2f}{'|':>4}{mb / ma:>13.2f}"
                     f"{res.info['route']:>16}{err:>9.2%}{float(res.error_bound):>9.1e}")


def bench_schedule(lines, repeats=5):
    base = tf.grid(10)
    acc = base.first(30)
    other = tf.watts_strogatz(base, 0.2, seed=1)
    x = tf.gaussian_field(base.positions).double()
    lines.append("## S switching intervals vs one network (10 x 10 grid and a rewired copy, k = 30, "
                 f"T = 50 s, 10 Hz, lam = {LAM:g}): observer + reconstruction; {repeats} alternating repeats, min and median")
    lines.append(f"{'S':>4}{'kind':>12}{'fixed ms':>10}{'sched ms':>10}{'ratio':>7}{'ratio/S':>9}"
                 f"{'| median':>10}{'ratio/S':>9}{'route':>16}{'bound':>9}")
    y_fixed = tf.Observer(base, acc).observe(x)
    for S in (2, 5, 10):
        times = [50.0 * i / S for i in range(S)]
        for kind in ("alternating", "distinct"):
            nets = ([base, other] * S)[:S] if kind == "alternating" else \
                [base, *(tf.watts_strogatz(base, 0.2, seed=s) for s in range(1, S))]
            sched = tf.switching(nets, times)
            y = tf.Observer(sched, acc).observe(x)
            fixed = lambda: tf.reconstruct(tf.Observer(base, acc, propagator="eigh"), y_fixed, lam=LAM)
            switched = lambda: tf.reconstruct(tf.Observer(sched, acc), y, lam=LAM)
            a, b, ma, mb = paired_times(fixed, switched, repeats)
            res = switched()
            lines.append(f"{S:>4}{kind:>12}{a * 1e3:>10.0f}{b * 1e3:>10.0f}{b / a:>7.2f}"
                         f"{b / a / S:>9.2f}{'|':>4}{mb / ma / S:>15.2f}{res.info['route']:>16}"
                         f"{float(res.error_bound):>9.1e}")


def bench_large(lines):
    net = tf.grid(100)
    acc = net.first(100)
    items = observer_memory([net], 100, 500, resolve_propagator("auto", [net]), torch.float64)
    mib = sum(b for _, b, _ in items) / 2**20
    lines.append("## N = 10^4 (100 x 100 grid, first 100 robots read, T = 50 s, 10 Hz, "
                 f"lam = {LAM:g}) with lost samples")
    n, k, M, mi = net.n, 100, 500, 2**20
    lines.append(f"observer tables: {mib:.1f} MiB; per field the series ({M + 1} x {k} float64, "
                 f"{(M + 1) * k * 8 / mi:.1f} MiB) and CG's 5 states ({5 * n * 8 / mi:.1f} MiB); the "
                 f"preconditioner (rows form) holds 100 blocks of 100 x 100 ({100 ** 3 * 8 / mi:.1f} MiB)")
    lines.append(f"{'lost':>6}{'seconds':>9}{'route':>12}{'CG iters':>10}{'converged':>11}{'bound':>9}")
    obs = tf.Observer(net, acc)
    y = obs.observe(tf.gaussian_field(net.positions).double())
    for frac in (0.1, 0.3):
        yl = _lose(y, frac)
        t0 = time.perf_counter()
        res = tf.reconstruct(obs, yl, lam=LAM)
        dt = time.perf_counter() - t0
        lines.append(f"{frac:>6.0%}{dt:>9.1f}{res.info['route']:>12}{int(res.iterations):>10}"
                     f"{bool(res.converged)!s:>11}{float(res.error_bound):>9.1e}")


SECTIONS = {"masked": bench_masked, "schedule": bench_schedule, "large": bench_large}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", choices=sorted(SECTIONS), action="append")
    ap.add_argument("--out", help="also write the tables to this file")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    lines = [f"torch {torch.__version__}, {torch.get_num_threads()} threads, float64, CPU"]
    for name in args.only or SECTIONS:
        lines.append("")
        SECTIONS[name](lines)
    emit("\n".join(lines), args.out)


if __name__ == "__main__":
    main()
