"""Noise study (SPEC §7): choosing lam from noisy data, and how well the posterior is calibrated.

The paper's case: N = 100 robots, the first 30 read, T = 50 s at 10 Hz, the Gaussian bump
(SPEC §6), grid(10) and chain(100) on the same sites. For each noise level sigma, 16 seeded
noise draws (one batch of 16 fields). Prints and writes:

1. median relative error over the draws at lam = 1e-6 (the paper), at the oracle lam (best in
   hindsight, 20 per decade from 1e-12 to 10), and at the lam of each rule (gcv, discrepancy,
   lcurve, evidence with sigma known);
2. figures: the rule curves of one draw with the chosen and oracle lam marked
   (``curves_<topology>_<sigma>.png``), the estimate beside its posterior std at the GCV lam
   (``std_<case>.png``);
3. the empirical coverage of the 95 % intervals at the GCV lam for fixed fields (the bump,
   and salinity with the consensus prior), pooled over robots and 200 noise draws, for the
   default posterior (noise="weighted") and for noise="iid";
4. the markdown section "With noise" to ``--out``.

    python scripts/noise_study.py --outdir outputs/noise --out outputs/noise/with_noise.md
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings
from pathlib import Path

import torch

import torchfield as tf
from torchfield.noise import choose_lam
from torchfield.posterior import posterior

RULES = ("gcv", "discrepancy", "lcurve", "evidence")
FINE = torch.logspace(-12, 1, 261, dtype=torch.float64)


def _solutions(obs, y, lams):
    """x_lam for every field and lam (dense solve, N = 100): (len(lams), B, N)."""
    Gm = obs.gramian()
    b = obs.adjoint(obs.weighted(y.reshape(1, -1, *y.shape[-2:])))[0]
    eye = torch.eye(obs.n, dtype=Gm.dtype)
    return torch.stack([torch.linalg.solve(Gm + float(l) * eye, b.T).T for l in lams])


def _err_at(obs, y, lam, x):
    Gm = obs.gramian()
    b = obs.adjoint(obs.weighted(y.reshape(1, -1, *y.shape[-2:])))[0]
    eye = torch.eye(obs.n, dtype=Gm.dtype)
    sol = torch.stack([torch.linalg.solve(Gm + float(l) * eye, b[i]) for i, l in enumerate(lam.reshape(-1))])
    return (sol - x).norm(dim=-1) / x.norm()


def error_table(sigmas, seeds, outdir, plots):
    rows = []
    for topology in ("grid", "chain"):
        net = tf.grid(10) if topology == "grid" else tf.chain(100)
        obs = tf.Observer(net, net.first(30), T=50.0, rate=10.0)
        x = tf.gaussian_field(net.positions)
        for sigma in sigmas:
            gen = torch.Generator().manual_seed(1000 + int(sigma * 1e5))
            y = obs.observe(x.expand(seeds, -1), noise=sigma, generator=gen)
            errs = (_solutions(obs, y, FINE) - x).norm(dim=-1) / x.norm()  # (n, B)
            row = {"topology": topology, "sigma": sigma, "paper": float(_err_at(obs, y, torch.full((seeds,), 1e-6), x).median()),
                   "oracle": float(errs.min(0).values.median()),
                   "oracle_lam": float(FINE[errs.argmin(0)].median())}
            choices = {}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                for rule in RULES:
                    c = choose_lam(obs, y, rule=rule, sigma=sigma)
                    choices[rule] = c
                    e = _err_at(obs, y, c.lam, x)
                    row[rule] = float(e.median())
                    row[rule + "_ratio"] = float((e / errs.min(0).values).median())
                    row[rule + "_lam"] = float(c.lam.median())
                row["unsatisfied"] = choices["discrepancy"].info["unsatisfied"]
            rows.append(row)
            if plots:
                from torchfield.plots import plot_lambda_curves

                with warnings.catch_warnings():  # unmet discrepancy draws are counted above
                    warnings.simplefilter("ignore", RuntimeWarning)
                    on = {r: choose_lam(obs, y[:1], rule=r, sigma=sigma, lams=FINE) for r in RULES}
                curves = {"GCV V(λ)": on["gcv"].curve[0],
                          "L-curve": torch.stack([on["gcv"].rho[0].sqrt(), on["gcv"].eta[0]], -1),
                          "discrepancy ρ / (σ² k Σw)": on["discrepancy"].curve[0],
                          "log evidence": on["evidence"].curve[0]}
                chosen = {"GCV V(λ)": float(choices["gcv"].lam[0]),
                          "L-curve": float(choices["lcurve"].lam[0]),
                          "discrepancy ρ / (σ² k Σw)": float(choices["discrepancy"].lam[0]),
                          "log evidence": float(choices["evidence"].lam[0])}
                plot_lambda_curves(FINE, curves, chosen, float(FINE[errs[:, 0].argmin()]),
                                   outdir / f"curves_{topology}_{sigma:g}.png",
                                   title=f"{net.name}, k = 30, σ = {sigma:g}: one noise draw")
    return rows


def coverage(field_name, net, x, sigma, draws, prior, outdir, plots, extent=None, units=""):
    obs = tf.Observer(net, net.first(30), T=50.0, rate=10.0)
    gen = torch.Generator().manual_seed(7)
    y = obs.observe(x.expand(draws, -1), noise=sigma, generator=gen)
    post = posterior(obs, y, "gcv", sigma, prior=prior)
    lo, hi = post.interval(0.95)
    inside = ((x >= lo) & (x <= hi)).double()
    iid_lo, iid_hi = posterior(obs, y, post.choice, sigma, prior=prior, noise="iid").interval(0.95)
    inside_iid = ((x >= iid_lo) & (x <= iid_hi)).double()
    err = (post.mean - x).norm(dim=-1) / x.norm()
    z = ((post.mean - x) / post.std).pow(2).mean().sqrt()  # rms standardised error (1 if calibrated)
    if plots:
        from torchfield.plots import plot_field_comparison

        plot_field_comparison(net.positions, x, post.mean[0], outdir / f"std_{field_name}_{net.kind}.png",
                              std=post.std[0], units=units, extent=extent, accessible=net.first(30),
                              title=f"{field_name} on {net.name}, σ = {sigma:g}, λ by GCV = {float(post.lam[0]):.2g}")
    return {"field": field_name, "topology": net.name, "sigma": sigma, "prior": prior or "zero",
            "coverage": float(inside.mean()), "coverage_accessible": float(inside[:, :30].mean()),
            "coverage_rest": float(inside[:, 30:].mean()), "rms_z": float(z),
            "coverage_iid": float(inside_iid.mean()),
            "median_lam": float(post.lam.median()), "median_error": float(err.median()), "draws": draws}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--outdir", default="outputs/noise")
    ap.add_argument("--out", default=None, help="markdown section 'With noise' (default OUTDIR/with_noise.md)")
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", tf.AccuracyWarning)
    outdir = Path(args.outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    plots = not args.no_plots
    t0 = time.perf_counter()
    sigmas = (1e-3, 1e-2, 5e-2)
    rows = error_table(sigmas, args.seeds, outdir, plots)
    cov = []
    for net in (tf.grid(10), tf.chain(100)):
        x = tf.gaussian_field(net.positions)
        for sigma in (1e-3, 1e-2):
            cov.append(coverage("bump", net, x, sigma, args.draws, None, outdir, plots))
        fld = tf.salinity()
        xs = fld.at(net.positions)
        cov.append(coverage("salinity", net, xs, 0.01, args.draws, "consensus", outdir, plots,
                            extent=fld.extent, units="psu"))
    seconds = time.perf_counter() - t0

    md = ["## With noise", "",
          "The paper's case (N = 100, the first 30 robots read, T = 50 s at 10 Hz, Gaussian bump) with "
          f"i.i.d. noise σ on every sample, {args.seeds} seeded noise draws per σ. Median relative error "
          "‖x̂ − x‖/‖x‖ over the draws; the oracle λ is the best in hindsight on a 20-per-decade grid; "
          "the rules are those of SPEC §7 (discrepancy with τ = 1, evidence with σ known), each draw "
          "with its own λ.", "",
          "| topology | σ | λ = 1e-6 | oracle | gcv | discrepancy | lcurve | evidence | discrepancy unmet |",
          "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        md.append(f"| {r['topology']} | {r['sigma']:g} | {r['paper']:.3g} | {r['oracle']:.3g} | "
                  + " | ".join(f"{r[k]:.3g} ({r[k + '_ratio']:.2f}×)" for k in RULES)
                  + f" | {r['unsatisfied']}/{args.seeds} |")
    md += ["", "(×: median over draws of error(rule) / error(oracle).) \"discrepancy unmet\": draws for "
           "which no λ brings ρ down to σ² k Σ w_m; they get the GCV choice (`unmet=\"gcv\"`, the default).", "",
           f"Coverage of the 95 % posterior intervals at the λ GCV picks, for fixed fields (not drawn "
           f"from the prior), {args.draws} noise draws, pooled over robots (the last column: the "
           f"intervals of `noise=\"iid\"`):", "",
           "| field | topology | σ | prior | coverage | accessible robots | the rest | rms (x̂−x)/std | median λ | median error | coverage, iid |",
           "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for c in cov:
        md.append(f"| {c['field']} | {c['topology']} | {c['sigma']:g} | {c['prior']} | {c['coverage']:.3f} | "
                  f"{c['coverage_accessible']:.3f} | {c['coverage_rest']:.3f} | {c['rms_z']:.2f} | "
                  f"{c['median_lam']:.2g} | {c['median_error']:.3g} | {c['coverage_iid']:.3f} |")
    md += ["", f"Made by `python scripts/noise_study.py --outdir {args.outdir}` in {seconds:.0f} s "
           f"(torch {torch.__version__}, {platform.machine()}, 1 thread)."]
    text = "\n".join(md) + "\n"
    print(text)
    out = Path(args.out) if args.out else outdir / "with_noise.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)


if __name__ == "__main__":
    main()
