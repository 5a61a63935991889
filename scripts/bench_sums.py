"""Benchmark of the forward and adjoint time sums (SPEC §2-§3) against the sweeps.

Forward: ``y_m = C exp(-L t_m) x0`` (``Observer.forward``). Adjoint: ``sum_m w_m exp(-L t_m)
C^T y_m`` (``Observer.data_rhs``; ``adjoint_state`` is the same with unit weights). Old: the
sweeps in blocks of samples (a transform per sample). New: the propagator's closed-form
time sums, ``time_reads`` and ``weighted_time_sum`` (every sample at once in a few GEMMs; for
grids whose sensors fill a few rows or columns, the separable route of
``LatticePropagator``). Then ``tf.reconstruct(obs, y, lam=1e-3, method="direct")``, whose
right-hand side and diagnostics (J, the gradient norm) take both, old against new.

The paper's horizon (T = 50 s at 10 Hz, M = 500) on grid(50) (N = 2500, ``auto`` -> the DCT
propagator) with k = 250 accessible robots: the first 250 (5 whole rows), every 10th
(``arange(0, 2500, 10)``: 5 whole columns) or 250 at random (the general route), B = 1, 16
and 256 fields, float64, one thread.
Times are medians of ``--repeats`` runs after one warm-up; the relative difference is
``max |new - old| / max |old|``.

    python scripts/bench_sums.py                    # full run (~15 min: the old sweeps at B = 256)
    python scripts/bench_sums.py --batches 1 16 --no-reconstruct   # without the slow rows
"""

from __future__ import annotations

import argparse
import contextlib

import torch
from benchutil import median_time

import torchfield as tf
import torchfield.propagators as tp

ROUTES = ("time_reads", "weighted_time_sum")


@contextlib.contextmanager
def sweep_only():
    """The closed-form time sums return None on every propagator class: the sweeps run."""
    saved = {(c, name): vars(c)[name] for c in vars(tp).values()
             if isinstance(c, type) and issubclass(c, tp.Propagator)
             for name in ROUTES if name in vars(c)}
    try:
        for c, name in saved:
            setattr(c, name, lambda self, *args: None)
        yield
    finally:
        for (c, name), f in saved.items():
            setattr(c, name, f)


def old(fn):
    def run():
        with sweep_only():
            return fn()
    return run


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
    sets = {f"first {k} (rows)": torch.arange(k), f"every 10th ({k})": torch.arange(0, n, 10),
            f"{k} at random": net.random(k, seed=0)}
    print(f"grid({args.side}), N = {n}, T = 50 s, rate = 10 Hz, float64, 1 thread, "
          f"median of {args.repeats}")
    observers = {name: tf.Observer(net, acc) for name, acc in sets.items()}  # the DCT propagator
    for title, make, call in (
            ("Observer.forward (G, B, N) -> (G, B, M+1, k)",
             lambda obs, B, gen: torch.randn(1, B, n, dtype=torch.float64, generator=gen),
             lambda obs, v: obs.forward(v)),
            ("Observer.data_rhs (G, B, M+1, k) -> (G, B, N)",
             lambda obs, B, gen: torch.randn(1, B, obs.M + 1, obs.k, dtype=torch.float64, generator=gen),
             lambda obs, v: obs._data_rhs(v))):  # (no memo)
        print("\n" + title)
        head = (f"{'accessible set':<22} {'route':<12} {'B':>4} {'old s':>9} {'new s':>9} "
                f"{'old/new':>8} {'max rel diff':>13}")
        print(head)
        print("-" * len(head))
        for name, obs in observers.items():
            lines = getattr(obs.propagator, "_lines", None)
            route = f"lines/{lines.axis}" if lines is not None else "modal"
            gen = torch.Generator().manual_seed(0)
            for B in args.batches:
                v = make(obs, B, gen)
                with torch.no_grad():
                    t_old, a = median_time(old(lambda: call(obs, v)), args.repeats)
                    t_new, b = median_time(lambda: call(obs, v), args.repeats)
                print(f"{name:<22} {route:<12} {B:>4} {t_old:>9.4f} {t_new:>9.4f} "
                      f"{t_old / t_new:>8.1f} {rel(b, a):>13.2e}", flush=True)
                del a, b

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
        t_old, r_old = median_time(old(run), args.repeats)
        t_new, r_new = median_time(run, args.repeats)
        print(f"{name:<22} {B:>4} {t_old:>9.3f} {t_new:>9.3f} {t_old / t_new:>8.1f} "
              f"{rel(r_new.x0, r_old.x0):>16.2e} {rel(r_new.objective, r_old.objective):>15.2e}",
              flush=True)


if __name__ == "__main__":
    main()
