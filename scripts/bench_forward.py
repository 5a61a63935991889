"""Benchmark of the forward map ``y_m = C exp(-L t_m) x0`` (SPEC §2, ``Observer.forward``).

Old: the forward sweep in blocks of samples (``Propagator.forward_block``: a read, i.e. a
transform, per sample). New: the propagator's ``time_reads`` (every sample at once in a few
GEMMs, the transpose of ``weighted_time_sum``; for grids whose sensors fill a few rows or
columns, the separable route of ``LatticePropagator``). Then ``tf.reconstruct(obs, y,
lam=1e-3, method="direct")``, whose diagnostics (J, the gradient norm) take a forward and an
adjoint sweep, with ``time_reads`` forced off ("old") and on ("new").

The paper's horizon (T = 50 s at 10 Hz, M = 500) on grid(50) (N = 2500, ``auto`` -> the DCT
propagator) with k = 250 accessible robots, either the first 250 (5 whole rows) or every 10th
(``arange(0, 2500, 10)``: 5 whole columns), B = 1, 16 and 256 fields, float64, one thread.
Times are medians of ``--repeats`` runs after one warm-up; the relative difference is
``max |new - old| / max |old|``.

    python scripts/bench_forward.py                    # full run (~15 min: the old sweep at B = 256)
    python scripts/bench_forward.py --batches 1 16 --no-reconstruct   # without the slow rows
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

import torch

import torchfield as tf
import torchfield.propagators as tp


def median_time(fn, repeats: int):
    out = fn()  # warm-up (allocator, FFT plans, cached operators)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


@contextlib.contextmanager
def sweep_only():
    """``time_reads`` returns None on every propagator class: Observer.forward runs the sweep."""
    classes = [c for c in vars(tp).values()
               if isinstance(c, type) and issubclass(c, tp.Propagator) and "time_reads" in vars(c)]
    saved = {c: vars(c)["time_reads"] for c in classes}
    try:
        for c in classes:
            c.time_reads = lambda self, s, M: None
        yield
    finally:
        for c, f in saved.items():
            c.time_reads = f


def old_forward(obs, x3):
    with sweep_only():
        return obs.forward(x3)


def rel(a, b) -> float:
    return float((a - b).abs().max() / b.abs().max())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=50, help="grid side l (N = l^2)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--reconstruct-batch", type=int, default=256)
    ap.add_argument("--no-reconstruct", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)

    net = tf.grid(args.side)
    n, k = net.n, net.n // 10
    sets = {f"first {k} (rows)": torch.arange(k), f"every 10th ({k})": torch.arange(0, n, 10)}
    print(f"grid({args.side}), N = {n}, T = 50 s, rate = 10 Hz, float64, 1 thread, "
          f"median of {args.repeats}")
    print("\nObserver.forward (G, B, N) -> (G, B, M+1, k)")
    head = (f"{'accessible set':<22} {'route':<12} {'B':>4} {'old s':>9} {'new s':>9} "
            f"{'old/new':>8} {'max rel diff':>13}")
    print(head)
    print("-" * len(head))
    observers = {}
    for name, acc in sets.items():
        obs = observers[name] = tf.Observer(net, acc)  # auto: the DCT propagator at this N
        lines = getattr(obs.propagator, "_lines", None)
        route = f"lines/{lines.axis}" if lines is not None else "modal"
        gen = torch.Generator().manual_seed(0)
        for B in args.batches:
            x3 = torch.randn(1, B, n, dtype=torch.float64, generator=gen)
            with torch.no_grad():
                t_old, y_old = median_time(lambda: old_forward(obs, x3), args.repeats)
                t_new, y_new = median_time(lambda: obs.forward(x3), args.repeats)
            print(f"{name:<22} {route:<12} {B:>4} {t_old:>9.4f} {t_new:>9.4f} "
                  f"{t_old / t_new:>8.1f} {rel(y_new, y_old):>13.2e}", flush=True)
            del y_old, y_new

    if args.no_reconstruct:
        return
    B = args.reconstruct_batch
    print(f"\ntf.reconstruct(obs, y, lam=1e-3, method='direct'), B = {B} Gaussian-bump fields")
    head = (f"{'accessible set':<22} {'B':>4} {'old s':>9} {'new s':>9} {'old/new':>8} "
            f"{'x0 max rel diff':>16} {'J max rel diff':>15}")
    print(head)
    print("-" * len(head))
    gen = torch.Generator().manual_seed(1)
    pos = net.positions
    centres = 0.2 + 0.6 * torch.rand(B, 2, dtype=torch.float64, generator=gen)
    x_true = torch.stack([tf.gaussian_field(pos, center=tuple(c.tolist())) for c in centres])
    for name, obs in observers.items():
        y = obs.observe(x_true)
        run = lambda: tf.reconstruct(obs, y, lam=1e-3, method="direct")
        with sweep_only():
            t_old, r_old = median_time(run, args.repeats)
        t_new, r_new = median_time(run, args.repeats)
        print(f"{name:<22} {B:>4} {t_old:>9.3f} {t_new:>9.3f} {t_old / t_new:>8.1f} "
              f"{rel(r_new.x0, r_old.x0):>16.2e} {rel(r_new.objective, r_old.objective):>15.2e}",
              flush=True)


if __name__ == "__main__":
    main()
