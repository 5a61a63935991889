"""Benchmark of the data term ``b0 = sum_m w_m exp(-L t_m) C^T y_m`` (SPEC §3, ``Observer.data_rhs``).

Old: one adjoint sweep (``obs.adjoint(obs.weighted(y))``, a scatter into modal coordinates per
sample). New: the propagator's ``weighted_time_sum`` (a few GEMMs; for grids whose sensors
fill a few rows or columns, the separable route of ``LatticePropagator``), then ``decode``.

The paper's horizon (T = 50 s at 10 Hz, M = 500) on grid(50) (N = 2500, ``auto`` -> the DCT
propagator) with k = 250 accessible robots, either the first 250 (5 whole rows) or every 10th
(``arange(0, 2500, 10)``: 5 whole columns), B = 1, 16 and 256 fields, float64, one thread.
Times are medians of ``--repeats`` runs after one warm-up; the relative difference is
``max |new - old| / max |old|``.

    python scripts/bench_rhs.py                 # full run (~10 min: the old sweep at B = 256)
    python scripts/bench_rhs.py --batches 1 16  # without the slow rows
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

import torchfield as tf


def median_time(fn, repeats: int):
    out = fn()  # warm-up (allocator, FFT plans, cached operators)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=50, help="grid side l (N = l^2)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)

    net = tf.grid(args.side)
    n, k = net.n, net.n // 10
    sets = {f"first {k} (rows)": torch.arange(k), f"every 10th ({k})": torch.arange(0, n, 10)}
    print(f"grid({args.side}), N = {n}, T = 50 s, rate = 10 Hz, float64, 1 thread, "
          f"median of {args.repeats}")
    head = f"{'accessible set':<22} {'route':<16} {'B':>4} {'old s':>9} {'new s':>9} {'old/new':>8} {'max rel diff':>13}"
    print(head)
    print("-" * len(head))
    for name, acc in sets.items():
        obs = tf.Observer(net, acc)  # auto: the DCT propagator at this N
        P = obs.propagator
        lines = getattr(P, "_lines", None)
        route = f"lines/{lines.axis}" if lines is not None else "modal"
        gen = torch.Generator().manual_seed(0)
        for B in args.batches:
            y3 = torch.randn(1, B, obs.M + 1, obs.k, dtype=torch.float64, generator=gen)
            t_old, b_old = median_time(lambda: obs.adjoint(obs.weighted(y3)), args.repeats)
            t_new, b_new = median_time(lambda: obs._data_rhs(y3), args.repeats)  # no memo
            diff = float((b_new - b_old).abs().max() / b_old.abs().max())
            print(f"{name:<22} {route:<16} {B:>4} {t_old:>9.4f} {t_new:>9.4f} "
                  f"{t_old / t_new:>8.1f} {diff:>13.2e}", flush=True)


if __name__ == "__main__":
    main()
