"""A moving swarm's schedule path at 1 and 2 torch threads, alone and beside busy processes.

The case: 100 robots in motion (``tf.random_waypoint(100, 0.03, 50.0, seed=0,
start=tf.grid(10).positions)``), their proximity schedule at radius ``0.1 (1 + 1e-6)`` (about
500 intervals), the first 30 read over T = 50 s at 10 Hz. Two times per run: *build +
observe* (the tracks, the schedule, the Observer, one ``observe``) and *reconstruct*
(``tf.reconstruct(obs, y, lam=1e-6)``).

Every run is a fresh interpreter with ``torch.set_num_threads(t)``; a *busy* process runs a
single-threaded numpy matrix product in a loop for a bounded time (one core's worth of other
work, as a parallel sweep's other job would be). ``--unguarded`` also times the library with its
single-threading of small per-interval work (torchfield.threads) switched off, for comparison.

Usage::

    python scripts/bench_threads.py                  # 3 repeats, busy 0/1/2, threads 1/2
    python scripts/bench_threads.py --unguarded --timeout 90 --json docs/bench_threads.json

Prints a table of medians (seconds) and the 2-thread / 1-thread ratios per load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

BUSY = """
import time, numpy as np
a = np.random.default_rng(0).random((300, 300))
end = time.monotonic() + {seconds}
while time.monotonic() < end:
    a = a @ a
    a /= np.abs(a).max()
"""

ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worker(threads: int, unguarded: bool) -> dict:
    """One run of the case in this process: {"build": s, "reconstruct": s, ...}."""
    import warnings

    import torch

    torch.set_num_threads(threads)
    import torchfield as tf

    if unguarded:  # the library's one-thread blocks become no-ops
        import contextlib

        import torchfield.propagators as propagators
        import torchfield.schedule as schedule

        none = lambda enabled=True: contextlib.nullcontext()  # noqa: E731
        schedule.single_threaded = propagators.single_threaded = none
    t0 = time.perf_counter()
    tracks = tf.random_waypoint(100, 0.03, 50.0, seed=0, start=tf.grid(10).positions)
    sched = tf.proximity_schedule(tracks, 0.1 * (1 + 1e-6))
    obs = tf.Observer(sched, list(range(30)), T=50.0, rate=10.0)
    y = obs.observe(tf.gaussian_field(tf.grid(10).positions))
    t1 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # lam = 1e-6 may miss the certificate's threshold
        res = tf.reconstruct(obs, y, lam=1e-6)
    t2 = time.perf_counter()
    return {"build": t1 - t0, "reconstruct": t2 - t1, "intervals": len(sched.networks),
            "route": res.route, "threads": torch.get_num_threads()}


def run_once(threads: int, unguarded: bool, timeout: float) -> dict:
    cmd = [sys.executable, __file__, "--worker", str(threads)] + (["--unguarded"] if unguarded else [])
    env = {k: v for k, v in os.environ.items() if k not in ONE_THREAD}
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, check=True)
    except subprocess.TimeoutExpired:
        # the run did not finish: build + observe took longer, reconstruct was not reached
        return {"build": float("inf"), "reconstruct": float("nan"), "timeout": timeout}
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(busy: int, threads: list[int], repeats: int, unguarded: bool, timeout: float) -> dict:
    """Runs for each thread count beside ``busy`` busy processes, thread counts alternating."""
    life = (timeout + 10) * repeats * len(threads) + 30
    procs = [subprocess.Popen([sys.executable, "-c", BUSY.format(seconds=life)],
                              env={**os.environ, **ONE_THREAD}) for _ in range(busy)]
    try:
        if procs:
            time.sleep(1.0)  # let them start their loops
        runs: dict = {t: [] for t in threads}
        for _ in range(repeats):
            for t in threads:
                runs[t].append(run_once(t, unguarded, timeout))
        return runs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait()


def _cell(values, timeout):
    if any(v != v for v in values):  # NaN: not reached
        return "-".rjust(8)
    if any(v == float("inf") for v in values):
        return f">{timeout:.0f}".rjust(8)
    return f"{statistics.median(values):8.2f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--unguarded", action="store_true",
                    help="also time the library with its single-threading switched off")
    ap.add_argument("--repeats", type=int, default=3, help="runs per cell (median; default 3)")
    ap.add_argument("--unguarded-repeats", type=int, default=1)
    ap.add_argument("--busy", default="0,1,2", help="busy processes beside the run (default 0,1,2)")
    ap.add_argument("--threads", default="1,2", help="torch threads (default 1,2)")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds a run may take (default 120)")
    ap.add_argument("--json", help="write the raw runs here")
    args = ap.parse_args(argv)
    if args.worker is not None:
        print(json.dumps(worker(args.worker, args.unguarded)))
        return
    threads = [int(t) for t in args.threads.split(",")]
    busies = [int(b) for b in args.busy.split(",")]
    import torch

    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"torch {torch.__version__}, {cores} cores ({cpu}); medians of {args.repeats} runs "
          f"(unguarded: {args.unguarded_repeats}), seconds; load average before: "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    raw = []
    head = f"{'busy':>4} {'threads':>7} {'build+observe':>14} {'reconstruct':>12}"
    if args.unguarded:
        head += f"  | {'unguarded: build+observe':>24} {'reconstruct':>12}"
    lines = [head]
    for busy in busies:
        guarded = measure(busy, threads, args.repeats, False, args.timeout)
        plain = measure(busy, threads, args.unguarded_repeats, True, args.timeout) if args.unguarded else None
        for t in threads:
            g = guarded[t]
            row = (f"{busy:>4} {t:>7} {_cell([r['build'] for r in g], args.timeout):>14} "
                   f"{_cell([r['reconstruct'] for r in g], args.timeout):>12}")
            if plain is not None:
                u = plain[t]
                row += (f"  | {_cell([r['build'] for r in u], args.timeout):>24} "
                        f"{_cell([r['reconstruct'] for r in u], args.timeout):>12}")
            lines.append(row)
            raw.append({"busy": busy, "threads": t, "runs": g, "unguarded": None if plain is None else plain[t]})
        print("\n".join(lines[-len(threads):]), flush=True)
    print()
    print("\n".join(lines))
    if len(threads) == 2:
        print(f"\n{threads[1]} threads / {threads[0]} thread, medians:")
        for busy in busies:
            rows = {r["threads"]: r for r in raw if r["busy"] == busy}

            def ratio(key, which="runs"):
                a, b = ([x[key] for x in rows[t][which]] for t in threads)
                if any(v != v for v in a + b):
                    return "-"
                if any(v == float("inf") for v in b) and not any(v == float("inf") for v in a):
                    return f">{args.timeout / statistics.median(a):.0f}"  # at least
                return f"{statistics.median(b) / statistics.median(a):.2f}"

            text = f"  busy {busy}: build+observe {ratio('build')}, reconstruct {ratio('reconstruct')}"
            if args.unguarded:
                text += (f"  | unguarded: build+observe {ratio('build', 'unguarded')}, "
                         f"reconstruct {ratio('reconstruct', 'unguarded')}")
            print(text)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"torch": torch.__version__, "cores": cores, "cpu": cpu, "rows": raw}, fh, indent=1)


if __name__ == "__main__":
    main()
