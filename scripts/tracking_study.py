#!/usr/bin/env python
"""A field that changes: when does tracking pay, chain against grid? (SPEC §12)

    python scripts/tracking_study.py --out DIR     # DIR/tracking.md and DIR/tracking.json
    python scripts/reproduce_paper.py --tracking   # the same section in REPORT.md

chain(100) and the 10 x 10 grid, the first 10 robots read, T = 10 s at 10 Hz, noise 0.01, J = 20
windows of a Gaussian bump (width 0.15) whose centre moves ``speed`` per window along x. Per
window: the window's own posterior (lam by GCV, noise="iid"), the filter and the smoother of
``tf.track`` with the safe model of docs/tracking.md (mean reversion and q chosen by the
evidence, a smooth prior covariance). The x-axis of the paper's sentence is the ratio of the
field's RMS change per window to the RMS error of one window alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

import torchfield as tf

SIGMA, T, RATE, K, J = 0.01, 10.0, 10.0, 10, 20
SPEEDS = (0.0, 0.005, 0.02, 0.05, 0.1, 0.2)


def _case(net, speed, seed=0):
    obs = tf.Observer(net, net.first(K), T=T, rate=RATE)
    pos = net.positions.double()
    X = torch.stack([tf.gaussian_field(pos, center=(0.2 + speed * j, 0.5), width=0.15).double()
                     for j in range(J)])
    g = torch.Generator().manual_seed(seed)
    Y = torch.stack([obs.observe(X[j], noise=SIGMA, generator=g) for j in range(J)])
    C = tf.prior_covariance(net, length=0.2, std=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gcv = torch.stack([tf.posterior(obs, Y[j], lam="gcv", sigma=SIGMA, noise="iid").mean
                           for j in range(J)])
        # each window alone with the tracker's own prior: what tracking adds is tracking alone
        per = torch.stack([tf.posterior(obs, Y[j], sigma=SIGMA, prior_cov=C, noise="iid").mean
                           for j in range(J)])
    tr = tf.track(obs, Y, q="evidence", sigma=SIGMA, prior_cov=C, F="evidence")
    rm = lambda E: float((E - X).pow(2).mean().sqrt())  # noqa: E731
    change = float((X[1:] - X[:-1]).pow(2).mean().sqrt())
    e_per, e_f, e_s = rm(per), rm(tr.filtered_mean), rm(tr.mean)
    cover = float(((tr.mean - X).abs() <= 1.96 * tr.std).double().mean())
    return {"network": net.name, "speed": speed, "change_rms": change, "ratio": change / e_per,
            "per_window": e_per, "per_window_gcv": rm(gcv), "filter": e_f, "smoother": e_s,
            "coverage": cover,
            "q": float(tr.q), "a": float(tr.a), "route": tr.route}


def tracking_study(outdir: Path | None = None) -> dict:
    rows = [_case(net, s) for net in (tf.chain(100), tf.grid(10)) for s in SPEEDS]
    res = {"setup": {"N": 100, "k": K, "T": T, "rate": RATE, "sigma": SIGMA, "J": J}, "rows": rows}
    if outdir is not None:
        outdir.mkdir(parents=True, exist_ok=True)
        (outdir / "tracking.json").write_text(json.dumps(res, indent=1))
        lines = []
        tracking_section(lines.append, res)
        (outdir / "tracking.md").write_text("\n".join(lines) + "\n")
    return res


def tracking_section(w, R: dict):
    st = R["setup"]
    w("## A field that changes (beyond the paper; docs/tracking.md)\n")
    w("The paper: the method \"can also be adapted to estimate a time-varying scalar field whose "
      "dynamics are slower than the network information dynamics\". Tested: N = 100, the first "
      f"{st['k']} robots read, T = {st['T']:g} s at {st['rate']:g} Hz, noise {st['sigma']:g}, "
      f"J = {st['J']} windows of a Gaussian bump (width 0.15) moving `speed` per window; RMSE over "
      "all windows of each window's own posterior (with the tracker's smooth prior_cov, length "
      "0.2, std 0.5; and with lam by GCV), the filter and the smoother (`tf.track`, mean "
      "reversion and q by the evidence, the same prior_cov). *ratio* = RMS change of the field per "
      "window / RMSE of one window alone with that prior (`scripts/tracking_study.py`).\n")
    w("| network | speed | ratio | each window | each window, GCV | filter | smoother | "
      "smoother / each window | coverage 95 % | a | q |")
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in R["rows"]:
        w(f"| {r['network']} | {r['speed']:g} | {r['ratio']:.2f} | {r['per_window']:.4f} | "
          f"{r['per_window_gcv']:.4f} | "
          f"{r['filter']:.4f} | {r['smoother']:.4f} | {r['smoother'] / r['per_window']:.2f} | "
          f"{100 * r['coverage']:.0f} % | {r['a']:.2f} | {r['q']:.2g} |")
    for name in ("chain(100)", "grid(10x10)"):
        rs = [r for r in R["rows"] if r["network"] == name]
        lost = [r for r in rs if r["smoother"] >= r["per_window"]]
        if lost:
            w(f"\n{name}: tracking stops paying (smoother no better than each window alone) from "
              f"ratio {min(r['ratio'] for r in lost):.2f} (speed {min(r['speed'] for r in lost):g}).")
        else:
            w(f"\n{name}: the smoother beats each window alone at every speed tried (ratio up to "
              f"{max(r['ratio'] for r in rs):.2f}); its gain is "
              f"{rs[0]['per_window'] / rs[0]['smoother']:.2f}x for the static field and "
              f"{rs[-1]['per_window'] / rs[-1]['smoother']:.2f}x at the fastest speed.")
    w("")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs") / "tracking_study")
    a = ap.parse_args(argv)
    res = tracking_study(a.out)
    print((a.out / "tracking.md").read_text())
    return 0 if res["rows"] else 1


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    sys.exit(main())
