"""Benchmark of the core estimator (issue: core estimator, "Speed").

Prints three tables and writes them as JSON (default docs/bench_core.json):

1. one gradient of J by the hand-written adjoint recursion (``obs.gradient``, SPEC §3) vs
   autograd through the same (blocked) forward sweep, and vs autograd through a per-sample
   forward (block size 1), per propagator, for grids and chains of N = 100, 1024, 4096,
   16384 robots, B = 1 and 64 fields, k = 30 accessible robots, T = 50 s at 10 Hz
   (M = 500); where the Gramian is closed-form, also the Gramian form
   (``operator="gramian"``: one data sweep and one product with the cached Gramian, whose
   one-off formation is reported as ``gramian_first_call_s``);
2. peak memory of one gradient with M = 501 vs M = 5001 samples, hand adjoint vs autograd
   (each case in a fresh subprocess: peak RSS above the RSS after set-up);
3. the time to reconstruct B = 1 vs B = 1024 Gaussian-bump fields on the paper's case
   (grid 10x10, k = 30, lam = 1e-6) with cg (both operators) and direct;
4. L-BFGS (1000 iterations) and Adam (5000) on the paper's case with each evaluation of
   (J, grad J) by sweeps vs by the Gramian form (``operator``).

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

MACHINE: dict = {}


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
        side = round(n**0.5)
        return tf.grid(side)
    return tf.chain(n)


# Above these sizes a propagator's set-up or per-step cost makes one gradient take minutes.
LIMITS = {"expm": 1024, "eigh": 4096, "spectral": 10**9, "rk4": 100, "chebyshev": 4096}
# The polynomial propagators have no blocked form: autograd tapes every sparse product
# (degree x M states per field), so B = 64 would need tens of GB above this N.
POLY_B64_MAX_N = {"rk4": 0, "chebyshev": 1024}


def _ram_bytes() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


#: Autograd's peak for one gradient through the blocked forward, in multiples of the taped
#: states' (M+1) B N floats (measured: 1.64 GB for grid 64x64, B = 16, M + 1 = 501).
AUTOGRAD_MEMORY_FACTOR = 6.5


def gradient_table(sizes, batches, props, kinds=("grid", "chain"), out=None):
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
                    if B > 1 and n > POLY_B64_MAX_N.get(prop, n):
                        continue
                    x = torch.randn(B, net.n, dtype=torch.float64)
                    y = obs.observe(torch.randn(B, net.n, dtype=torch.float64))
                    poly = prop in POLY_B64_MAX_N
                    reps = 5 if n * B <= 4096 * 64 and prop != "rk4" else 1

                    def adjoint():  # the default (SPEC §3): the adjoint recursion
                        obs.gradient(x, y, 1e-6)

                    def gramian():  # one data sweep and a product with the cached Gramian
                        obs.gradient(x, y, 1e-6, operator="gramian")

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

                    row = dict(network=kind, N=net.n, B=B, propagator=obs.propagator_name, setup_s=setup)
                    row["adjoint_s"] = median_time(adjoint, reps)
                    line = (f"{kind:5s} N={net.n:6d} B={B:3d} {obs.propagator_name:9s} "
                            f"adjoint {row['adjoint_s'] * 1e3:9.1f} ms")
                    if obs._operator("auto") == "gramian":  # closed form: cheap to form
                        t0 = time.perf_counter()
                        gramian()
                        row["gramian_first_call_s"] = time.perf_counter() - t0  # forms G_hat
                        row["gramian_s"] = median_time(gramian, reps)
                        line += f"  gramian form {row['gramian_s'] * 1e3:9.1f} ms"
                    taped = AUTOGRAD_MEMORY_FACTOR * (obs.M + 1) * B * net.n * 8
                    if not poly and taped > 0.7 * _ram_bytes():
                        # Autograd would not fit in memory (it was OOM-killed at 24 GB for
                        # grid N = 16384, B = 64): report the hand adjoint alone.
                        row["autograd_estimated_bytes"] = taped
                        line += f"  autograd skipped: ~{taped / 2**30:.0f} GiB > 70 % of RAM"
                    else:
                        row["autograd_s"] = ta = median_time(auto, reps)
                        # rk4/chebyshev have no blocked form: their forward is already per sample.
                        row["autograd_per_step_s"] = ts = ta if poly else median_time(auto_per_step, max(1, reps // 2))
                        row["speedup"] = ta / row["adjoint_s"]
                        row["speedup_per_step"] = ts / row["adjoint_s"]
                        line += (f"  autograd {ta * 1e3:9.1f} ms  per-step {ts * 1e3:9.1f} ms  "
                                 f"autograd/adjoint x{row['speedup']:5.2f}  "
                                 f"per-step/adjoint x{row['speedup_per_step']:5.2f}")
                        if "gramian_s" in row:
                            row["speedup_gramian"] = ta / row["gramian_s"]
                            line += f"  autograd/gramian x{row['speedup_gramian']:5.2f}"
                    rows.append(row)
                    print(line, flush=True)
                    if out:  # a row at a time: a long run that dies keeps what it measured
                        _dump(out, gradient=rows)
    return rows


def _dump(path, **sections):
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump(dict(machine=MACHINE, **sections), f, indent=1)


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
    if mode == "hand":  # the adjoint recursion on the residuals
        obs.gradient(x, y, 1e-6, operator="sweep")
    elif mode == "hand-gramian":  # one data sweep and the cached N x N modal Gramian
        obs.gradient(x, y, 1e-6, operator="gramian")
    else:
        xa = x.clone().requires_grad_(True)
        obs.objective(xa, y, 1e-6, adjoint=False).sum().backward()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return dict(M=M + 1, mode=mode, N=net.n, B=B, extra_peak_MB=peak - base,
                data_MB=y.numel() * 8 / 2**20)


def memory_table():
    rows = []
    for M in (500, 5000):
        for mode in ("hand", "hand-gramian", "autograd"):
            out = subprocess.run([sys.executable, __file__, "--memory-case", str(M), mode],
                                 capture_output=True, text=True, check=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(f"M+1={row['M']:5d} {mode:8s} N={row['N']} B={row['B']}: peak above set-up "
                  f"{row['extra_peak_MB']:8.1f} MiB (the series y itself: {row['data_MB']:.1f} MiB)",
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


def optimiser_table():
    """L-BFGS and Adam on the paper's case, each (J, grad J) by sweeps vs by the Gramian form."""
    net = tf.grid(10)
    obs = tf.Observer(net, net.first(30))
    x = tf.gaussian_field(net.positions)
    y = obs.observe(x)
    xstar = tf.reconstruct(obs, y, 1e-6, method="direct").x0
    rows = []
    for method, max_iter in (("lbfgs", 1000), ("adam", 5000)):
        res = {op: tf.reconstruct(obs, y, 1e-6, method=method, operator=op, max_iter=max_iter)
               for op in ("sweep", "gramian")}
        gap = float((res["gramian"].x0 - res["sweep"].x0).norm() / res["sweep"].x0.norm())
        for op, r in res.items():
            rows.append(dict(method=method, operator=op, iterations=int(r.iterations), seconds=r.seconds,
                             J=float(r.objective), dist_to_exact=float(r.relative_error(xstar)),
                             iterate_gap=gap))
            print(f"{method:5s} {op:7s} {int(r.iterations):5d} iterations {r.seconds:7.2f} s  "
                  f"J={float(r.objective):.6e}  |x - x*|/|x*|={float(r.relative_error(xstar)):.3e}  "
                  f"|x_gramian - x_sweep|/|x_sweep|={gap:.1e}", flush=True)
    return rows


def show(path):
    """Print a gradient JSON as the README's markdown table (ratios: autograd over each)."""
    with open(path) as f:
        data = json.load(f)

    def t(sec):
        return f"{sec * 1e3:.1f} ms" if sec < 1 else f"{sec:.2f} s"

    print(f"machine: {data['machine']}\n")
    print("| network | N | B | propagator | adjoint | Gramian form | autograd | per-step autograd |")
    print("|---|---:|---:|---|---:|---:|---:|---:|")
    for r in data["gradient"]:
        a, g, au = r["adjoint_s"], r.get("gramian_s"), r.get("autograd_s")
        gcol = "—" if g is None else t(g) + (f" (×{au / g:.2f})" if au else "")
        if au is None:
            acol, pcol = f"does not fit (~{r['autograd_estimated_bytes'] / 2**30:.0f} GiB)", "—"
        else:
            acol = f"{t(au)} (×{au / a:.2f})"
            pcol = "(same)" if r["propagator"] in POLY_B64_MAX_N else \
                f"{t(r['autograd_per_step_s'])} (×{r['autograd_per_step_s'] / a:.1f})"
        print(f"| {r['network']} | {r['N']} | {r['B']} | {r['propagator']} | {t(a)} | {gcol} | {acol} | {pcol} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/bench_core.json")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--quick", action="store_true", help="N = 100 and 1024 only, no memory/batch runs")
    ap.add_argument("--sections", default="gradient,memory,batch,optimisers",
                    help="comma-separated subset of gradient,memory,batch,optimisers")
    ap.add_argument("--kinds", default="grid,chain", help="topologies of the gradient table")
    ap.add_argument("--sizes", default=None, help="comma-separated N of the gradient table")
    ap.add_argument("--props", default="eigh,spectral,expm,chebyshev,rk4",
                    help="propagators of the gradient table")
    ap.add_argument("--batch-methods", default="cg,cg-sweep,direct", help="subset of cg,cg-sweep,direct")
    ap.add_argument("--show", metavar="JSON", help="print a gradient JSON as a markdown table and exit")
    ap.add_argument("--memory-case", nargs=2, metavar=("M", "MODE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.show:
        show(args.show)
        return
    if args.memory_case:
        print(json.dumps(memory_case(int(args.memory_case[0]), args.memory_case[1])))
        return
    if args.threads:
        torch.set_num_threads(args.threads)
    MACHINE.update(platform=platform.platform(), processor=platform.processor(),
                   cpus=os.cpu_count(), torch=torch.__version__, threads=torch.get_num_threads())
    print("machine:", MACHINE)
    sections = set(args.sections.split(","))
    sizes = (100, 1024) if args.quick else (100, 1024, 4096, 16384)
    if args.sizes:
        sizes = tuple(int(n) for n in args.sizes.split(","))
    grads = mem = batch = []
    if "gradient" in sections:
        print("\n## gradient: hand adjoint vs autograd (k = 30, M + 1 = 501)")
        grads = gradient_table(sizes, (1, 64), args.props.split(","), args.kinds.split(","), args.out)
    if not args.quick and "memory" in sections:
        print("\n## peak memory of one gradient (grid 64x64, spectral, B = 16)")
        mem = memory_table()
    if not args.quick and "batch" in sections:
        print("\n## reconstruction, paper's case, B = 1 vs 1024")
        batch = batch_table(methods=args.batch_methods.split(","))
    opt = []
    if not args.quick and "optimisers" in sections:
        print("\n## L-BFGS and Adam, paper's case: sweeps vs the Gramian form")
        opt = optimiser_table()
    _dump(args.out, gradient=grads, memory=mem, batch=batch, optimisers=opt)
    print("\nwrote", args.out)


if __name__ == "__main__":
    main()
