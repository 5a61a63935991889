"""Per-robot, irregular sample times (SPEC §13) against the uniform grid, in one run.

The paper's case: grid(10), the first 30 robots read, 10 Hz for 50 s (501 samples each). The
irregular case reads every robot at its own times: the grid ``m / rate`` with an offset drawn
uniformly in ``+-jitter / rate`` per sample and about ``drop`` of the samples left out, so the
union of all robots' times has ~14 000 entries. Both reconstruct the same Gaussian field (no
noise) with the same lam; the calls alternate (same load for both) and the table gives the
fastest and the median of ``--repeat`` pairs, in wall-clock time and in the CPU time of the
calling thread (``time.thread_time``; with one torch thread all the work runs on it): on a shared
machine a call of 20 ms is preempted more often than one of 5 ms, which inflates the wall ratio,
while the CPU time counts only the work done:

- ``observer``: ``tf.Observer(...)`` (grid: ``T, rate``; irregular: ``times=``);
- ``reconstruct, new observer``: ``tf.reconstruct`` on an observer built just before (it forms
  and factors G);
- ``observer + reconstruct``: both, from the times to the estimate;
- ``reconstruct, G cached``: a second ``tf.reconstruct`` on the same observer (new data).

    python scripts/bench_irregular.py --repeat 10
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

import torchfield as tf


def _times(k, T, rate, jitter, drop, seed):
    rng = np.random.default_rng(seed)
    base = np.arange(round(T * rate) + 1) / rate
    out = []
    for _ in range(k):
        t = np.clip(base + rng.uniform(-jitter, jitter, base.size) / rate, 0.0, None)
        out.append(np.unique(t[rng.random(t.size) > drop]))
    return out


def _timed(f):
    """``(wall, cpu)`` seconds of one call: ``perf_counter`` and the thread's CPU time."""
    w0, c0 = time.perf_counter(), time.thread_time()
    f()
    return time.perf_counter() - w0, time.thread_time() - c0


def _paired(fa, fb, repeat, setup=None):
    """Alternated calls of ``fa`` and ``fb`` (after a warm-up): per clock (wall, cpu) the lists
    of their times. With ``setup``, each call is ``setup(f)()``: built outside the timing."""
    make = setup or (lambda f: f)
    make(fa)(), make(fb)()  # warm-up
    times = {"a": [], "b": []}
    for _ in range(repeat):
        for key, f in (("a", fa), ("b", fb)):
            call = make(f)
            times[key].append(_timed(call))
    return times


def _row(name, times):
    """A markdown row: per clock the fastest and median of both and their ratios."""
    cells = [name]
    for clock in (0, 1):
        a = [t[clock] for t in times["a"]]
        b = [t[clock] for t in times["b"]]
        for pick in (min, statistics.median):
            cells += [f"{1e3 * pick(a):.1f}", f"{1e3 * pick(b):.1f}", f"{pick(b) / pick(a):.2f}"]
    return "| " + " | ".join(cells) + " |"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=10)
    ap.add_argument("--k", type=int, default=30)
    ap.add_argument("--T", type=float, default=50.0)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--jitter", type=float, default=0.3, help="offsets up to this many steps")
    ap.add_argument("--drop", type=float, default=0.07, help="fraction of samples left out")
    ap.add_argument("--lam", type=float, default=1e-6)
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    net = tf.grid(args.side)
    acc = net.first(args.k)
    x = tf.gaussian_field(net.positions)
    times = _times(args.k, args.T, args.rate, args.jitter, args.drop, seed=0)
    grid = lambda: tf.Observer(net, acc, T=args.T, rate=args.rate)
    irregular = lambda: tf.Observer(net, acc, times=times)
    og, oi = grid(), irregular()
    yg, yi = og.observe(x), oi.observe(x)  # yi: NaN where a robot has no sample
    yg2, yi2 = og.observe(0.5 * x), oi.observe(0.5 * x)
    rg, ri = tf.reconstruct(og, yg, lam=args.lam), tf.reconstruct(oi, yi, lam=args.lam)
    err = lambda r: float((r.x0 - x).norm() / x.norm())

    def cold(make, y):
        """A fresh observer per call, built outside the timing: returns the timed call."""
        def setup():
            o = make()
            return lambda: tf.reconstruct(o, y, lam=args.lam)
        return setup

    rows = [
        ("observer", grid, irregular, None),
        ("reconstruct, new observer", cold(grid, yg), cold(irregular, yi), lambda f: f()),
        ("observer + reconstruct", lambda: tf.reconstruct(grid(), yg, lam=args.lam),
         lambda: tf.reconstruct(irregular(), yi, lam=args.lam), None),
        ("reconstruct, G cached", lambda: tf.reconstruct(og, yg2, lam=args.lam),
         lambda: tf.reconstruct(oi, yi2, lam=args.lam), None),
    ]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"grid({args.side}), first {args.k} read, {args.rate:g} Hz for {args.T:g} s, lam = "
          f"{args.lam:g}, {torch.get_num_threads()} torch thread(s), {args.repeat} pairs, "
          f"{os.cpu_count()} CPUs, load average {load:.1f} at the start")
    print(f"grid: {og.sampling.received()} samples on {og.M + 1} times, route {rg.route}; "
          f"irregular: {oi.sampling.received()} samples (jitter +-{args.jitter:g} steps, "
          f"{args.drop:.0%} left out) on {oi.M + 1} union times, mean interval "
          f"{1 / oi.rate:.4f} s, route {ri.route}")
    sums = oi._sample_rows()[0].pair_sums
    print("irregular Gramian: " + (f"distinct pair sums, {sums.entries} time sums per robot"
                                   if sums is not None else "the rows' product"))
    print(f"relative error to the field: grid {err(rg):.2e}, irregular {err(ri):.2e}; "
          f"error_bound: grid {float(rg.error_bound):.1e}, irregular {float(ri.error_bound):.1e}")
    print()
    head = []
    for clock in ("wall", "CPU"):
        for pick in ("fastest", "median"):
            head += [f"grid, {clock} {pick} (ms)", f"irregular, {clock} {pick} (ms)", "ratio"]
    print("| step | " + " | ".join(head) + " |")
    print("|---|" + "---:|" * len(head))
    for name, fa, fb, setup in rows:
        print(_row(name, _paired(fa, fb, args.repeat, setup)))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nload average {load:.1f} at the end")


if __name__ == "__main__":
    main()
