"""Benchmark: exact Gramian trace and Theorem 1 bounds for chains and grids at N = 1e4, 1e6, 1e8.

    .venv/bin/python scripts/bench_observability.py [--out docs/bench_observability.json]
                                                    [--sizes 1e4 1e6 1e8] [--threads T]

Each (topology, N, operation) runs in a fresh subprocess, so its peak resident memory
(``ru_maxrss``) is its own. ``trace`` is ``gramian_trace(net, net.first(N // 10), T=50)``
(including the validation of the 10 % accessible set); ``bounds`` is ``trace_bounds`` for 100
sensor ratios. Times are medians over repeats; memory is the peak RSS above the process's
RSS before the call (torch's import alone is ~0.3 GB).

Lattice networks build their edge list and positions only on first use, and the analysis
reads only their kind and shape, so ``tf.grid(10**4)`` costs nothing here; materialising the
edges and positions is measured separately (``build`` rows, N <= 1e6).
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def _descriptor(kind: str, n: int):
    """The network; lattices build no edge list until one is asked for (the trace needs none)."""
    import math

    import torchfield as tf

    if kind == "chain":
        return tf.chain(n)
    side = math.isqrt(n)
    assert side * side == n, "grid sizes must be perfect squares"
    return tf.grid(side)


def run_case(kind: str, n: int, op: str, repeats: int, threads: int | None) -> dict:
    """One measurement, in this (fresh) process."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    from torchfield.observability import gramian_trace, trace_bounds

    if op == "build":
        import math

        import torchfield as tf

        net = tf.chain(n) if kind == "chain" else tf.grid(math.isqrt(n))
        base = _rss_bytes()
        t0 = time.perf_counter()
        net.edges, net.positions  # noqa: B018 - materialise the lazy lattice
        times, value = [time.perf_counter() - t0], None
    else:
        net = _descriptor(kind, n)
        if op == "trace":
            acc = torch.arange(n // 10)
            call = lambda: float(gramian_trace(net, acc, 50.0))
        else:
            ks = torch.clamp((torch.linspace(0.01, 1.0, 100) * n).round().long(), 1, n)
            call = lambda: float(trace_bounds(net, ks, 50.0)[1][-1])
        base = _rss_bytes()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            value = call()
            times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
    return {"kind": kind, "n": n, "op": op, "times_s": times, "median_s": statistics.median(times),
            "peak_extra_bytes": max(0, peak - base), "peak_rss_bytes": peak, "value": value,
            "threads": torch.get_num_threads()}


def _repeats(n: int) -> int:
    return 7 if n <= 10**4 else 5 if n <= 10**6 else 1


def _machine() -> dict:
    model = ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next((ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")), "")
    except (OSError, subprocess.CalledProcessError):
        pass
    import os

    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return {"cpu": model, "cores": os.cpu_count(), "memory_gb": round(mem / 2**30, 1),
            "python": platform.python_version()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="docs/bench_observability.json")
    p.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e6, 1e8])
    p.add_argument("--build-max", type=float, default=1e6, help="largest N whose constructor is timed")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--case", nargs=4, metavar=("KIND", "N", "OP", "REPEATS"), help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.case:
        kind, n, op, rep = a.case
        print(json.dumps(run_case(kind, int(float(n)), op, int(rep), a.threads)))
        return

    import torch

    sizes = [int(s) for s in a.sizes]
    cases = [(k, n, op) for n in sizes for k in ("chain", "grid") for op in ("trace", "bounds")]
    cases += [(k, n, "build") for n in sizes if n <= a.build_max for k in ("chain", "grid")]
    rows = []
    print(f"{'topology':8} {'N':>11} {'op':7} {'median s':>10} {'repeats':>7} {'peak extra':>11} {'B/robot':>8}")
    for kind, n, op in cases:
        cmd = [sys.executable, __file__, "--case", kind, str(n), op, str(_repeats(n) if op != "build" else 1)]
        if a.threads:
            cmd += ["--threads", str(a.threads)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            row = {"kind": kind, "n": n, "op": op, "error": res.stderr.strip().splitlines()[-1:]}
            print(f"{kind:8} {n:>11,} {op:7} FAILED {row['error']}")
        else:
            row = json.loads(res.stdout.strip().splitlines()[-1])
            print(f"{kind:8} {n:>11,} {op:7} {row['median_s']:>10.4f} {len(row['times_s']):>7} "
                  f"{row['peak_extra_bytes'] / 2**20:>9.1f} MB {row['peak_extra_bytes'] / n:>8.1f}", flush=True)
        rows.append(row)
    ratios = {}
    for kind in ("chain", "grid"):
        for op in ("trace", "bounds"):
            t = {r["n"]: r["median_s"] for r in rows if r["kind"] == kind and r["op"] == op and "median_s" in r}
            if 10**4 in t and 10**6 in t:
                ratios[f"{kind}_{op}_1e6_over_1e4"] = t[10**6] / t[10**4]
    for key, v in ratios.items():
        print(f"time ratio {key}: {v:.1f}")
    out = {"machine": _machine(), "torch": torch.__version__, "command": " ".join(["python"] + sys.argv),
           "rows": rows, "time_ratios": ratios}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
