"""Swarm logs: reading a large log, and a schedule built from t_on/t_off links.

    python scripts/bench_swarmlog.py [--robots 10000] [--samples 1000000] [--intervals 500]
                                     [--out docs/bench_swarmlog.txt]

1. A log of ``--robots`` robots on a square lattice (its ~2 N links) with ``--samples``
   samples, irregular per-robot times (100 samples per read robot, jittered off any grid):
   written as a folder of CSV files and as one NetCDF file, then read back by
   ``tf.read_swarm`` (pandas / xarray, every check of the loader), seconds each.
2. A 500-interval schedule on a 30 x 30 lattice, each interval keeping a random 80 % of the
   links: built from the log's t_on/t_off rows (``SwarmLog.network``) and, from the same
   interval edge lists, by ``tf.from_edges`` per interval and ``tf.switching``; both timed in
   alternation (minimum of 5), with their ratio, and checked to be the same schedule.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import emit, paired_times  # noqa: E402

import torchfield as tf  # noqa: E402
from torchfield.swarmlog.log import _network  # noqa: E402


def big_log(robots: int, samples: int, seed: int = 0) -> tf.SwarmLog:
    rng = np.random.default_rng(seed)
    side = int(round(robots ** 0.5))
    net = tf.grid(side)
    per = 100
    k = max(1, samples // per)
    acc = np.sort(rng.choice(net.n, min(k, net.n), replace=False))
    times = [np.cumsum(rng.uniform(0.05, 0.15, per)) for _ in acc]
    values = [rng.normal(size=per) for _ in acc]
    return tf.SwarmLog.from_arrays(net.positions.numpy() * 1000.0, net.edges.numpy(), times, values,
                                   weights=np.full(net.num_edges, 0.2), accessible=acc,
                                   quantity="salinity", units="psu")


def switching_log(intervals: int, side: int = 30, keep: float = 0.8, seed: int = 1):
    """A log whose links come and go, and the per-interval edge lists it stands for."""
    rng = np.random.default_rng(seed)
    net = tf.grid(side)
    E = net.num_edges
    starts = np.arange(intervals) * 2.0
    active = rng.random((intervals, E)) < keep
    active[0] = True  # every link on at first
    rows_a, rows_on, rows_off = [], [], []
    for e in range(E):  # one row per run of intervals a link is on
        col = np.concatenate([[False], active[:, e], [False]])
        on = np.flatnonzero(~col[:-1] & col[1:])
        off = np.flatnonzero(col[:-1] & ~col[1:])
        rows_a += [e] * len(on)
        rows_on += list(starts[on])
        rows_off += [starts[i] if i < intervals else np.inf for i in off]
    idx = np.asarray(rows_a)
    edges = net.edges.numpy()
    log = tf.SwarmLog.from_arrays(net.positions.numpy() * 100.0, edges[idx], [np.arange(0, 2 * intervals, 0.5)],
                                  [np.zeros(4 * intervals)], weights=np.full(len(idx), 0.3), accessible=[0],
                                  t_on=np.asarray(rows_on), t_off=np.asarray(rows_off))
    return log, [np.flatnonzero(a) for a in active], starts, edges


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=10_000)
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--intervals", type=int, default=500)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    lines = [f"torchfield {tf.__version__}, torch {torch.__version__}, 1 thread", ""]

    log = big_log(args.robots, args.samples)
    lines.append(f"1. a log of {log.n} robots, {len(log.links)} links, {len(log.sample_time)} samples "
                 f"({log.k} read robots, irregular times)")
    lines.append(f"   {'form':10s} {'write (s)':>10s} {'read (s)':>10s}  bit-identical")
    with tempfile.TemporaryDirectory() as tmp:
        for form in ("folder", "log.nc"):
            path = Path(tmp) / form
            t0 = time.perf_counter()
            log.write(path)
            t1 = time.perf_counter()
            back = tf.read_swarm(path)
            t2 = time.perf_counter()
            same = all(np.array_equal(getattr(log, a), getattr(back, a)) for a in
                       ("coords", "links", "weights", "sample_robot", "sample_time", "sample_value"))
            lines.append(f"   {form:10s} {t1 - t0:10.2f} {t2 - t1:10.2f}  {same}")
    lines.append("")

    slog, active, starts, edges = switching_log(args.intervals)
    pos = slog.positions
    w = 0.3

    def from_log():
        return _network(slog)

    def by_hand():
        nets = [tf.from_edges(edges[a], slog.n, np.full(len(a), w), positions=pos, allow_empty=True)
                for a in active]
        return tf.switching(nets, starts)

    a, b = from_log(), by_hand()
    same = a.times == b.times and all(
        torch.equal(x.edges.sort(0).values, y.edges.sort(0).values) for x, y in zip(a.networks, b.networks))
    ta, tb, ma, mb = paired_times(from_log, by_hand, repeats=5)
    lines.append(f"2. a {len(a.times)}-interval schedule on {slog.n} robots ({len(slog.links)} t_on/t_off "
                 f"rows for {len(edges)} links); same schedule: {same}")
    lines.append(f"   from t_on/t_off (SwarmLog.network)      {ta:8.3f} s")
    lines.append(f"   tf.from_edges per interval + switching  {tb:8.3f} s")
    lines.append(f"   ratio                                   {ta / tb:8.2f}")
    emit("\n".join(lines), args.out)


if __name__ == "__main__":
    main()
