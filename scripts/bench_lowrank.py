"""The large-N route of the lam rules and the posterior, against the exact route (SPEC §7).

Grid 100 x 100 (N = 10^4, beyond the matrix limit of the exact route), T = 50 s at 10 Hz,
one Gaussian bump with noise sigma = 0.01 on every sample, k robots read at random (seed 0).
For each k it times

* ``choose_lam(..., rule="gcv", route="lowrank")``: block Lanczos on G (kernel-form products)
  until the rank-r Gramian is within ``gap <= lowrank_tol * lam`` of G at the chosen lam;
* ``posterior(..., route="lowrank")`` at that lam: std from the rank-r Gramian (stated
  relative accuracy ``std_error``), mean by CG preconditioned with it (certified);

and compares with the exact route (the modal form: one dense eigendecomposition of the
10^4 x 10^4 Gramian, several minutes), computed once and kept in ``--cache`` so that
reruns are quick.

    python scripts/bench_lowrank.py [--l 100] [--ks 100,1000] [--out docs/bench_lowrank.txt]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import torch
from benchutil import emit, median_time

import torchfield as tf
from torchfield.noise import choose_lam
from torchfield.posterior import posterior


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--l", type=int, default=100, help="grid side (N = l^2)")
    ap.add_argument("--ks", default="100,1000", help="accessible sets: k robots at random (seed 0)")
    ap.add_argument("--sigma", type=float, default=0.01)
    ap.add_argument("--tol", type=float, default=1e-2, help="lowrank_tol")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cache", default="outputs/bench_lowrank", help="folder for the exact reference")
    ap.add_argument("--out", default=None, help="also write the table here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore", tf.AccuracyWarning)
    os.makedirs(args.cache, exist_ok=True)
    net = tf.grid(args.l)
    N = net.n
    x = tf.gaussian_field(net.positions)
    lines = [f"# bench_lowrank: grid({args.l}) N = {N}, T = 50 s, 10 Hz, sigma = {args.sigma}, "
             f"gcv, lowrank_tol = {args.tol}, float64, {args.threads} threads; torch "
             f"{torch.__version__}, {platform.machine()}",
             "| k | route | what | seconds | rank | lam | max rel. std error (stated / measured) |",
             "| ---: | --- | --- | ---: | ---: | ---: | --- |"]
    # The products the large-N routes are built on: sweeps against the low-rank time kernel.
    obs = tf.Observer(net, net.random(N // 10, seed=0), T=50.0, rate=10.0)
    forms = {f: obs.normal_equations(0.0, f) for f in ("sweep", "kernel")}
    prod = ["| form | B | seconds per product (median of 3) | max rel. difference |",
            "| --- | ---: | ---: | ---: |"]
    for B in (1, 16):
        v = torch.randn(1, B, N, dtype=torch.float64, generator=torch.Generator().manual_seed(B))
        out = {}
        for f, ne in forms.items():
            out[f + "_t"], out[f] = median_time(lambda: ne.gram(v), 3)
        diff = float(((out["kernel"] - out["sweep"]).norm(dim=-1) / out["sweep"].norm(dim=-1)).max())
        for f in forms:
            prod.append(f"| {f} (rank {forms['kernel'].rank}) | {B} | {out[f + '_t']:.3f} | "
                        f"{diff:.1e} |" if f == "kernel" else f"| {f} | {B} | {out[f + '_t']:.3f} | - |")
    print("\n".join(prod), flush=True)
    for k in (int(s) for s in args.ks.split(",")):
        acc = net.random(k, seed=0)
        obs = tf.Observer(net, acc, T=50.0, rate=10.0)
        y = obs.observe(x, noise=args.sigma, generator=torch.Generator().manual_seed(0))

        # The exact route once (cached): its lam, and the std and mean at that lam.
        ref_path = os.path.join(args.cache, f"exact_l{args.l}_k{k}_random_s{args.sigma}.pt")
        if os.path.exists(ref_path):
            ref = torch.load(ref_path)
        else:
            t = time.perf_counter()
            ce = choose_lam(obs, y, "gcv", route="exact")
            t_exact_choose = time.perf_counter() - t
            t = time.perf_counter()
            pe = posterior(obs, y, float(ce.lam), args.sigma, route="exact")
            t_exact_post = time.perf_counter() - t
            ref = {"lam_exact": float(ce.lam), "std": pe.std.clone(), "mean": pe.mean.clone(),
                   "t_choose": t_exact_choose, "t_post": t_exact_post}
            torch.save(ref, ref_path)
            obs = tf.Observer(net, acc, T=50.0, rate=10.0)  # the low-rank route from scratch
        t = time.perf_counter()
        c = choose_lam(obs, y, "gcv", route="lowrank", lowrank_tol=args.tol)
        t_choose = time.perf_counter() - t
        lam = float(c.lam)
        rank = c.info["rank"]
        t = time.perf_counter()  # at the exact route's lam, so that both std are comparable
        post = posterior(obs, y, ref["lam_exact"], args.sigma, route="lowrank", lowrank_tol=args.tol)
        t_post = time.perf_counter() - t
        rel = ((post.std - ref["std"]).abs() / ref["std"]).max().item()
        mean_rel = ((post.mean - ref["mean"]).norm() / ref["mean"].norm()).item()
        stated = float(post.std_error.max())
        lam_e = ref["lam_exact"]
        lines += [
            f"| {k} | lowrank | choose_lam (gcv) | {t_choose:.1f} | {rank} | {lam:.4g} | - |",
            f"| {k} | lowrank | posterior std + mean (at the exact lam) | {t_post:.1f} | "
            f"{post.info['rank']} | {lam_e:.4g} | {stated:.2e} / {rel:.2e} (mean: {mean_rel:.1e}) |",
            f"| {k} | exact | choose_lam (gcv) | {ref['t_choose']:.1f} | {N} | {lam_e:.4g} | - |",
            f"| {k} | exact | posterior std + mean | {ref['t_post']:.1f} | {N} | {lam_e:.4g} | reference |",
        ]
        print("\n".join(lines[-4:]), flush=True)
    text = "\n".join(lines) + "\n\nG products, k = " + str(N // 10) + " robots at random:\n\n" + "\n".join(prod)
    emit(text, args.out)


if __name__ == "__main__":
    main()
