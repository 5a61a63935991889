"""The certificate at the extremes: ``error_bound`` and ``converged`` against the exact
minimiser (60-digit mpmath, ``torchfield.reference``) for stiff links and extreme data scales.

    python scripts/bench_certificate.py

Table 1: a path of 4 robots with link weights [1, w, 1], robot 0 read, T = 5 s at 10 Hz,
lam = 1e-6, ``method="auto"`` (eigh): as w grows the eigendecomposition's absolute error
eps ||L|| moves x* more and more, and the bound says so.
Table 2: the 5 x 5 grid, the first 8 robots read, T = 5 s, the Gaussian field's series scaled
by s: the solve is scale-invariant.
Table 3: random geometric graphs at the app's defaults: the propagator term e_P and the bound.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

import torchfield as tf
from torchfield.reference import exact_minimiser


def _dist(x, xstar):
    s = np.abs(xstar).max()
    return np.linalg.norm((x - xstar) / s) / np.linalg.norm(xstar / s)


def stiff_rows():
    rows = []
    for w in (1.0, 1e4, 1e8, 1e10, 1e12, 1e14):
        net = tf.from_edges([(0, 1), (1, 2), (2, 3)], 4, weights=[1.0, w, 1.0])
        obs = tf.Observer(net, [0], T=5.0)
        y = obs.observe(torch.tensor([1.0, -0.5, 0.25, 2.0], dtype=torch.float64))
        xstar = exact_minimiser(net.dense_laplacian().numpy(), [0], 5.0, 10.0, y.numpy(), 1e-6)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tf.AccuracyWarning)
            res = tf.reconstruct(obs, y, 1e-6)
        rows.append((f"{w:.0e}", _dist(res.x0.numpy(), xstar), float(res.error_bound),
                     bool(res.converged)))
    return rows


def scale_rows():
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(8), T=5.0)
    y = obs.observe(tf.gaussian_field(net.positions))
    xstar = exact_minimiser(net.dense_laplacian().numpy(), obs.accessible.tolist(), 5.0, 10.0,
                            y.numpy(), 1e-6)
    rows = []
    for s in (1e-300, 1e-160, 1.0, 1e160, 1e300):
        for method in ("auto", "cg"):
            res = tf.reconstruct(obs, y * s, 1e-6, method=method)
            rows.append((f"{s:.0e}", method, _dist(res.x0.numpy() / s, xstar),
                         float(res.error_bound), bool(res.converged)))
    return rows


def rgg_rows():
    """What the eigensolver term costs on general graphs: random geometric graphs, the first
    10 % read, T = 50 s, lam = 1e-6 (the app's defaults), ``auto`` (eigh, modal form)."""
    rows = []
    for n, r in ((100, 0.2), (400, 0.1), (1000, 0.06)):
        net = tf.random_geometric(n, r, seed=1)
        obs = tf.Observer(net, torch.arange(n // 10), T=50.0)
        res = tf.reconstruct(obs, obs.observe(tf.gaussian_field(net.positions)), 1e-6)
        rows.append((n, obs.propagator.product_error(50.0), float(res.error_bound),
                     bool(res.converged)))
    return rows


def main():
    print("stiff links: path [1, w, 1], robot 0 read, T = 5 s, lam = 1e-6, auto")
    print(f"| {'w':>6} | {'distance to x*':>14} | {'error_bound':>11} | converged |")
    print("|---:|---:|---:|---|")
    for w, d, b, c in stiff_rows():
        print(f"| {w:>6} | {d:14.2e} | {b:11.2e} | {c} |")
    print()
    print("data scale: grid 5 x 5, first 8 read, T = 5 s, lam = 1e-6")
    print(f"| {'scale':>6} | method | {'distance to x*':>14} | {'error_bound':>11} | converged |")
    print("|---:|---|---:|---:|---|")
    for s, m, d, b, c in scale_rows():
        print(f"| {s:>6} | {m} | {d:14.2e} | {b:11.2e} | {c} |")
    print()
    print("random geometric graphs: first 10 % read, T = 50 s, lam = 1e-6, auto (eigh)")
    print("|    N | product_error e_P | error_bound | converged |")
    print("|---:|---:|---:|---|")
    for n, e, b, c in rgg_rows():
        print(f"| {n:>4} | {e:17.2e} | {b:11.2e} | {c} |")


if __name__ == "__main__":
    main()
