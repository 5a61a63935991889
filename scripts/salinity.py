#!/usr/bin/env python
"""The paper's salinity reconstruction, scripted.

Grid 10x10 over the North Atlantic subtropical box at 25 m (the Levitus 1982 20 m / 30 m
interpolation: no WOA 25 m level ships), 30 % of the robots read for T = 50 s at 10 Hz, plus
N = 400 and 2500, a chain beside each grid (same sites, serpentine), noise 0 / 0.01 / 0.05 psu
and the zero (paper) and consensus priors. Noise-free rows use --lam; noisy rows choose lam
from their data (--noisy-lam, GCV by default). Writes figures, rows.csv and rows.json to
--outdir, reports progress on stderr, and prints a table with RMSE / field std beside the
relative error (salinity near 36 psu makes the relative error small whatever the estimate).

    python scripts/salinity.py                 # the full study (~1-2 min on 2 CPUs)
    python scripts/salinity.py --quick         # N = 100 only, noise-free rows with figures
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

import torch

from torchfield.ocean import salinity_boxes, salinity_study


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--outdir", default="outputs/salinity", help="folder for figures, rows.csv, rows.json")
    ap.add_argument("--quick", action="store_true", help="N = 100 only (the paper's case), all noises")
    ap.add_argument("--box", default="natl_subtropical", choices=sorted(salinity_boxes()))
    ap.add_argument("--depth", type=float, default=25.0, help="0, 20, 25 (interpolated) or 30 m")
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 400, 2500], help="perfect squares")
    ap.add_argument("--noises", type=float, nargs="+", default=[0.0, 0.01, 0.05], help="noise std, psu")
    ap.add_argument("--lam", type=float, default=1e-6, help="lam of the noise-free rows")
    ap.add_argument("--noisy-lam", default="gcv",
                    help="lam of the noisy rows: gcv, discrepancy, lcurve, evidence or a number")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--figures", choices=["clean", "all", "none"], default="clean")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    sizes = [100] if a.quick else a.sizes
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)
    try:
        noisy_lam = float(a.noisy_lam)
    except ValueError:
        noisy_lam = a.noisy_lam
    t0 = time.perf_counter()
    rows = salinity_study(a.outdir, sizes=sizes, noises=a.noises, box=a.box, depth=a.depth,
                          lam=a.lam, seed=a.seed, figures=a.figures, noisy_lam=noisy_lam)
    head = f"{'topology':8} {'N':>5} {'k':>4} {'noise':>6} {'prior':>9} {'lam':>8} {'rel_err':>9} " \
           f"{'RMSE':>8} {'RMSE/sd':>8} {'max|e|':>8} {'sd':>6}  (psu)"
    print(head)
    for r in rows:
        print(f"{r['topology']:8} {r['N']:5d} {r['k']:4d} {r['noise_psu']:6.3g} {r['prior']:>9} "
              f"{r['lam']:8.2e} {r['rel_error']:9.2e} {r['rmse_psu']:8.4f} {r['rmse_over_std']:8.3f} "
              f"{r['max_abs_psu']:8.4f} {r['field_std_psu']:6.3f}")
    print(f"{len(rows)} rows in {time.perf_counter() - t0:.1f} s -> {a.outdir}/rows.csv, rows.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
