#!/usr/bin/env python
"""Lossy links and moving robots: does the paper's grid-beats-chain conclusion hold?

    python scripts/swarm_study.py --out DIR      # DIR/real_swarms.md and DIR/real_swarms.json
    python scripts/reproduce_paper.py --swarms   # the same section in REPORT.md

1. Lost samples: chain(100) and the 10 x 10 grid, the first 30 robots read, T = 50 s at 10 Hz,
   the Gaussian field with noise sigma = 1e-3, 0-50 % of the samples lost (i.i.d., and in bursts
   of 10 samples), lam = 1e-6 and lam by GCV; median relative error over the seeds.
2. Moving robots: 100 robots start on a line (spacing 0.01, linked within 0.01: a chain) or
   on the 10 x 10 lattice (spacing 0.1, linked within 0.1: the grid) and move by random
   waypoint at a range of speeds; links follow proximity (torchfield.proximity_schedule).
   Speed 0 is the static network.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch

import torchfield as tf
from torchfield.sampling import lossy_channel

SIGMA, T, RATE, K = 1e-3, 50.0, 10.0, 30
LOSSES = ((0.0, 1.0), (0.1, 1.0), (0.3, 1.0), (0.5, 1.0), (0.3, 10.0))
SPEEDS = (0.0, 0.001, 0.003, 0.01, 0.03)


def _errors(obs, x, y, lams=("1e-6", "gcv")) -> dict:
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for lam in lams:
            res = tf.reconstruct(obs, y, lam=float(lam) if lam[0].isdigit() else lam)
            out[lam] = {"error": float((res.x0 - x).norm() / x.norm()), "lam": float(res.lam),
                        "converged": bool(res.converged), "bound": float(res.error_bound)}
    return out


def loss_study(seeds=(0, 1, 2)) -> list[dict]:
    rows = []
    for net in (tf.chain(100), tf.grid(10)):
        obs = tf.Observer(net, net.first(K), T=T, rate=RATE)
        x = tf.gaussian_field(net.positions).double()
        for loss, burst in LOSSES:
            per = []
            for seed in seeds:
                y = obs.observe(x, noise=SIGMA, generator=torch.Generator().manual_seed(seed))
                if loss:
                    mask = lossy_channel(obs.M, obs.k, loss, burst, seed=[seed, 1])
                    y = y.masked_fill(~mask, float("nan"))
                per.append(_errors(obs, x, y))
            rows.append({"network": net.name, "kind": net.kind, "loss": loss, "burst": burst,
                         **{f"error_{lam}": statistics.median(p[lam]["error"] for p in per)
                            for lam in ("1e-6", "gcv")},
                         "lam_gcv": statistics.median(p["gcv"]["lam"] for p in per),
                         "certified": sum(p[lam]["converged"] for p in per for lam in p),
                         "runs": sum(len(p) for p in per),
                         "converged": all(p[lam]["converged"] for p in per for lam in p)})
    return rows


def _formation(kind: str):
    """(positions (100, 2), link radius): on a line (a chain) or on the 10 x 10 lattice (a grid)."""
    if kind == "chain":
        pos = torch.stack([(torch.arange(100, dtype=torch.float64) + 0.5) / 100,
                           torch.full((100,), 0.5, dtype=torch.float64)], 1)
        return pos, 0.01 * (1 + 1e-6)
    return tf.grid(10).positions.double(), 0.1 * (1 + 1e-6)


def motion_study(seeds=(0, 1)) -> list[dict]:
    rows = []
    for kind in ("chain", "grid"):
        pos, radius = _formation(kind)
        x = tf.gaussian_field(pos).double()
        acc = list(range(K))
        for speed in SPEEDS:
            per, switches, secs = [], [], []
            for seed in seeds:
                t0 = time.perf_counter()
                if speed == 0:
                    tracks = tf.Trajectories(pos[None].clone(), torch.zeros(1, dtype=torch.float64))
                else:
                    tracks = tf.random_waypoint(100, speed, T, seed=seed, rate=RATE, start=pos)
                sched = tf.proximity_schedule(tracks, radius)
                first = sched.networks[0]
                obs = tf.Observer(sched if speed else first, acc, T=T, rate=RATE)
                y = obs.observe(x, noise=SIGMA, generator=torch.Generator().manual_seed(seed))
                per.append(_errors(obs, x, y))
                switches.append(sched.switches)
                secs.append(time.perf_counter() - t0)
            rows.append({"formation": kind, "speed": speed, "links_t0": first.num_edges,
                         "switches": statistics.median(switches),
                         **{f"error_{lam}": statistics.median(p[lam]["error"] for p in per)
                            for lam in ("1e-6", "gcv")},
                         "lam_gcv": statistics.median(p["gcv"]["lam"] for p in per),
                         "certified": sum(p[lam]["converged"] for p in per for lam in p),
                         "runs": sum(len(p) for p in per),
                         "converged": all(p[lam]["converged"] for p in per for lam in p),
                         "seconds": statistics.median(secs)})
    return rows


def swarm_study(outdir: Path) -> dict:
    outdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    S = {"setup": {"sigma": SIGMA, "T": T, "rate": RATE, "k": K}, "loss": loss_study()}
    S["motion"] = motion_study()
    S["seconds"] = time.perf_counter() - t0
    (outdir / "real_swarms.json").write_text(json.dumps(S, indent=1))
    return S


def swarm_section(w, S: dict):
    st = S["setup"]
    w("## Lossy links and moving robots (beyond the paper; docs/real_swarms.md)\n")
    w(f"**Lost samples.** N = 100, the first {st['k']} robots read, T = {st['T']:g} s at "
      f"{st['rate']:g} Hz, the Gaussian field, noise sigma = {st['sigma']:g}; lost samples are NaN "
      "in y (i.i.d., or in runs of 10 on average); median relative error over 3 seeds "
      "(`scripts/swarm_study.py`).\n")
    w("| network | lost | burst | error, lam = 1e-6 | error, lam by GCV | GCV's lam | certified |")
    w("|---|---|---|---|---|---|---|")
    for r in S["loss"]:
        w(f"| {r['network']} | {r['loss']:.0%} | {r['burst']:g} | {r['error_1e-6']:.2%} | "
          f"{r['error_gcv']:.2%} | {r['lam_gcv']:.1e} | {r['certified']}/{r['runs']} |")
    by = {(r["kind"], r["loss"], r["burst"]): r for r in S["loss"]}
    holds = all(by["grid", loss, b]["error_gcv"] < by["chain", loss, b]["error_gcv"] for loss, b in LOSSES)
    w(f"\nThe grid beats the chain at every loss rate: **{'yes' if holds else 'no'}** (lam by GCV). "
      f"At 50 % loss the grid's error is {by['grid', 0.5, 1.0]['error_gcv']:.2%} against "
      f"{by['grid', 0.0, 1.0]['error_gcv']:.2%} with every sample; the chain's "
      f"{by['chain', 0.5, 1.0]['error_gcv']:.2%} against {by['chain', 0.0, 1.0]['error_gcv']:.2%}.\n")
    w("**Moving robots.** 100 robots start in a formation, a line (spacing 0.01, linked within "
      "0.01: a chain) or the 10 x 10 lattice (spacing 0.1, linked within 0.1: the grid), and "
      "move by random waypoint at the given speed (unit-square units per second); two robots "
      "are linked while they are within that radius. The first 30 robots are read; median "
      "over 2 seeds.\n")
    w("| formation | speed | links at t = 0 | switches | error, lam = 1e-6 | error, lam by GCV | "
      "GCV's lam | certified |")
    w("|---|---|---|---|---|---|---|---|")
    for r in S["motion"]:
        w(f"| {r['formation']} | {r['speed']:g} | {r['links_t0']} | {r['switches']:g} | "
          f"{r['error_1e-6']:.2%} | {r['error_gcv']:.2%} | {r['lam_gcv']:.1e} | "
          f"{r['certified']}/{r['runs']} |")
    mv = {(r["formation"], r["speed"]): r for r in S["motion"]}
    best = min((r for r in S["motion"] if r["formation"] == "chain"), key=lambda r: r["error_gcv"])
    w("\n`certified` counts the reconstructions (both lam, every seed) whose `converged` is True: "
      "their distance to the exact minimiser is within `max_error_bound`; the error itself is "
      "that of the model and the data.\n")
    w(f"\nThe static chain's error is {mv['chain', 0.0]['error_gcv']:.2%}; its best moving "
      f"counterpart ({best['speed']:g} units/s) reaches {best['error_gcv']:.2%}. The static grid: "
      f"{mv['grid', 0.0]['error_gcv']:.2%}. ({S['seconds']:.0f} s in all.)\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("outputs") / "swarms")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1: the "
                    "matrices are small, and one thread does not contend with other jobs)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    S = swarm_study(a.out)
    lines = []
    swarm_section(lines.append, S)
    path = a.out / "real_swarms.md"
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"[swarms] wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
