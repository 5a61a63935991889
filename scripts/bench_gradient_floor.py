#!/usr/bin/env python
"""One gradient of J against its GEMM floor, measured in the same run.

    python scripts/bench_gradient_floor.py                       # grid 32 x 32, k = 102, M + 1 = 501
    python scripts/bench_gradient_floor.py --sides 32,64 --repeats 61 --threads 1

The floor is the two products a gradient cannot avoid on the spectral propagators: the reads
``(k x N) @ (N x (M+1))`` of the forward map and the time sums ``(k x (M+1)) @ ((M+1) x N)`` of
the adjoint (random matrices of those shapes, float64). "public" is ``obs.gradient(x, y, lam)``
(input checks included), "internal" the recursion itself (``Observer._gradient`` on the
internal layout). Each repeat times the three back to back; the table gives the medians and
the median of the per-repeat ratios (the machine is shared: ratios within one repeat are what
is comparable).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import torchfield as tf


def measure(side: int, ratio: float, repeats: int) -> dict:
    net = tf.grid(side)
    obs = tf.Observer(net, net.ratio(ratio), T=50.0, rate=10.0)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(net.n, generator=g, dtype=torch.float64)
    y = obs.observe(torch.randn(net.n, generator=g, dtype=torch.float64))
    x3, y3 = x[None, None], y[None, None]
    p3 = torch.zeros_like(x3)
    A = torch.randn(obs.k, net.n, generator=g, dtype=torch.float64)
    B = torch.randn(net.n, obs.M + 1, generator=g, dtype=torch.float64)
    Yt = torch.randn(obs.k, obs.M + 1, generator=g, dtype=torch.float64)
    E = torch.randn(obs.M + 1, net.n, generator=g, dtype=torch.float64)
    runs = {"public": lambda: obs.gradient(x, y, 1e-6),
            "internal": lambda: obs._gradient(x3, y3, 1e-6, p3),
            "floor": lambda: (A @ B, Yt @ E)}
    for f in runs.values():
        f()
    t = {k: [] for k in runs}
    for _ in range(repeats):
        for k, f in runs.items():
            t0 = time.perf_counter()
            f()
            t[k].append(time.perf_counter() - t0)
    ratio_of = lambda k: statistics.median(a / b for a, b in zip(t[k], t["floor"]))
    return {"N": net.n, "k": obs.k, "samples": obs.M + 1, "propagator": obs.propagator_name,
            **{f"{k}_ms": 1e3 * statistics.median(v) for k, v in t.items()},
            "public_ratio": ratio_of("public"), "internal_ratio": ratio_of("internal")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sides", default="32", help="grid sides (N = side^2)")
    ap.add_argument("--ratio", type=float, default=0.1, help="fraction of robots read (the first)")
    ap.add_argument("--repeats", type=int, default=41)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    print(f"# torch {torch.__version__}, {platform.processor() or platform.machine()}, "
          f"{a.threads} thread(s), {a.repeats} alternating repeats")
    print("| N | k | M+1 | propagator | gradient (public) | recursion (internal) | GEMM floor | "
          "public / floor | internal / floor |")
    print("|---:|---:|---:|---|---:|---:|---:|---:|---:|")
    for side in (int(s) for s in a.sides.split(",")):
        r = measure(side, a.ratio, a.repeats)
        print(f"| {r['N']} | {r['k']} | {r['samples']} | {r['propagator']} | {r['public_ms']:.2f} ms | "
              f"{r['internal_ms']:.2f} ms | {r['floor_ms']:.2f} ms | {r['public_ratio']:.2f} | "
              f"{r['internal_ratio']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
