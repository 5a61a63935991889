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
    python scripts/salinity.py --quick --netcdf outputs/salinity/estimate.nc

--netcdf PATH also writes the grid of the first size (the paper's 10x10 case by default) as
CF-1.8 NetCDF: one field per noise level (consensus prior), with the true, estimated and
posterior-std salinity (no std for noise 0), lat/lon of every robot and the accessible
robots. It needs the ``ocean`` extra (xarray and netCDF4).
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
    ap.add_argument("--netcdf", default=None, metavar="PATH",
                    help="also write the grid of the first size as CF-1.8 NetCDF (needs xarray)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    sizes = [100] if a.quick else a.sizes
    if a.netcdf:
        try:  # before the study, not after it
            import xarray  # noqa: F401
        except ImportError:
            ap.error("--netcdf needs xarray and netCDF4: pip install torchfield[ocean]")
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
    if a.netcdf:
        path = write_estimate(a.netcdf, size=sizes[0], noises=a.noises, box=a.box, depth=a.depth,
                              lam=a.lam, noisy_lam=noisy_lam, seed=a.seed)
        print(f"NetCDF (grid N={sizes[0]}, one field per noise level) -> {path}")
    return 0


def write_estimate(path, size=100, noises=(0.0, 0.01, 0.05), box="natl_subtropical", depth=25.0,
                   lam=1e-6, noisy_lam="gcv", seed=0, ratio=0.3, T=50.0, rate=10.0):
    """The grid case as CF-1.8 NetCDF, one field per noise level (consensus prior)."""
    import math

    import numpy as np
    import xarray as xr

    import torchfield as tf
    from torchfield.export import to_xarray, write_netcdf

    fld = tf.salinity(box, depth)
    net = tf.grid(math.isqrt(size))
    obs = tf.Observer(net, net.ratio(ratio), T=T, rate=rate, propagator="spectral")
    x = fld.at(net.positions)
    parts, std_attrs = [], {}
    for i, sigma in enumerate(noises):
        # the study's seeded draw for (N, noise): the same data as its rows
        g = torch.Generator().manual_seed(int(seed) * 1_000_003 + net.n * 101 + i)
        y = obs.observe(x, noise=sigma, generator=g)
        rule = sigma > 0 and isinstance(noisy_lam, str)
        rec = tf.reconstruct(obs, y, lam=noisy_lam if sigma > 0 else lam, prior="consensus",
                             sigma=sigma if rule and noisy_lam == "discrepancy" else None)
        post = tf.posterior(obs, y, float(rec.lam), sigma, prior="consensus") if sigma > 0 else None
        ds = to_xarray(rec, obs, posterior=post, field=fld)
        if post is None:  # no noise, no posterior: NaN std
            ds["salinity_std"] = xr.full_like(ds["salinity_estimate"], np.nan)
            ds["sigma"] = ("field", [0.0])
        else:
            std_attrs = ds["salinity_std"].attrs
        parts.append(ds.assign_coords(noise_psu=("field", [float(sigma)])))
    out = xr.concat(parts, dim="field", data_vars="minimal", coords="minimal",
                    combine_attrs="drop_conflicts")
    out = out.assign_coords(field=np.arange(len(noises)))
    out["noise_psu"].attrs = {"long_name": "noise standard deviation of the measured series",
                              "units": "1"}
    out["salinity_std"].attrs = dict(std_attrs, comment="NaN where the field is noise-free")
    out["sigma"].attrs = {"long_name": "noise standard deviation per sample", "units": "1"}
    out.attrs.pop("lam_rule", None)
    out.attrs.update(prior="consensus", seed=int(seed), lam_noise_free=float(lam),
                     lam_noisy=str(noisy_lam), history=parts[-1].attrs["history"])
    return write_netcdf(path, out)


if __name__ == "__main__":
    sys.exit(main())
