#!/usr/bin/env python
"""Regenerate every figure of the paper and write REPORT.md, each number beside the paper's claim.

    python scripts/reproduce_paper.py                 # -> outputs/reproduction/ (about 3 min on 2 CPUs)
    python scripts/reproduce_paper.py --out DIR --jobs 2 --no-sweeps
    python scripts/reproduce_paper.py --structure           # + structural uncertainty (~10 min)
    python scripts/reproduce_paper.py --structure-only --out DIR   # DIR/structure.md only
    python scripts/reproduce_paper.py --swarms              # + lossy links and moving robots (~4 min)

Every figure comes out of the ``torchfield`` app itself -- the paper's runs are the named
experiments in ``conf/experiment/``, composed with Hydra's compose API and run by the same
job function as ``python -m torchfield`` -- so the report checks the configs that users run:

- Figs. "estimate chain" / "estimate grid": experiment=paper_chain / paper_grid (N = 100,
  k = 30, T = 50 s, 10 Hz), solved by CG on the adjoint gradient, checked against the exact x*;
- Fig. "estimate grid_saline": experiment=paper_salinity;
- Figs. "bound 100" / "bound 10000": mode=observability, observability.n=100 / 10000;
- Fig. "performance": the Laplacian energy vs N;
- beyond the paper: metrics vs error, the error-vs-ratio sweep over N = 100, 400, 2500
  (experiment=paper_sweep, a real Hydra multirun on the joblib launcher, then
  torchfield-collect) and noisy runs over 5 seeds with 95 % intervals (experiment=noise_seeds).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def compose_and_run(overrides, outdir, threads):
    """One app job, in-process: Hydra's compose API, then the app's job function."""
    from hydra import compose, initialize_config_dir

    from torchfield.app.config import register, to_config
    from torchfield.app.main import config_dir
    from torchfield.app.run import run_job

    register()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3", job_name="reproduce"):
        cfg = compose(config_name="config", overrides=[*overrides, f"threads={threads}"])
    return run_job(to_config(cfg), outdir)


def multirun(args, sweep_dir, jobs, log):
    """A Hydra sweep in a subprocess, on the joblib launcher, then collected."""
    from torchfield.app.collect import collect, report

    cmd = [sys.executable, "-m", "torchfield", "-m", *args, "plot=false", "threads=1",
           "hydra/launcher=joblib", f"hydra.launcher.n_jobs={jobs}", f"hydra.sweep.dir={sweep_dir}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    with open(log, "w") as f:
        p = subprocess.run(cmd, check=False, cwd=REPO, env=env, stdout=f, stderr=subprocess.STDOUT)
    res = collect(sweep_dir)
    text = report(res, Path(sweep_dir), 0.95)
    (Path(sweep_dir) / "collect.txt").write_text(text + "\n")
    return p.returncode, res, text


def pct(x):
    return "n/a" if x is None else f"{100 * x:.2f} %"


def rel(path: Path, out: Path) -> str:
    return os.path.relpath(path, out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "outputs" / "reproduction",
                    help="output folder (default: outputs/reproduction, git-ignored)")
    ap.add_argument("--jobs", type=int, default=2, help="parallel sweep jobs (default 2)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the in-process runs")
    ap.add_argument("--no-sweeps", action="store_true", help="skip the two multiruns (the paper's "
                    "figures only)")
    ap.add_argument("--no-noise", action="store_true", help="skip the noise study (lam rules, "
                    "posterior; about 90 s)")
    ap.add_argument("--structure", action="store_true", help="add the structural-uncertainty and "
                    "degree studies (model mismatch, observability radius vs N, degree-matched "
                    "networks; about 10 min on 2 CPUs)")
    ap.add_argument("--swarms", action="store_true", help="add the lossy-links and moving-robots "
                    "study (scripts/swarm_study.py; about 4 min on 2 CPUs)")
    ap.add_argument("--tracking", action="store_true", help="add the study of a field that changes "
                    "(scripts/tracking_study.py: per-window, filter and smoother against the "
                    "field's change per window; a few minutes on 2 CPUs)")
    ap.add_argument("--structure-only", action="store_true", help="run only the structural-"
                    "uncertainty and degree studies and write OUT/structure.md")
    a = ap.parse_args(argv)
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    if a.structure_only:
        S = structure_study(out)
        lines = []
        _structure_section(lines.append, S)
        _degree_section(lines.append, degree_study(out))
        _continuum_section(lines.append, continuum_study(out / "structure"))
        path = out / "structure.md"
        path.write_text("\n".join(lines) + "\n")
        print(f"[reproduce] wrote {path}")
        return 0
    t_all = time.perf_counter()
    times, R = {}, {}

    def step(name, fn):
        t0 = time.perf_counter()
        print(f"[reproduce] {name} ...", flush=True)
        R[name] = fn()
        times[name] = time.perf_counter() - t0
        print(f"[reproduce] {name}: {times[name]:.1f} s", flush=True)

    step("chain", lambda: compose_and_run(["experiment=paper_chain"], out / "estimate_chain", a.threads))
    step("grid", lambda: compose_and_run(["experiment=paper_grid"], out / "estimate_grid", a.threads))
    step("salinity", lambda: compose_and_run(["experiment=paper_salinity"], out / "estimate_grid_saline",
                                             a.threads))
    step("observability_100", lambda: compose_and_run(["experiment=paper_observability"],
                                                      out / "observability_n100", a.threads))
    step("observability_10000", lambda: compose_and_run(
        ["experiment=paper_observability", "observability.n=10000", "observability.figures=[trace_bounds]"],
        out / "observability_n10000", a.threads))
    if not a.no_sweeps:
        step("sweep", lambda: multirun(["experiment=paper_sweep"], out / "sweep_ratio_size", a.jobs,
                                       out / "sweep_ratio_size.log"))
        step("seeds", lambda: multirun(["experiment=noise_seeds"], out / "sweep_noise_seeds", a.jobs,
                                       out / "sweep_noise_seeds.log"))
    step("placement", lambda: placement_study(out / "placement", a.threads))
    if not a.no_noise:
        step("noise", lambda: noise_study(out / "noise"))
    if a.structure:
        step("structure", lambda: structure_study(out / "structure"))
        step("degree", lambda: degree_study(out / "structure"))
        step("continuum", lambda: continuum_study(out / "structure"))
    if a.swarms:
        from swarm_study import swarm_study

        step("swarms", lambda: swarm_study(out / "swarms"))
    if a.tracking:
        from tracking_study import tracking_study

        step("tracking", lambda: tracking_study(out / "tracking"))
    total = time.perf_counter() - t_all
    report_path = write_report(out, R, times, total)
    print(f"[reproduce] wrote {report_path} in {total:.0f} s")
    return 0


def _bounds_rows(tb: dict, ratios=(0.1, 0.3, 0.5, 1.0)):
    rows = []
    for target in ratios:
        i = min(range(len(tb["ratio"])), key=lambda j: abs(tb["ratio"][j] - target))
        c, g = tb["chain"], tb["grid"]
        rows.append((tb["ratio"][i], tb["k"][i], c["lower"][i], c["exact"][i], c["upper"][i],
                     g["lower"][i], g["exact"][i], g["upper"][i]))
    return rows


def _bounds_hold(tb: dict) -> bool:
    tol = 1e-9
    return all(lo <= ex * (1 + tol) and ex <= up * (1 + tol)
               for t in ("chain", "grid")
               for lo, ex, up in zip(tb[t]["lower"], tb[t]["exact"], tb[t]["upper"]))


def noise_study(outdir: Path) -> dict:
    """λ chosen from noisy data and the posterior (SPEC §7): scripts/noise_study.py's section."""
    md = outdir / "with_noise.md"
    p = subprocess.run([sys.executable, str(REPO / "scripts" / "noise_study.py"), "--outdir", str(outdir),
                        "--out", str(md)], capture_output=True, text=True)
    if p.returncode:
        raise RuntimeError(f"the noise study failed: {p.stderr.strip().splitlines()[-1:]}")
    return {"markdown": md.read_text()}


def placement_study(outdir: Path, threads: int) -> dict:
    """Which robots to read (SPEC §8): the chosen sets and the error / criteria vs k, N = 100."""
    from torchfield.analysis import placement_figure, placement_vs_k_figure

    return {"sets": placement_figure(outdir), "vs_k": placement_vs_k_figure(outdir)}


def structure_study(outdir: Path, radius_sizes=(9, 16, 25, 49, 100), restarts: int = 24) -> dict:
    """Structural uncertainty (docs/structure.md): reconstruction with nominal weights when the
    data came from perturbed ones (chain and grid, N = 100, the paper's k, T, rate, lam and field),
    and the observability radius of chain and grid vs N (first 30 % read, unit weights)."""
    import torchfield as tf
    from torchfield.io import write_json
    from torchfield.structure import model_mismatch, observability_radius

    outdir.mkdir(parents=True, exist_ok=True)
    res = {"mismatch": {}, "radius": [], "setup": {"k": 30, "T": 50.0, "rate": 10.0, "lam": 1e-6,
                                                  "trials": 3, "restarts": restarts}}
    for net in (tf.chain(100), tf.grid(10)):
        t0 = time.perf_counter()
        m = model_mismatch(net, net.first(30), tf.gaussian_field(net.positions), T=50.0, rate=10.0,
                           lam=1e-6, trials=3, seed=0, perturbations=(0.001, 0.003, 0.01, 0.03, 0.1, 0.3),
                           cuts=(1, 3))
        res["mismatch"][net.kind] = {"rows": m.rows, "table": m.table(), "seconds": time.perf_counter() - t0}
    for n in radius_sizes:
        for net in (tf.chain(n), tf.grid(round(n ** 0.5))):
            t0 = time.perf_counter()
            r = observability_radius(net, net.ratio(0.3), restarts=restarts)
            res["radius"].append({"network": net.name, "kind": net.kind, "n": net.n,
                                  "k": int(net.ratio(0.3).numel()), "radius": r.radius,
                                  "found": r.kind, "lower_bound": r.lower_bound,
                                  "mu": r.mu, "seconds": time.perf_counter() - t0})
    write_json(outdir / "structure.json", res)
    return res


def degree_study(outdir: Path, seeds=(0, 1, 2)) -> dict:
    """Degree or dimension? Chain- and grid-like networks with the same degrees (or mean degree)
    but other wiring, N = 100, the paper's k = 30 (first labels), T = 50 s, 10 Hz, lam = 1e-6,
    the Gaussian field at the robots' positions; exact minimiser x* (direct solve)."""
    import torchfield as tf
    from torchfield.io import write_json
    from torchfield.networks import configuration_model, random_regular, watts_strogatz

    outdir.mkdir(parents=True, exist_ok=True)
    g10, c100 = tf.grid(10), tf.chain(100)
    families = {
        "chain(100)": lambda s: c100,
        "ring(100)": lambda s: tf.ring(100),
        "Watts-Strogatz ring p=0.1": lambda s: watts_strogatz(tf.ring(100), 0.1, seed=s),
        "Watts-Strogatz ring p=0.3": lambda s: watts_strogatz(tf.ring(100), 0.3, seed=s),
        "grid(10x10)": lambda s: g10,
        "torus(10x10)": lambda s: tf.torus(10),
        "configuration, grid degrees": lambda s: configuration_model(g10.degrees, seed=s, positions=g10.positions),
        "random 4-regular": lambda s: random_regular(100, 4, seed=s, positions=g10.positions),
        "Watts-Strogatz torus p=0.1": lambda s: watts_strogatz(tf.torus(10), 0.1, seed=s),
        "Watts-Strogatz torus p=0.3": lambda s: watts_strogatz(tf.torus(10), 0.3, seed=s),
    }
    rows = []
    for name, make in families.items():
        random = not name.startswith(("chain", "ring", "grid", "torus"))
        errs, traces, l2s, degs = [], [], [], []
        for s in seeds if random else seeds[:1]:
            net = make(s)
            obs = tf.Observer(net, net.first(30), T=50.0, rate=10.0)
            x = tf.gaussian_field(net.positions)
            errs.append(float(tf.reconstruct(obs, obs.observe(x), lam=1e-6).relative_error(x)))
            traces.append(float(tf.gramian_trace(net, net.first(30), 50.0)))
            l2s.append(float(net.eigenvalues()[1]))
            degs.append(float(net.degrees.mean()))
        rows.append({"network": name, "draws": len(errs), "error": sum(errs) / len(errs),
                     "error_min": min(errs), "error_max": max(errs), "trace": sum(traces) / len(traces),
                     "lambda2": sum(l2s) / len(l2s), "mean_degree": sum(degs) / len(degs)})
    res = {"rows": rows, "seeds": list(seeds)}
    write_json(outdir / "degree.json", res)
    return res


def _degree_section(w, D: dict):
    w("## Degree or dimension? (beyond the paper; docs/structure.md)\n")
    w("Networks with the chain's or the grid's degrees (or mean degree) but other wiring; N = 100, the "
      "first 30 labels read (robots keep the grid's positions, so the same Gaussian field), T = 50 s, "
      f"10 Hz, lam = 1e-6, exact x*; random families: mean (min-max) over seeds {D['seeds']}. "
      "`torchfield.networks.configuration_model`, `random_regular`, `watts_strogatz`.\n")
    w("| network | mean degree | lambda_2 | tr W_O (s) | error |")
    w("|---|---|---|---|---|")
    for r in D["rows"]:
        spread = f" ({pct(r['error_min'])} - {pct(r['error_max'])})" if r["draws"] > 1 else ""
        w(f"| {r['network']} | {r['mean_degree']:.2f} | {r['lambda2']:.4f} | {r['trace']:.2f} | "
          f"{pct(r['error'])}{spread} |")
    by = {r["network"]: r for r in D["rows"]}
    low = [r["error"] for r in D["rows"] if r["mean_degree"] < 2.5]
    rnd4 = [by[k]["error"] for k in ("configuration, grid degrees", "random 4-regular",
                                     "Watts-Strogatz torus p=0.1", "Watts-Strogatz torus p=0.3")]
    lat = [by["grid(10x10)"]["error"], by["torus(10x10)"]["error"]]
    w(f"\nMean degree about 2 (chain, ring, rewired rings): errors {pct(min(low))} to {pct(max(low))}. Mean "
      f"degree 3.6-4 wired at random: {pct(min(rnd4))} to {pct(max(rnd4))}. The lattices at the same degrees: "
      f"grid {pct(lat[0])}, torus {pct(lat[1])}. "
      + ("Both matter: raising the degree with random wiring divides the error by about "
         f"{statistics.median(low) / statistics.median(rnd4):.1f} (medians), and the lattice wiring at the same "
         f"degrees divides it by a further {statistics.median(rnd4) / statistics.median(lat):.1f}, although the "
         "random graphs have the larger lambda_2."
         if max(rnd4) < min(low) and max(lat) < min(rnd4) else
         "The ordering is not one of degree alone; see the rows.") + "\n")


def continuum_study(outdir: Path | None = None, a: float = 0.3, taus=(0.05, 0.5),
                    sides=(10, 20, 40, 80, 160)) -> dict:
    """Lattice Gramian traces against the heat equation's (torchfield.structure.heat_strip_trace):
    chain(n) / grid(l) reading the strip of the first 30 % at T = tau n^2, trace / n^2; with
    ``outdir`` also the figure ``continuum.png`` (the convergence in 1-D, the constant offset in 2-D)."""
    from torchfield.structure import heat_strip_trace, lattice_strip_trace

    rows = []
    for tau in taus:
        h1 = heat_strip_trace(1, a, tau)
        for n in sides:
            l2 = lattice_strip_trace(2, n, a, tau)
            rows.append({"tau": tau, "side": n, "chain": lattice_strip_trace(1, n, a, tau), "heat_1d": h1,
                         "grid": l2, "heat_2d_truncated": heat_strip_trace(2, a, tau, modes=n)})
    out = {"a": a, "rows": rows}
    if outdir is not None:
        out["figure"] = _continuum_figure(Path(outdir), out)
    return out


def _continuum_figure(outdir: Path, C: dict) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir.mkdir(parents=True, exist_ok=True)
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    for tau in sorted({r["tau"] for r in C["rows"]}):
        rs = [r for r in C["rows"] if r["tau"] == tau]
        n = [r["side"] for r in rs]
        left.loglog(n, [abs(r["chain"] - r["heat_1d"]) for r in rs], "o-", label=f"tau = {tau:g}")
        right.semilogx(n, [r["grid"] - r["heat_2d_truncated"] for r in rs], "o-", label=f"tau = {tau:g}")
    n = sorted({r["side"] for r in C["rows"]})
    first = min(abs(r["chain"] - r["heat_1d"]) for r in C["rows"] if r["side"] == n[0])
    left.loglog(n, [first * (n[0] / m) ** 2 for m in n], "k:", label="slope -2")
    left.set(xlabel="robots n", ylabel="|chain trace - heat trace|", title="1-D: chain -> heat equation")
    right.set(xlabel="grid side l", ylabel="grid trace - series (l modes)",
              title="2-D: grid vs the truncated series")
    for ax in (left, right):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Gramian traces read on the strip [0, {C['a']:g}], T = tau n^2, divided by n^2", fontsize=10)
    fig.tight_layout()
    path = outdir / "continuum.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name


def _continuum_section(w, C: dict):
    w("## Continuum limit (beyond the paper; docs/structure.md)\n")
    w(f"Chain(n) and grid(l) as discretised heat equations on [0, 1] and [0, 1]^2 (Neumann), read on the "
      f"strip of the first a = {C['a']:g} (robots / rows), horizon T = tau n^2, trace / n^2 "
      "(`torchfield.structure.lattice_strip_trace`) against the Neumann-series trace of the heat equation "
      "(`heat_strip_trace`). In 1-D the series converges and the lattice converges to it at O(1/n^2). In "
      "2-D the continuum trace is infinite (it grows like (a / 4 pi) ln l with the modes kept): the "
      "lattice follows the series truncated at its own l modes, a constant apart.\n")
    w("| tau | n = l | chain | heat 1-D | chain - heat | grid | heat 2-D (l modes) | grid - series |")
    w("|---|---|---|---|---|---|---|---|")
    for r in C["rows"]:
        w(f"| {r['tau']:g} | {r['side']} | {r['chain']:.6f} | {r['heat_1d']:.6f} | {r['chain'] - r['heat_1d']:+.2e} "
          f"| {r['grid']:.5f} | {r['heat_2d_truncated']:.5f} | {r['grid'] - r['heat_2d_truncated']:+.5f} |")
    w("")
    if C.get("figure"):
        w(f"![continuum](structure/{C['figure']})\n")


def _structure_section(w, S: dict):
    st = S["setup"]
    w("## Structural uncertainty (beyond the paper; docs/structure.md)\n")
    w(f"**Model mismatch.** The data come from perturbed link weights (every link by +-p, random "
      f"signs; or links cut at random), the reconstruction uses the nominal unit weights (N = 100, "
      f"k = {st['k']}, T = {st['T']:g} s, {st['rate']:g} Hz, lam = {st['lam']:g}, the Gaussian field, "
      f"noiseless; mean of {st['trials']} draws; `torchfield.structure.model_mismatch`). "
      "\"first-order\" is x*_nominal + dx*/dw delta, the sensitivity from the Daleckii-Krein "
      "derivative of the series.\n")
    for kind, m in S["mismatch"].items():
        w(f"{kind}:\n")
        w(m["table"])
    c = {r["perturbation"]: r for r in S["mismatch"]["chain"]["rows"] if r["cut"] == 0}
    g = {r["perturbation"]: r for r in S["mismatch"]["grid"]["rows"] if r["cut"] == 0}
    w(f"At 1 % the grid's error grows from {pct(g[0.01]['baseline'])} to {pct(g[0.01]['error'])} "
      f"(x{g[0.01]['error'] / g[0.01]['baseline']:.1f}) and the chain's from {pct(c[0.01]['baseline'])} to "
      f"{pct(c[0.01]['error'])} (x{c[0.01]['error'] / c[0.01]['baseline']:.2f}); at 30 %: grid "
      f"{pct(g[0.3]['error'])}, chain {pct(c[0.3]['error'])}. The first-order prediction is within "
      f"{max(abs(r['predicted'] / r['error'] - 1) for r in g.values() if r['perturbation'] <= 0.01) * 100:.1f} % "
      "(grid) of the measured error up to 1 %; cut links lie outside it.\n")
    w(f"**Observability radius** (the smallest ||delta||_2 of a weight change on existing links that makes "
      f"the network unobservable; first 30 % of the robots read; unit weights; {st['restarts']} restarts; "
      "`torchfield.structure.observability_radius`). `radius` is the best change found (an upper bound, "
      "verified: its mode is an exact eigenvector of L(w + delta) that the sensors do not see); "
      "`lower bound` is certified (unstructured distance / norm bound).\n")
    w("| network | N | k | radius | found by | lower bound | seconds |")
    w("|---|---|---|---|---|---|---|")
    for r in S["radius"]:
        w(f"| {r['network']} | {r['n']} | {r['k']} | {r['radius']:.4f} | {r['found']} | "
          f"{r['lower_bound']:.2e} | {r['seconds']:.1f} |")
    chains = [r for r in S["radius"] if r["kind"] == "chain"]
    if chains and all(abs(r["radius"] - 1.0) < 1e-9 for r in chains):
        w("\nEvery chain read at one end has radius 1, its weakest link (a Jacobi matrix's eigenvector "
          "with a zero first entry vanishes, so a link must be cut).\n")
    grids = [r for r in S["radius"] if r["kind"] == "grid"]
    if grids:
        w("Grids: " + ", ".join(f"N = {r['n']}: {r['radius']:.3f} ({r['found']})" for r in grids)
          + "; 'cut' means no weight change below the cheapest cut (isolating a corner, sqrt(2)) was "
          "found.\n")


def _placement_section(w, P: dict, out: Path):
    sets, vk = P["sets"], P["vs_k"]
    s = sets["sets"]
    w("## Which robots to read (beyond the paper; SPEC §8)\n")
    w(f"The paper reads the first k = {sets['k']} robots. Keeping N = {sets['n']}, k = {sets['k']}, "
      f"T = {sets['T']:g} s, {sets['rate']:g} Hz, lam = {sets['lam']:g} and the noiseless Gaussian field, "
      "only *which* robots are read changes (exact minimiser x*; greedy + swap for each criterion, "
      "`torchfield.placement.place_sensors`):\n")
    w("| set | chain error | grid error | chain tr W_O (s) | grid tr W_O (s) | chain log det(G+λI) | grid log det(G+λI) |")
    w("|---|---|---|---|---|---|---|")
    for name in ("first", "spread", "trace", "dopt", "aopt", "eopt"):
        c, g = s["chain"][name], s["grid"][name]
        w(f"| {name} | {pct(c['error'])} | {pct(g['error'])} | {c['trace']:.2f} | {g['trace']:.2f} | "
          f"{c['dopt']:.1f} | {g['dopt']:.1f} |")
    c, g = s["chain"], s["grid"]
    best_c = min(v["error"] for v in c.values())
    best_g = min(v["error"] for v in g.values())
    w(f"\nWith the paper's first {sets['k']} robots the chain errs {pct(c['first']['error'])} against the grid's "
      f"{pct(g['first']['error'])}. With D-optimal robots the chain errs {pct(c['dopt']['error'])} and the grid "
      f"{pct(g['dopt']['error'])}; evenly spread robots give {pct(c['spread']['error'])} and "
      f"{pct(g['spread']['error'])}. **The paper's conclusion that a grid beats a chain is a statement about "
      "reading the first k robots, not about the topologies**: read well-chosen robots and the chain "
      f"reconstructs this field about as well as the grid (best of these sets: chain {pct(best_c)}, grid "
      f"{pct(best_g)}). Maximising the trace of W_O, the paper's degree of observability, errs "
      f"{pct(c['trace']['error'])} on the chain and {pct(g['trace']['error'])} on the grid: the trace does not "
      "measure what the reconstruction needs.\n")
    sp = vk["spearman"]
    w(f"Across every set tried (first-k, {vk['seeds']} random, spread, D- and A-optimal; k = "
      f"{', '.join(map(str, vk['ks']))}; both topologies), the Spearman rank correlation of each metric with "
      f"the mean error over {vk['n_fields'] + 1} smooth fields (negative = predictive; A's sign flipped since it "
      f"is minimised): tr W_O {sp['trace']:+.2f}, log det(G+λI) {sp['dopt']:+.2f}, tr (G+λI)^-1 "
      f"{sp['aopt']:+.2f}, λ_min(G+λI) {sp['eopt']:+.2f}.\n")
    for key in ("sets", "vs_k"):
        png = Path(P[key]["files"]["png"])
        w(f"Figure: [{rel(png, out)}]({rel(png, out)})\n")


def write_report(out: Path, R: dict, times: dict, total: float) -> Path:
    ch, gr, sal = R["chain"], R["grid"], R["salinity"]
    o100, o10k = R["observability_100"]["figures"], R["observability_10000"]["figures"]
    tb100, tb10k, en, mve = o100["trace_bounds"], o10k["trace_bounds"], o100["energy"], o100["metrics_vs_error"]
    L = []
    w = L.append
    w("# Reproduction of Ramachandran & Berman, \"The Effect of Communication Topology on Scalar "
      "Field Estimation by Networked Robotic Swarms\"\n")
    w(f"Generated by `python scripts/reproduce_paper.py` in {total:.0f} s "
      f"(torch {ch['torch']}, {ch['dtype']}, {ch['device']}). The paper states its results "
      "qualitatively, from figures; each claim is quoted beside the number that tests it. "
      "Relative errors are ||x_hat - x|| / ||x||; each solve states its route and its "
      "`error_bound`, a bound on its distance to the exact minimiser x* of the same objective "
      "(docs/accuracy.md).\n")

    w("## Figs. \"estimate chain\" and \"estimate grid\": Gaussian field, N = 100, k = 30, T = 50 s, 10 Hz\n")
    w("| | paper | torchfield | figure |")
    w("|---|---|---|---|")
    w(f"| chain | \"the system with the chain topology [is] practically unobservable\" | relative error "
      f"**{pct(ch['rel_error'])}**, max abs error {ch['max_abs_error']:.3f} (field max 1); {ch['route']}, "
      f"error bound {ch['error_bound']:.1e} | [{rel(out / 'estimate_chain/field.png', out)}]"
      f"({rel(out / 'estimate_chain/field.png', out)}) |")
    w(f"| grid | the grid reconstructs the field (Fig. \"estimate grid\") | relative error "
      f"**{pct(gr['rel_error'])}**, max abs error {gr['max_abs_error']:.3f}; {gr['route']}, "
      f"error bound {gr['error_bound']:.1e} | [{rel(out / 'estimate_grid/field.png', out)}]"
      f"({rel(out / 'estimate_grid/field.png', out)}) |")
    w(f"\nChain / grid error ratio: **{ch['rel_error'] / gr['rel_error']:.0f}x** on the same field, "
      "the same lattice sites and the same 30 accessible labels.\n")

    w("## Fig. \"estimate grid_saline\": Atlantic salinity at 25 m, grid N = 100, k = 30\n")
    meta = sal.get("field_meta", {})
    w("| paper | torchfield | figure |")
    w("|---|---|---|")
    w(f"| \"the estimated salinity field reproduces the key features of the actual field with reasonable "
      f"accuracy\" | relative error {pct(sal['rel_error'])}; against the field's variation "
      f"(||x_hat - x|| / ||x - mean||) **{pct(sal['rel_anomaly_error'])}**; rmse {sal['rmse']:.3f} psu, max abs "
      f"error {sal['max_abs_error']:.3f} psu; prior {sal['prior']} | "
      f"[{rel(out / 'estimate_grid_saline/field.png', out)}]({rel(out / 'estimate_grid_saline/field.png', out)}) |")
    if meta:
        w(f"\nData: {meta.get('box', '')}, {meta.get('product', '')}. {meta.get('interpolation', '')}\n")

    for n, tb in ((100, tb100), (10000, tb10k)):
        w(f"## Fig. \"bound {n}\": trace of the observability Gramian and Theorem 1's bounds, N = {n}\n")
        w("Paper: \"the average sensing effort required by the chain network is greater than that of the "
          "grid network\" (a larger trace for the chain), and lower <= tr W_O <= upper (Theorem 1).\n")
        w("| k/N | k | chain lower | chain exact | chain upper | grid lower | grid exact | grid upper | chain/grid |")
        w("|---|---|---|---|---|---|---|---|---|")
        for r, k, cl, ce, cu, gl, ge, gu in _bounds_rows(tb):
            w(f"| {r:g} | {k} | {cl:.4g} | {ce:.4g} | {cu:.4g} | {gl:.4g} | {ge:.4g} | {gu:.4g} | {ce / ge:.3g} |")
        ratio = tb["chain_over_grid"]
        w(f"\nChain trace > grid trace at {sum(x > 1 for x in ratio)} of {len(ratio)} sensor ratios "
          f"(equal at k = N); bounds hold at every ratio: **{_bounds_hold(tb)}**. "
          f"Figure: [{rel(Path(tb['files']['png']), out)}]({rel(Path(tb['files']['png']), out)})\n")

    w("## Fig. \"performance\": first-order Laplacian energy vs N\n")
    w("Paper: \"the grid network is more effective than the chain network at mitigating the effect of "
      "noise on the system output for a given number of nodes\" (lower energy is better).\n")
    w("| N | chain | (N^2 - 1)/12 | grid | chain/grid |")
    w("|---|---|---|---|---|")
    for i, n in enumerate(en["n"]):
        if n in (4, 100, 400, 2500, 10000, 1000000):
            w(f"| {n} | {en['chain'][i]:.6g} | {(n * n - 1) / 12:.6g} | {en['grid'][i]:.6g} | "
              f"{en['chain_over_grid'][i]:.3g} |")
    w(f"\nGrid lower at every N > 4 tested: **{all(c > g for n, c, g in zip(en['n'], en['chain'], en['grid']) if n > 4)}**; "
      f"log-log slopes chain {en['slope']['chain']:.2f} (closed form: 2), grid {en['slope']['grid']:.2f}. "
      f"Figure: [{rel(Path(en['files']['png']), out)}]({rel(Path(en['files']['png']), out)})\n")

    w("## Beyond the paper: which observability metric predicts the error (N = 100)\n")
    w(f"{mve['note']}. Spearman rank correlation of each metric with the error, pooled over both topologies "
      "(strongly negative = predictive):\n")
    w("| metric | Spearman |")
    w("|---|---|")
    for k, v in mve["spearman"].items():
        w(f"| {k} | {'n/a' if v is None or (isinstance(v, float) and math.isnan(v)) else f'{v:+.2f}'} |")
    w(f"\nFigure: [{rel(Path(mve['files']['png']), out)}]({rel(Path(mve['files']['png']), out)})\n")

    if "sweep" in R:
        rc, res, _ = R["sweep"]
        w("## Sweep: error vs sensor ratio, chain and grid, N = 100, 400, 2500\n")
        w("`python -m torchfield -m experiment=paper_sweep hydra/launcher=joblib` (24 jobs, direct solve), "
          f"then `torchfield-collect`: {res['counts']['finished']} finished, {res['counts']['failed']} failed, "
          f"{res['counts']['unfinished']} unfinished (exit code {rc}).\n")
        w("| network | N | " + " | ".join(f"k/N = {r}" for r in ("0.1", "0.2", "0.3", "0.5")) + " |")
        w("|---|---|---|---|---|---|")
        by = {(g["network"], g["network.n"], g["sensors.ratio"]): g for g in res["groups"]}
        for net in ("chain", "grid"):
            for n in ("100", "400", "2500"):
                cells = [pct(by.get((net, n, r), {}).get("rel_error_mean")) for r in ("0.1", "0.2", "0.3", "0.5")]
                w(f"| {net} | {n} | " + " | ".join(cells) + " |")
        png = Path(res["files"].get("plot", ""))
        w(f"\nFigure: [{rel(png, out)}]({rel(png, out)}); table: {rel(Path(res['files']['jobs']), out)}\n")
    if "seeds" in R:
        rc, res, _ = R["seeds"]
        w("## Noisy measurements (sigma = 0.01, lam = 1e-3) over 5 seeds: mean and 95 % t-interval\n")
        w(f"`python -m torchfield -m experiment=noise_seeds` (30 jobs): {res['counts']['finished']} finished, "
          f"{res['counts']['failed']} failed.\n")
        w("| network | k/N | n | rel_error mean | 95 % CI |")
        w("|---|---|---|---|---|")
        for g in sorted(res["groups"], key=lambda g: (g["network"], float(g["sensors.ratio"]))):
            w(f"| {g['network']} | {g['sensors.ratio']} | {g['n']} | {pct(g['rel_error_mean'])} | "
              f"[{pct(g['rel_error_ci_low'])}, {pct(g['rel_error_ci_high'])}] |")
        png = Path(res["files"].get("plot", ""))
        w(f"\nFigure: [{rel(png, out)}]({rel(png, out)})\n")

    if "placement" in R:
        _placement_section(w, R["placement"], out)

    if "noise" in R:
        w(R["noise"]["markdown"].strip() + "\n")

    if "structure" in R:
        _structure_section(w, R["structure"])
    if "swarms" in R:
        from swarm_study import swarm_section

        swarm_section(w, R["swarms"])
    if "tracking" in R:
        from tracking_study import tracking_section

        tracking_section(w, R["tracking"])
    if "degree" in R:
        _degree_section(w, R["degree"])
    if "continuum" in R:
        _continuum_section(w, R["continuum"])
    w("## Timings\n")
    w("| step | seconds |")
    w("|---|---|")
    for k, v in times.items():
        w(f"| {k} | {v:.1f} |")
    w(f"| total | {total:.1f} |\n")
    path = out / "REPORT.md"
    tmp = path.with_name(".REPORT.md.tmp")
    tmp.write_text("\n".join(L) + "\n")
    tmp.replace(path)
    json_path = out / "report.json"
    from torchfield.io import write_json

    write_json(json_path, {k: (v if not isinstance(v, tuple) else {"returncode": v[0], "counts": v[1]["counts"]})
                           for k, v in R.items()} | {"seconds": times, "total_seconds": total})
    return path


if __name__ == "__main__":
    sys.exit(main())
