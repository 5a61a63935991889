#!/usr/bin/env python
"""Benchmarks of torchfield.structure (docs/structure.md): prints tables, asserts nothing.

    python scripts/bench_structure.py                  # all three tables
    python scripts/bench_structure.py --only gradient  # gradient | calibration | radius
    python scripts/bench_structure.py --out docs/bench_structure.txt

1. The weight gradient dJ/dw against one field gradient dJ/dx0 at the paper's grid (10 x 10,
   first 30 robots read, T = 50 s, 10 Hz) and chain, for B = 1 and 8 fields (the two calls
   alternate, so a loaded machine slows both alike; min and median of 40).
2. Calibration of the 5 x 5 grid from 8 known noiseless fields (weights 1 +- 30 %).
3. The observability radius of chain(N) and grid(N) (first 30 % of the robots read) vs N.
4. The continuum limit: lattice Gramian traces against the heat equation's (a table; the REPORT
   section of ``reproduce_paper.py --structure``).
"""

from __future__ import annotations

import argparse
import sys
import time

import torch
from benchutil import paired_times

import torchfield as tf
from torchfield.structure import calibrate, observability_radius, with_weights


def bench_gradient(lines):
    lines.append("## weight gradient vs field gradient (T = 50 s, 10 Hz, k = 30, float64, eigh); "
                 "40 alternating repeats, min and median")
    lines.append(f"{'network':<14}{'B':>4}{'dJ/dx0 ms':>11}{'dJ/dw ms':>10}{'ratio':>7}"
                 f"{'| median:':>10}{'dJ/dx0':>8}{'dJ/dw':>8}{'ratio':>7}")
    for net in (tf.grid(10), tf.chain(100)):
        obs = tf.Observer(net, net.first(30), T=50.0, rate=10.0)
        for B in (1, 8):
            g = torch.Generator().manual_seed(0)
            x = torch.randn(B, net.n, generator=g, dtype=torch.float64).squeeze(0)
            y = obs.observe(torch.randn(B, net.n, generator=g, dtype=torch.float64).squeeze(0))
            a, b, ma, mb = paired_times(lambda: obs.gradient(x, y), lambda: obs.weight_gradient(x, y))
            lines.append(f"{net.name:<14}{B:>4}{a * 1e3:>11.2f}{b * 1e3:>10.2f}{b / a:>7.2f}"
                         f"{'|':>10}{ma * 1e3:>8.2f}{mb * 1e3:>8.2f}{mb / ma:>7.2f}")


def bench_calibration(lines):
    lines.append("## calibration, grid(5x5), first 5 read, 8 known fields, T = 50 s, 10 Hz")
    net = tf.grid(5)
    g = torch.Generator().manual_seed(0)
    w = 1 + 0.3 * (2 * torch.rand(net.num_edges, generator=g, dtype=torch.float64) - 1)
    x0 = torch.randn(8, net.n, generator=g, dtype=torch.float64)
    y = tf.Observer(with_weights(net, w), net.first(5), T=50.0, rate=10.0).observe(x0)
    t0 = time.perf_counter()
    cal = calibrate(net, net.first(5), y, x0=x0, T=50.0, rate=10.0)
    s = time.perf_counter() - t0
    lines.append(f"seconds {s:.2f}  iterations {cal.iterations}  converged {cal.converged}  "
                 f"max |w - w_true| {float((cal.weights - w).abs().max()):.2e}")


def bench_radius(lines, sizes=(9, 16, 25, 49, 100), restarts=24):
    lines.append(f"## observability radius, first 30 % read, unit weights, {restarts} restarts")
    lines.append(f"{'network':<14}{'N':>5}{'radius':>10}{'kind':>7}{'lower bound':>13}{'seconds':>9}")
    for n in sizes:
        for net in (tf.chain(n), tf.grid(round(n ** 0.5))):
            t0 = time.perf_counter()
            r = observability_radius(net, net.ratio(0.3), restarts=restarts)
            s = time.perf_counter() - t0
            lines.append(f"{net.name:<14}{net.n:>5}{r.radius:>10.4f}{r.kind:>7}{r.lower_bound:>13.3e}{s:>9.1f}")


def continuum(lines):
    import sys as _sys
    from pathlib import Path

    _sys.path.insert(0, str(Path(__file__).resolve().parent))
    from reproduce_paper import _continuum_section, continuum_study

    _continuum_section(lines.append, continuum_study())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", choices=("gradient", "calibration", "radius", "continuum"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--sizes", default="9,16,25,49,100", help="radius: robot counts (comma-separated)")
    ap.add_argument("--restarts", type=int, default=24, help="radius: restarts of the mode search")
    ap.add_argument("--out", help="also write the tables to this file")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    lines = [f"# python scripts/bench_structure.py {' '.join(sys.argv[1:] if argv is None else argv)} "
             f"(torch {torch.__version__}, {a.threads} thread(s))"]
    sizes = tuple(int(v) for v in a.sizes.split(","))
    for name, fn in (("gradient", bench_gradient), ("calibration", bench_calibration),
                     ("radius", lambda ls: bench_radius(ls, sizes, a.restarts)), ("continuum", continuum)):
        if a.only in (None, name):
            fn(lines)
            print("\n".join(lines[-1:]), flush=True)
    text = "\n".join(lines)
    print("\n" + text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
