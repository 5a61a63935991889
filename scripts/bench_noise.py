"""Timings of choose_lam and the posterior at N = 2500 (grid 50 x 50, T = 50 s at 10 Hz).

Two accessible sets: the first 250 robots (5 whole rows -> the "rows" form of G) and every
10th robot (250 robots, not whole rows -> the "modal" form). For B fields it times

* the data part (``spectral_data``): ``b0 = sum_m w_m exp(-L t_m) C^T y_m`` for every field
  (the propagator's closed-form time sums), its projection on G's eigenbasis and the weighted
  data norm, shared by any solver (a direct solve needs ``b0`` too);
* the selection: curves on the default grid (81 lam) and the refinement, from the spectrum;
* choose_lam end to end (= data part + selection, eigendecomposition cached);
* ``tf.reconstruct`` of the same B fields at a fixed lam (direct, certified) and with
  ``lam="gcv"`` (choose, then solve each field at its lam);

beside one direct solve of one field (``tf.reconstruct(..., method="direct")``, G's factor
cached) and the exact posterior std (checked against a dense inverse). The last column
divides by the fixed-lam reconstruct of the same B fields: what choosing lam costs over
solving. B = 4096: the selection stage only, on the 256 fields' spectral data tiled 16 times.

    python scripts/bench_noise.py [--repeat 3] [--out docs/bench_noise.txt]
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import torch
from benchutil import emit

import torchfield as tf
from torchfield.noise import choose_lam, select_lam, spectral_data
from torchfield.posterior import posterior


def best_of(fn, repeat):
    out, best = None, float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--l", type=int, default=50, help="grid side (N = l^2)")
    ap.add_argument("--out", default=None, help="also write the table here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", tf.AccuracyWarning)
    net = tf.grid(args.l)
    N = net.n
    x = tf.gaussian_field(net.positions)
    sets = {"rows": net.first(N // 10), "modal": torch.arange(0, N, 10)}
    lines = [f"# bench_noise: grid({args.l}) N = {N}, k = {N // 10}, T = 50 s, 10 Hz, float64, "
             f"1 thread, best of {args.repeat}; torch {torch.__version__}, {platform.machine()}",
             "| form | what | B | seconds | per field (ms) | / direct solve of 1 field | "
             "/ fixed-lam reconstruct of the same B fields |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    same = {}
    for name, acc in sets.items():
        obs = tf.Observer(net, acc, T=50.0, rate=10.0)
        gen = torch.Generator().manual_seed(0)
        y256 = obs.observe(x.expand(256, -1), noise=1e-3, generator=gen)
        y1 = y256[0]
        t0 = time.perf_counter()
        ne = obs.normal_equations(0.0, "matrix")
        ne.eigh()
        t_eigh = time.perf_counter() - t0
        tf.reconstruct(obs, y1, lam=1e-6, method="direct")  # factor G + lam I once
        t_direct, _ = best_of(lambda: tf.reconstruct(obs, y1, lam=1e-6, method="direct"), args.repeat)
        assert ne.form == name, ne.form
        rows = [(name, "eigendecomposition of G (once, cached)", "-", t_eigh),
                (name, "direct solve, 1 field (factor cached)", 1, t_direct)]
        for B in (1, 256):
            y = y256[:B] if B > 1 else y1
            t_sweep, _ = best_of(lambda: spectral_data(obs, y), args.repeat)
            _, g, beta, r0sq, _, lead = spectral_data(obs, y)
            t_sel, _ = best_of(lambda: select_lam(obs, name, g, beta, r0sq, lead, "gcv", None, None, 1.0),
                               args.repeat)
            t_all, _c = best_of(lambda: choose_lam(obs, y, rule="gcv"), args.repeat)
            t_fixed, _ = best_of(lambda: tf.reconstruct(obs, y, lam=1e-3, method="direct"), args.repeat)
            t_rule, _ = best_of(lambda: tf.reconstruct(obs, y, lam="gcv"), args.repeat)
            rows += [(name, "data sweep (spectral_data)", B, t_sweep),
                     (name, "selection (gcv, 81 lam + refinement)", B, t_sel),
                     (name, "choose_lam end to end (gcv)", B, t_all),
                     (name, "reconstruct, fixed lam (direct)", B, t_fixed),
                     (name, "reconstruct, lam='gcv'", B, t_rule)]
            same[(name, B)] = t_fixed
        _, g, beta, r0sq, _, lead = spectral_data(obs, y256)
        beta4k, r4k = beta.repeat(1, 16, 1), r0sq.repeat(1, 16)
        from torchfield.observer import _Lead

        t_sel4k, _ = best_of(lambda: select_lam(obs, name, g, beta4k, r4k, _Lead((4096,)), "gcv",
                                                None, None, 1.0), args.repeat)
        rows.append((name, "selection (gcv, 81 lam + refinement)", 4096, t_sel4k))
        for rule in ("discrepancy", "lcurve", "evidence"):
            t, _ = best_of(lambda: select_lam(obs, name, g, beta, r0sq, lead, rule, 1e-3, None, 1.0),
                           args.repeat)
            rows.append((name, f"selection ({rule})", 256, t))
        t_post, post = best_of(lambda: posterior(obs, y1, 1e-6, 1e-3), args.repeat)
        rows.append((name, "posterior std, exact (1 lam)", 1, t_post))
        Gd = obs.gramian()
        ref = (1e-3 ** 2 * 0.1 * torch.linalg.inv(Gd + 1e-6 * torch.eye(N, dtype=Gd.dtype)).diagonal()).sqrt()
        err = float(((post.std - ref).abs() / ref).max())
        for form, what, B, t in rows:
            per = "" if B in ("-",) else f"{1e3 * t / B:.3g}"
            fixed = same.get((form, B))
            rel = "" if fixed is None else f"{t / fixed:.3g}"
            lines.append(f"| {form} | {what} | {B} | {t:.4g} | {per} | {t / t_direct:.3g} | {rel} |")
        lines.append(f"| {name} | posterior std vs dense inverse: max rel. error {err:.1e} | | | | | |")
    emit("\n".join(lines), args.out)


if __name__ == "__main__":
    main()
