"""Long records against the certificate: sums over 1e4-1e5 samples, checked in long double.

Two tables. First, one product over K positive, decaying terms (as the time sums are): its
error in units of float64's eps for ``torch.matmul`` and for :func:`torchfield.blocksum.
sample_matmul` (blocks of 256 samples beyond 512, then a cascade). Second, reconstructions of chains read
for a long time, the true relative error (to x* from long-double sums on the chain's analytic
spectrum and basis) against ``error_bound``; ``--plain`` runs them with one ``torch.matmul``
per sum instead of the blocks, to show what the blocks are for.

    python scripts/check_long_sums.py
    python scripts/check_long_sums.py --plain
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

import torchfield as tf
from torchfield.blocksum import sample_matmul
from torchfield.normal import samples
from torchfield.propagators import modal

# the long-double reference the tests check the same cases against
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from dense_reference import chain_minimiser

EPS = np.finfo(np.float64).eps


def _product_errors(Ks):
    print("| K | torch.matmul (eps) | sample_matmul (eps) |")
    print("|---:|---:|---:|")
    g = torch.Generator().manual_seed(0)
    for K in Ks:
        A = torch.rand(4, K, generator=g, dtype=torch.float64) * torch.exp(-torch.arange(K) / K)
        B = torch.rand(K, 4, generator=g, dtype=torch.float64)
        exact = A.numpy().astype(np.longdouble) @ B.numpy().astype(np.longdouble)
        err = lambda C: float(np.abs(C.numpy() - exact).max() / np.abs(exact).max() / EPS)
        print(f"| {K} | {err(A @ B):.1f} | {err(sample_matmul(A, B)):.1f} |")


def _cases():
    """(label, observer, per-robot times) of long records on chains."""
    for n, acc, rate, T in ((3, [0], 1000.0, 100.0), (4, [0, 3], 500.0, 200.0)):
        obs = tf.Observer(tf.chain(n), acc, T=T, rate=rate)
        t = np.arange(obs.M + 1) / rate
        yield f"chain({n}) read at {acc}, {rate:g} Hz for {T:g} s", obs, [t] * len(acc)
    times = [np.arange(20001) / 250.0, np.arange(1, 12001) / 150.0 + 1e-4]
    yield "chain(4), per-robot: 20 001 samples at 250 Hz, 12 000 at 150 Hz", \
        tf.Observer(tf.chain(4), [0, 3], times=times), times


def _certificates(lams):
    print("| case | lam | error_bound | true error | holds |")
    print("|---|---:|---:|---:|---|")
    rng = np.random.default_rng(1)
    for label, obs, times in _cases():
        y = obs.observe(torch.from_numpy(1.0 + 0.01 * rng.standard_normal(obs.n)))
        noise = torch.from_numpy(rng.standard_normal(tuple(y.shape)))
        y = torch.where(torch.isnan(y), y, y + 0.3 * noise)
        grid = obs.times.numpy()
        rows = [y[np.searchsorted(grid, t), a].numpy() for a, t in enumerate(times)]
        for lam in lams:
            xs = chain_minimiser(obs.n, obs.accessible.tolist(), times, rows, lam)
            res = tf.reconstruct(obs, y, lam=lam)
            err = float(np.linalg.norm(res.x0.numpy() - xs) / np.linalg.norm(xs))
            bound = float(res.error_bound)
            print(f"| {label} | {lam:g} | {bound:.2e} | {err:.2e} | {'yes' if err <= bound else 'NO'} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plain", action="store_true",
                    help="one torch.matmul per sum (no blocks) in the reconstructions")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    _product_errors((1_000, 10_000, 100_000))
    print()
    if args.plain:  # what the certificate met before the blocks
        samples.sample_matmul = modal.sample_matmul = torch.matmul
    _certificates((50.0, 200.0, 1000.0))


if __name__ == "__main__":
    main()
