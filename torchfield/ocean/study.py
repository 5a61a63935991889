"""The paper's salinity reconstruction and its extensions (SPEC §6): :func:`salinity_study`
runs grid and chain swarms over a salinity field and writes rows of metrics, figures, CSV
and JSON.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import time
from pathlib import Path

import torch

from ..fields import GriddedField
from ..io import json_safe, write_text
from ..networks import chain, grid
from ..observer import Observer
from ..solvers import reconstruct
from .shipped import salinity

log = logging.getLogger("torchfield")


_ROW_FIELDS = (
    "box", "depth_m", "topology", "network", "N", "k", "T", "rate", "lam", "lam_rule", "method", "propagator",
    "noise_psu", "prior", "rel_error", "anomaly_rel_error", "rmse_psu", "max_abs_psu",
    "field_std_psu", "field_mean_psu", "rmse_over_std", "seconds", "seed", "figure",
)


def _networks(N: int):
    side = math.isqrt(int(N))
    if side * side != N:
        raise ValueError(f"study sizes must be perfect squares (an l x l grid beside a chain on the "
                         f"same sites), got N={N}")
    return [("grid", grid(side)), ("chain", chain(N))]


def salinity_study(outdir: str | os.PathLike[str],
                   sizes: tuple[int, ...] | list[int] = (100, 400, 2500),
                   noises: tuple[float, ...] | list[float] = (0.0, 0.01, 0.05),
                   priors: tuple[str, ...] | list[str] = ("zero", "consensus"), box: str = "natl_subtropical", depth: float = 25,
                   ratio: float = 0.3, T: float = 50.0, rate: float = 10.0, lam: float = 1e-6,
                   seed: int = 0, method: str = "direct", figures: str = "clean",
                   field: GriddedField | None = None, land: str = "error",
                   noisy_lam: str | float = "gcv") -> list[dict]:
    """The paper's salinity reconstruction and its extensions; rows of metrics, figures, CSV/JSON.

    For each ``N`` in ``sizes`` (perfect squares) a grid ``l x l`` and a chain of ``N`` robots
    on the same lattice sites (serpentine, SPEC §1) sample the field at their positions; the
    first ``round(ratio N)`` robots are read for ``T`` s at ``rate`` Hz, with Gaussian noise of
    each std in ``noises`` (psu; one seeded draw per (N, noise), the same for grid and chain),
    and the initial field is reconstructed with each prior (``"zero"``: the paper's Tikhonov
    term toward 0; ``"consensus"``: toward the accessible mean at t = T).

    ``method="direct"`` (default) gives the exact minimiser ``x*`` through the closed-form
    Gramian: on 2 CPUs it takes seconds at N = 2500, where CG needs thousands of sweeps.
    Noise-free rows use ``lam``; noisy rows use ``noisy_lam`` (default ``"gcv"``: chosen from
    each row's data, SPEC §7; a number fixes it, and ``"discrepancy"`` gets the row's sigma).
    ``figures``: ``"clean"`` (noise-free rows), ``"all"`` or ``"none"``. ``field`` replaces the
    shipped ``box``/``depth`` by any GriddedField (e.g. from :func:`open_netcdf`).

    Returns one dict per (N, topology, noise, prior) with, in psu: ``rmse_psu``,
    ``max_abs_psu``, ``field_std_psu`` (std of the true field at the robots), and the unitless
    ``rel_error`` = ||x - x_true|| / ||x_true||, ``anomaly_rel_error`` = ||x - x_true|| /
    ||x_true - mean||, ``rmse_over_std``. Writes ``rows.csv``, ``rows.json`` and PNGs to ``outdir``.
    """

    if figures not in ("clean", "all", "none"):
        raise ValueError(f"figures must be 'clean', 'all' or 'none', got {figures!r}")
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    fld = field if field is not None else salinity(box, depth)
    box_name = fld.meta.get("box", box if field is None else "custom")
    depth_m = fld.meta.get("depth_m", depth)
    noises = tuple(float(s) for s in noises)
    rows = []
    for N in sizes:
        for topo, net in _networks(int(N)):
            x = fld.at(net.positions, land=land)  # (N,) psu
            acc = net.ratio(ratio)
            # "spectral": the exact DCT propagator with a closed-form Gramian for grid and chain.
            obs = Observer(net, acc, T=T, rate=rate, propagator="spectral")
            ys = []
            for s_i, sigma in enumerate(noises):
                g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(N) * 101 + s_i)
                ys.append(obs.observe(x, noise=sigma, generator=g))
            y = torch.stack(ys)  # (len(noises), M+1, k): one batched solve per prior
            std = float(x.std(unbiased=False))
            log.info("salinity study: %s, N=%d (%d of %d networks)", topo, net.n,
                     len(rows) // max(1, len(noises) * len(priors)) + 1, 2 * len(sizes))
            noisy = [b for b, sigma in enumerate(noises) if sigma > 0]
            clean = [b for b, sigma in enumerate(noises) if sigma == 0]
            for prior in priors:
                t0 = time.perf_counter()
                xs, lams = [None] * len(noises), [lam] * len(noises)
                if clean:
                    rec = reconstruct(obs, y[clean], lam=lam, method=method, prior=prior)
                    for i, b in enumerate(clean):
                        xs[b] = rec.x0[i]
                for b in noisy:
                    rule = noisy_lam if isinstance(noisy_lam, str) else None
                    rec = reconstruct(obs, y[b], lam=noisy_lam, method="auto" if rule else method,
                                      prior=prior, sigma=noises[b] if rule == "discrepancy" else None)
                    xs[b], lams[b] = rec.x0, float(rec.lam)
                seconds = time.perf_counter() - t0
                for b, sigma in enumerate(noises):
                    xh = xs[b]
                    e = xh - x
                    rmse = float(e.pow(2).mean().sqrt())
                    row = {
                        "box": box_name, "depth_m": depth_m, "topology": topo, "network": net.name,
                        "N": net.n, "k": int(acc.numel()), "T": T, "rate": rate, "lam": lams[b],
                        "lam_rule": noisy_lam if sigma > 0 and isinstance(noisy_lam, str) else "",
                        "method": method, "propagator": obs.propagator_name, "noise_psu": sigma,
                        "prior": prior, "rel_error": float(e.norm() / x.norm()),
                        "anomaly_rel_error": float(e.norm() / (x - x.mean()).norm()),
                        "rmse_psu": rmse, "max_abs_psu": float(e.abs().max()),
                        "field_std_psu": std, "field_mean_psu": float(x.mean()),
                        "rmse_over_std": rmse / std, "seconds": seconds / len(noises), "seed": seed,
                        "figure": "",
                    }
                    if figures == "all" or (figures == "clean" and sigma == 0.0):
                        # matplotlib only when a figure is asked for
                        from ..plots import plot_field_comparison

                        name = f"{topo}_N{net.n}_{prior}_noise{sigma:g}.png"
                        title = (f"{box_name} {depth_m:g} m: {net.name}, k={row['k']}, noise {sigma:g} psu, "
                                 f"{prior} prior; RMSE {rmse:.3g} psu (field std {std:.3g})")
                        plot_field_comparison(net.positions, x, xh, outdir / name, extent=fld.extent,
                                              units="psu", title=title, accessible=acc)
                        row["figure"] = name
                    rows.append(row)
    _write_rows(rows, outdir, fld)
    return rows


def _write_rows(rows, outdir: Path, fld: GriddedField):
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=list(_ROW_FIELDS))
    w.writeheader()
    w.writerows(rows)
    write_text(outdir / "rows.csv", buf.getvalue())
    meta = {k: v for k, v in fld.meta.items() if isinstance(v, (str, int, float, list, type(None)))}
    write_text(outdir / "rows.json", json.dumps(json_safe({"field": meta, "rows": rows}), indent=1))
