"""Benchmark of the core estimator (issue: core estimator, "Speed").

Prints three tables and writes them as JSON (default docs/bench_core.json):

1. one gradient of J by the hand-written adjoint vs autograd through the same (blocked)
   forward sweep, and vs autograd through a per-sample forward (block size 1), per propagator, for grids and chains of N = 100, 1024, 4096, 16384 robots,
   B = 1 and 64 fields, k = 30 accessible robots, T = 50 s at 10 Hz (M = 500);
2. peak memory of one gradient with M = 501 vs M = 5001 samples, hand adjoint vs autograd
   (each case in a fresh subprocess: peak RSS above the RSS after set-up);
3. the time to reconstruct B = 1 vs B = 1024 Gaussian-bump fields on the paper's case
   (grid 10x10, k = 30, lam = 1e-6) with cg (both operators) and direct.

Times are medians over repeats (the machine is shared); compare ratios within one run.

    python scripts/bench_core.py              # full run (several minutes on 2 cores)
    python scripts/bench_core.py --quick      # small sizes only, for a smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

import torch

import torchfield as tf


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up (allocator, FFT plans)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def make_net(kind: str, n: int):
    if kind == "grid":
        side = int(round(n**0.5))
        return tf.grid(side)
    return tf.chain(n)


# Above these sizes a propagator's set-up or per-step cost makes one gradient take minutes.
LIMITS = {"expm": 1024, "eigh": 4096, "spectral": 10**9, "rk4": 100}


def gradient_table(sizes, batches, props, kinds=("grid", "chain")):
    rows = []
    for kind in kinds:
        for n in sizes:
            net = make_net(kind, n)
            for prop in props:
                if n > LIMITS[prop]:
                    continue
                t0 = time.perf_counter()
                obs = tf.Observer(net, net.first(30), T=50.0, rate=10.0, propagator=prop)
                setup = time.perf_counter() - t0
                for B in batches:
                    if prop == "rk4" and B > 1:
                        continue  # ~20 s per gradient already at B = 1 (118 sub-steps per sample)
                    x = torch.randn(B, net.n, dtype=torch.float64)
                    y = obs.observe(torch.randn(B, net.n, dtype=torch.float64))
                    reps = 5 if n * B <= 4096 * 64 and prop != "rk4" else 1

                    def hand():
                        obs.gradient(x, y, 1e-6)

                    def auto():
                        xa = x.clone().requires_grad_(True)
                        obs.objective(xa, y, 1e-6, adjoint=False).sum().backward()

                    def auto_per_step():
                        # The textbook forward: one propagation per sample, each taped.
                        P = obs.propagator
                        P.block_size = lambda B: 1
                        try:
                            auto()
                        finally:
                            del P.block_size

                    th, ta = median_time(hand, reps), median_time(auto, reps)
                    # rk4 has no blocked form: its forward is already per sample.
                    ts = ta if prop == "rk4" else median_time(auto_per_step, max(1, reps // 2))
                    rows.append(dict(network=kind, N=net.n, B=B, propagator=obs.propagator_name,
                                     setup_s=setup, hand_s=th, autograd_s=ta, autograd_per_step_s=ts,
                                     speedup=ta / th, speedup_per_step=ts / th))
                    print(f"{kind:5s} N={net.n:6d} B={B:3d} {obs.propagator_name:8s} "
                          f"hand {th * 1e3:9.1f} ms  autograd {ta * 1e3:9.1f} ms (x{ta / th:5.2f})  "
                          f"autograd per-step {ts * 1e3:9.1f} ms (x{ts / th:5.2f})", flush=True)
    return rows


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def memory_case(M: int, mode: str, n_side: int = 64, B: int = 16) -> dict:
    """Run in a subprocess: peak RSS of one gradient above the RSS after set-up."""
    net = tf.grid(n_side)
    obs = tf.Observer(net, net.first(30), T=M / 10.0, rate=10.0, propagator="spectral")
    x = torch.randn(B, net.n, dtype=torch.float64)
    y = obs.observe(torch.randn(B, net.n, dtype=torch.float64))
    base = _rss_mb()
    if mode == "hand":
        obs.gradient(x, y, 1e-6)
    else:
        xa = x.clone().requires_grad_(True)
        obs.objective(xa, y, 1e-6, adjoint=False).sum().backward()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return dict(M=M + 1, mode=mode, N=net.n, B=B, extra_peak_MB=peak - base,
                data_MB=y.numel() * 8 / 2**20)


def memory_table():
    rows = []
    for M in (500, 5000):
        for mode in ("hand", "autograd"):
            out = subprocess.run([sys.executable, __file__, "--memory-case", str(M), mode],
                                 capture_output=True, text=True, check=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(f"M+1={row['M']:5d} {mode:8s} N={row['N']} B={row['B']}: peak above set-up "
                  f"{row['extra_peak_MB']:8.1f} MB (the series y itself: {row['data_MB']:.1f} MB)",
                  flush=True)
    return rows


def batch_table(batches=(1, 1024), methods=("cg", "cg-sweep", "direct")):
    torch.manual_seed(0)
    net = tf.grid(10)
    obs = tf.Observer(net, net.first(30))
    rows = []
    chosen = {"cg": ("cg", {}), "cg-sweep": ("cg", {"operator": "sweep"}), "direct": ("direct", {})}
    for method, opts in [chosen[m] for m in methods]:
        for B in batches:
            centers = torch.rand(B, 2, dtype=torch.float64) * 0.5 + 0.25
            x = torch.stack([tf.gaussian_field(net.positions, center=c) for c in centers])
            y = obs.observe(x)
            reps = 3 if (B == 1 or opts.get("operator") != "sweep") else 1
            res = {}

            def run():
                res["r"] = tf.reconstruct(obs, y, 1e-6, method=method, **opts)

            t = median_time(run, reps) if reps > 1 else (run(), res["r"].seconds)[1]
            r = res["r"]
            label = method + (f"[{r.info['operator']}]" if method == "cg" else "")
            rows.append(dict(method=label, B=B, seconds=t, max_iterations=int(r.iterations.max()),
                             mean_rel_error=float(r.relative_error(x).mean())))
            print(f"{label:12s} B={B:5d}: {t:8.3f} s  (max iterations {int(r.iterations.max())}, "
                  f"mean rel. error {float(r.relative_error(x).mean()):.4f})", flush=True)
    for label in sorted({r["method"] for r in rows}):
        t = {r["B"]: r["seconds"] for r in rows if r["method"] == label}
        if len(t) == 2:
            print(f"{label:12s} time(B={max(t)}) / time(B={min(t)}) = {t[max(t)] / t[min(t)]:.1f}")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/bench_core.json")
    ap.add_argument("--quick", action="store_true", help="N = 100 and 1024 only, no memory/batch runs")
    ap.add_argument("--sections", default="gradient,memory,batch",
                    help="comma-separated subset of gradient,memory,batch")
    ap.add_argument("--kinds", default="grid,chain", help="topologies of the gradient table")
    ap.add_argument("--sizes", default=None, help="comma-separated N of the gradient table")
    ap.add_argument("--props", default="eigh,spectral,expm,rk4", help="propagators of the gradient table")
    ap.add_argument("--batch-methods", default="cg,cg-sweep,direct", help="subset of cg,cg-sweep,direct")
    ap.add_argument("--memory-case", nargs=2, metavar=("M", "MODE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_case:
        print(json.dumps(memory_case(int(args.memory_case[0]), args.memory_case[1])))
        return
    machine = dict(platform=platform.platform(), processor=platform.processor(),
                   cpus=os.cpu_count(), torch=torch.__version__, threads=torch.get_num_threads())
    print("machine:", machine)
    sections = set(args.sections.split(","))
    sizes = (100, 1024) if args.quick else (100, 1024, 4096, 16384)
    if args.sizes:
        sizes = tuple(int(n) for n in args.sizes.split(","))
    grads = mem = batch = []
    if "gradient" in sections:
        print("\n## gradient: hand adjoint vs autograd (k = 30, M + 1 = 501)")
        grads = gradient_table(sizes, (1, 64), args.props.split(","), args.kinds.split(","))
    if not args.quick and "memory" in sections:
        print("\n## peak memory of one gradient (grid 64x64, spectral, B = 16)")
        mem = memory_table()
    if not args.quick and "batch" in sections:
        print("\n## reconstruction, paper's case, B = 1 vs 1024")
        batch = batch_table(methods=args.batch_methods.split(","))
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(dict(machine=machine, gradient=grads, memory=mem, batch=batch), f, indent=1)
    print("\nwrote", args.out)


if __name__ == "__main__":
    main()
