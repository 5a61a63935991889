#!/usr/bin/env python
"""One gradient of J against its GEMM floor, measured in the same run.

    python scripts/bench_gradient_floor.py                       # grid 32 x 32, k = 102, M + 1 = 501
    python scripts/bench_gradient_floor.py --sides 32,64 --repeats 41 --threads 1,2 \\
        --out docs/bench_gradient_floor

The floor is the two products a gradient cannot avoid on the spectral propagators: the reads
``(k x N) @ (N x (M+1))`` of the forward map and the time sums ``(k x (M+1)) @ ((M+1) x N)`` of
the adjoint (random matrices of those shapes, float64). "public" is ``obs.gradient(x, y, lam)``
(input checks included), "internal" the recursion itself (``Observer._gradient`` on the
internal layout). Each repeat times the three back to back at every thread count of
``--threads`` in turn, so that the thread counts see the same load. ``--passes
serial,threaded`` adds, alternating in the same repeats, the library with its small elementwise
passes on every thread instead of one (``torchfield.propagators.SERIAL_ELEMENTS = 0``). The table gives the
medians, the median of the per-repeat ratios (the machine may be shared: ratios within one
repeat are what is comparable) and the ratio of the fastest times (each call's time when
nothing else held the cores). After each switch of configuration one round runs untimed. ``--out PREFIX`` writes ``PREFIX.txt`` (the table) and
``PREFIX.json`` (every repeat's times).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import torchfield as tf
import torchfield.propagators as propagators

CALLS = ("public", "internal", "floor")


def setup(side: int, ratio: float) -> tuple[dict, dict]:
    """The three calls for a ``side x side`` grid, the first ``ratio`` of its robots read."""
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
    info = {"N": net.n, "k": obs.k, "samples": obs.M + 1, "propagator": obs.propagator_name}
    return runs, info


#: ``--passes``: the library's elementwise passes of a gradient on one thread up to its
#: ``SERIAL_ELEMENTS`` ("serial"), or on every thread ("threaded")
PASSES = {"serial": propagators.SERIAL_ELEMENTS, "threaded": 0}


def measure(side: int, ratio: float, repeats: int, threads: list[int], passes: list[str]) -> list[dict]:
    """One row per thread count and passes; they alternate within every repeat."""
    runs, info = setup(side, ratio)
    configs = [(n, p) for n in threads for p in passes]
    for n, p in configs:
        torch.set_num_threads(n)
        propagators.SERIAL_ELEMENTS = PASSES[p]
        for f in runs.values():
            f()
    t = {c: {k: [] for k in CALLS} for c in configs}
    for _ in range(repeats):
        for c in configs:
            torch.set_num_threads(c[0])
            propagators.SERIAL_ELEMENTS = PASSES[c[1]]
            if len(configs) > 1:  # one round untimed: the first calls after a switch run slow
                for k in CALLS:
                    runs[k]()
            for k in CALLS:
                t0 = time.perf_counter()
                runs[k]()
                t[c][k].append(time.perf_counter() - t0)
    propagators.SERIAL_ELEMENTS = PASSES["serial"]
    rows = []
    for (n, p), tn in t.items():
        per_repeat = lambda k: statistics.median(a / b for a, b in zip(tn[k], tn["floor"]))
        fastest = lambda k: min(tn[k]) / min(tn["floor"])
        rows.append({**info, "threads": n, "passes": p,
                     **{f"{k}_ms": 1e3 * statistics.median(v) for k, v in tn.items()},
                     **{f"{k}_min_ms": 1e3 * min(v) for k, v in tn.items()},
                     "public_ratio": per_repeat("public"), "internal_ratio": per_repeat("internal"),
                     "public_min_ratio": fastest("public"),
                     "internal_min_ratio": fastest("internal"),
                     "times_s": tn})
    return rows


HEADER = ("| N | k | M+1 | propagator | threads | passes | gradient (public) | recursion (internal) | "
          "GEMM floor | public / floor | internal / floor | fastest: public / floor | "
          "fastest: internal / floor |\n"
          "|---:|---:|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|")


def line(r: dict) -> str:
    return (f"| {r['N']} | {r['k']} | {r['samples']} | {r['propagator']} | {r['threads']} | {r['passes']} | "
            f"{r['public_ms']:.2f} ms | {r['internal_ms']:.2f} ms | {r['floor_ms']:.2f} ms | "
            f"{r['public_ratio']:.2f} | {r['internal_ratio']:.2f} | {r['public_min_ratio']:.2f} | "
            f"{r['internal_min_ratio']:.2f} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sides", default="32", help="grid sides (N = side^2)")
    ap.add_argument("--ratio", type=float, default=0.1, help="fraction of robots read (the first)")
    ap.add_argument("--repeats", type=int, default=41)
    ap.add_argument("--threads", default="1",
                    help="torch intra-op thread counts, comma-separated (alternated per repeat)")
    ap.add_argument("--passes", default="serial",
                    help="'serial' (the library's), 'threaded' (every elementwise pass on every "
                         "thread) or both, comma-separated (alternated per repeat)")
    ap.add_argument("--out", default=None, help="write PREFIX.txt and PREFIX.json")
    a = ap.parse_args(argv)
    threads = [int(s) for s in a.threads.split(",")]
    passes = a.passes.split(",")
    if not threads or min(threads) < 1 or a.repeats < 1:
        ap.error(f"--threads needs counts >= 1 and --repeats >= 1, got {a.threads!r}, {a.repeats}")
    if not set(passes) <= set(PASSES):
        ap.error(f"--passes takes {', '.join(PASSES)} (comma-separated), got {a.passes!r}")
    load0 = os.getloadavg()
    head = (f"# torch {torch.__version__}, {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores, thread(s) {a.threads}, passes {a.passes}, {a.repeats} alternating repeats, "
            f"load average at start {load0[0]:.1f}")
    print(head)
    print(HEADER)
    rows = []
    for side in (int(s) for s in a.sides.split(",")):
        for r in measure(side, a.ratio, a.repeats, threads, passes):
            rows.append(r)
            print(line(r), flush=True)
    load1 = os.getloadavg()
    tail = f"# load average at end {load1[0]:.1f}"
    print(tail)
    if a.out:
        out = Path(a.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".txt").write_text("\n".join([head, HEADER, *map(line, rows), tail]) + "\n")
        meta = {"command": "python scripts/bench_gradient_floor.py " + " ".join(sys.argv[1:] if argv is None else argv),
                "torch": torch.__version__, "cores": os.cpu_count(),
                "load_average_start": load0, "load_average_end": load1}
        out.with_suffix(".json").write_text(json.dumps({**meta, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
