"""One command for a machine with a CUDA device: run the CUDA tests, then time the core paths.

1. ``pytest -m gpu`` on the test files that hold CUDA-marked tests (a subprocess); the
   pass / fail / skip counts go into the report.
2. A benchmark table on grids of N = 100, 1024, 4096, 16384 robots (``tf.grid(l)``), T = 50 s
   at 10 Hz (M = 500), lam = 1e-6, B = 1, 64, 1024 Gaussian-bump fields, float32 and
   float64, propagators ``spectral`` and ``chebyshev``, two accessible sets of the same size
   k ~ 0.1 N: ``rows`` (the first round(l / 10) whole rows, the ``rows`` form of G) and
   ``scattered`` (``net.random(k, seed=0)``). Per configuration: one gradient
   (``obs.gradient``) and ``tf.reconstruct`` with ``method="auto"`` and ``method="cg"``.
   Each reconstruct row records the median time, the route, the largest ``error_bound`` and
   ``residual``, how many fields converged, and the distance to the exact minimiser for the
   same data (a float64 Cholesky solve on the CPU, up to N = 4096).

Every device (``--device cuda,cpu`` runs both, the CPU with the smaller share) has a time
budget. Before a row runs, its memory and time are predicted from the rows already measured;
a row that does not fit the device's free memory or its allowance is skipped and the reason
printed. Matrix-free CG (``cg/sweep``: the chebyshev propagator, or N above the matrix forms)
gets ``max_iter`` bounded to what its allowance buys instead; such rows are marked
``bounded`` and their ``converged`` count says what that cost.

    python scripts/gpu_check.py                          # on a CUDA machine: tests + cuda,cpu table
    python scripts/gpu_check.py --device cpu --quick     # the same code path, tiny sizes (< 1 min)
    python scripts/gpu_check.py --sizes 100,1024 --batches 1,64 --out results/
    python scripts/gpu_check.py --device cpu --quick --no-budget   # every row, whatever the clock says

3. The routes beyond the core table (lost samples, a switching schedule, a prior covariance,
   the kernel-SVD and band lam routes, the rows form streamed block by block as at
   N = 10^6, placement on a schedule), each on every device against the same call on the CPU in float64.

Writes ``DIR/gpu_check.json`` and ``DIR/gpu_check.md`` (``--out DIR``, default ``gpu_check/``).
Exit status 1 when a CUDA test failed or a row raised.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import torch

import torchfield as tf
from torchfield.memory import available_bytes
from torchfield.normal import resolve_form
from torchfield.solvers import SOLVERS

ROOT = Path(__file__).resolve().parent.parent
T, RATE, LAM = 50.0, 10.0, 1e-6
M = round(T * RATE)
#: The float64 CPU reference (Cholesky of G + lam I) runs up to this N.
REF_MAX_N = 4096
#: Inner float32 CG iterations per refinement step (torchfield.solvers._refined).
INNER_CG = 50
#: Share of the free device memory a row may plan to use.
MEMORY_FRACTION = 0.7


# ----------------------------------------------------------------------------- helpers
def sync(device: torch.device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device) -> tuple[float, object]:
    sync(device)
    t0 = time.perf_counter()
    out = fn()
    sync(device)
    return time.perf_counter() - t0, out


def free_bytes(device: torch.device) -> int:
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    return int(available_bytes() or 8 * 2**30)


def fields(net, B: int) -> torch.Tensor:
    """B Gaussian bumps (width 0.15) on the unit square, (B, N) float64 on the CPU; the first
    is the paper's bump at (0.5, 0.5), the others have seeded centres in [0.3, 0.7]^2."""
    g = torch.Generator().manual_seed(0)
    centres = 0.3 + 0.4 * torch.rand(B, 2, generator=g, dtype=torch.float64)
    centres[0] = 0.5
    p = net.positions.to(torch.float64)
    return torch.exp(-((p[None] - centres[:, None]) ** 2).sum(-1) / (2 * 0.15**2))


def accessible_sets(net, l: int) -> dict:
    """``rows``: the first round(l / 10) whole rows (k ~ 0.1 N, the rows form of G);
    ``scattered``: as many robots drawn uniformly (seed 0)."""
    k = l * max(1, round(l / 10))
    return {"rows": net.first(k), "scattered": net.random(k, seed=0)}


def series_bytes(B, k, itemsize):
    return B * (M + 1) * k * itemsize


def form_of(obs, method: str) -> str:
    """The form of G the solve will use (``rows``, ``modal``, ``dense`` or ``sweep``)."""
    if method == "cg":
        return resolve_form(obs, "auto")  # operator="auto"
    if method == "direct":
        return resolve_form(obs, "matrix")
    return resolve_form(obs, "auto")


def estimate_memory(n, l, k, B, dtype, form, refine) -> int:
    """A rough planning estimate of a row's peak (bytes): the series (data, residuals,
    weighted residuals, their float64 twins where refinement runs), one block of 64 sampled
    states per field, and the matrix form of G (and its factor; twice with refinement)."""
    item = torch.finfo(dtype).bits // 8
    est = series_bytes(B, k, 8) + 4 * series_bytes(B, k, item) + 3 * 64 * B * n * item
    if refine:
        est += 3 * series_bytes(B, k, 8) + 3 * 64 * B * n * 8
    if form in ("modal", "dense"):
        est += 3 * n * n * item + (3 * n * n * 8 if refine else 0)
    elif form == "rows":
        est += 3 * n * l * item + (3 * n * l * 8 if refine else 0)
    return int(est)


def fmt_s(s):
    if s is None:
        return "—"
    return f"{s * 1e3:.1f} ms" if s < 1 else f"{s:.2f} s"


def fmt_e(v):
    if v is None:
        return "—"
    return "inf" if not math.isfinite(v) else f"{v:.1e}"


# ------------------------------------------------------------------------------- tests
def run_cuda_tests(timeout: float) -> dict:
    """``pytest -m gpu`` on every test file that mentions the gpu marker; counts from JUnit XML."""
    files = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "tests").glob("test_*.py")
                   if "pytest.mark.gpu" in p.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "junit.xml"
        cmd = [sys.executable, "-m", "pytest", "-m", "gpu", "-q", "-p", "no:cacheprovider",
               f"--junitxml={xml}", *files]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
            rc, tail = proc.returncode, (proc.stdout + proc.stderr)[-3000:]
        except subprocess.TimeoutExpired as e:
            rc, tail = -1, f"timed out after {timeout:.0f} s\n{(e.stdout or '')[-2000:]}"
        out = {"command": " ".join(cmd[1:3] + cmd[3:6] + files), "files": files, "rc": rc,
               "seconds": time.perf_counter() - t0, "tail": tail}
        counts = dict(tests=0, failures=0, errors=0, skipped=0)
        if xml.exists():
            for suite in ET.parse(xml).getroot().iter("testsuite"):
                for key in counts:
                    counts[key] += int(suite.get(key, 0))
        counts["passed"] = counts["tests"] - counts["failures"] - counts["errors"] - counts["skipped"]
        out.update(counts)
        # Deselected tests are not in the XML: the summary line has them.
        m = re.search(r"(\d+) deselected", tail)
        out["deselected"] = int(m.group(1)) if m else 0
    return out


# --------------------------------------------------------------------------- references
class References:
    """Exact minimisers for given data: ``x* = (G + lam I)^-1 b`` in float64 on the CPU, with
    ``b = sum_m w_m exp(-L t_m) C^T y_m`` from a float64 spectral (exact) sweep on the device."""

    def __init__(self, max_n: int):
        self.max_n = max_n
        self.cpu_obs = {}
        self.seconds = {}

    def available(self, n):
        return n <= self.max_n

    def solve(self, key, net, acc, b_cpu):
        if key not in self.cpu_obs:
            self.cpu_obs[key] = tf.Observer(net, acc, T=T, rate=RATE, propagator="spectral")
        ne = self.cpu_obs[key].normal_equations(LAM, "matrix")
        t0 = time.perf_counter()
        with torch.no_grad():
            b3 = b_cpu[None]
            x = ne.solve(b3)
            x = x + ne.solve(b3 - ne.matvec(x))
        self.seconds[key] = self.seconds.get(key, 0.0) + time.perf_counter() - t0
        return x[0]


# --------------------------------------------------------------------------- benchmark
class Planner:
    """Predicts a row's first-call time from the rows of its family measured so far."""

    def __init__(self):
        self.seen = {}  # family -> (n, B, seconds, extra)

    def predict(self, family, n, B, power_n=1.0, power_b=0.75):
        if family not in self.seen:
            return None
        n0, b0, s0, extra = self.seen[family]
        return s0 * (n / n0) ** power_n * (max(B, b0) / b0) ** power_b, extra

    def record(self, family, n, B, seconds, extra=None):
        self.seen[family] = (n, B, seconds, extra)


def fits(allowance: float, per_call: float) -> float:
    """How many calls of ``per_call`` seconds ``allowance`` buys (inf without a budget)."""
    return math.inf if math.isinf(allowance) else allowance / max(per_call, 1e-9)


def median_repeats(fn, device, first_s, repeats, allowance):
    """Median of up to ``repeats`` further calls, as many as ``allowance`` seconds allow."""
    r = repeats if first_s <= 0 else int(min(repeats, fits(allowance, first_s)))
    times, out = [], None
    for _ in range(max(0, r)):
        s, out = timed(fn, device)
        times.append(s)
    return (statistics.median(times) if times else first_s), len(times), out


def run_device(device, args, refs: References, budget: float, log) -> tuple[list, list]:
    rows, skipped = [], []
    deadline = time.perf_counter() + budget
    planner = Planner()
    dtypes = {"float64": torch.float64, "float32": torch.float32}
    configs = [(n, accname, prop, dname, B)
               for n in args.sizes for accname in args.accessible for prop in args.props
               for dname in args.dtypes for B in args.batches]
    per_config = 1 + len(args.methods)

    def skip(cfg, what, why):
        n, accname, prop, dname, B = cfg
        entry = dict(device=device.type, n=n, accessible=accname, propagator=prop, dtype=dname,
                     B=B, what=what, reason=why)
        skipped.append(entry)
        log(f"  skip {device.type} N={n} {accname} {prop} {dname} B={B} {what}: {why}")

    for idx, cfg in enumerate(configs):
        n, accname, prop, dname, B = cfg
        left = deadline - time.perf_counter()
        if left <= 0:
            skip(cfg, "all", f"the {device.type} budget of {budget:.0f} s is spent")
            continue
        # A row may use up to 3x its even share of what is left, never more than --row-budget.
        allowance = min(args.row_budget, 3 * left / ((len(configs) - idx) * per_config))
        l = round(math.sqrt(n))
        if l * l != n:
            skip(cfg, "all", f"N = {n} is not a square grid")
            continue
        net = tf.grid(l)
        acc = accessible_sets(net, l)[accname]
        k = acc.numel()
        dtype = dtypes[dname]
        refine = dtype == torch.float32
        try:
            t_setup, obs = timed(lambda: tf.Observer(net, acc, T=T, rate=RATE, propagator=prop,
                                                     dtype=dtype, device=device), device)
        except Exception as e:  # noqa: BLE001 - report and go on
            skip(cfg, "all", f"observer failed: {type(e).__name__}: {e}")
            continue
        forms = {m: form_of(obs, m) for m in args.methods}
        need = max(estimate_memory(n, l, k, B, dtype, forms[m], refine) for m in args.methods)
        free = free_bytes(device)
        if need > MEMORY_FRACTION * free:
            skip(cfg, "all", f"estimated {need / 2**30:.1f} GiB > {MEMORY_FRACTION:.0%} of "
                 f"{free / 2**30:.1f} GiB free")
            obs = None
            continue
        base = dict(device=device.type, n=n, side=l, accessible=accname, k=k, B=B, dtype=dname,
                    propagator=prop, propagator_resolved=obs.propagator_name, setup_s=t_setup)
        # Data: an exact (float64 spectral) forward sweep of the same fields on this device.
        X = fields(net, B)
        obs64 = tf.Observer(net, acc, T=T, rate=RATE, propagator="spectral", device=device)
        with torch.no_grad():
            y64 = obs64.observe(X.to(device))
            y = y64.to(dtype)
        del y64
        # Gradient at the prior (zero field).
        gfam = ("gradient", accname, prop, dname)
        pred = planner.predict(gfam, n, B)
        if pred is not None and pred[0] > allowance:
            skip(cfg, "gradient", f"predicted {fmt_s(pred[0])} > allowance {fmt_s(allowance)}")
            t_grad = pred[0]
        else:
            x = torch.zeros(B, n, dtype=dtype, device=device)
            try:
                first, _ = timed(lambda: obs.gradient(x, y, LAM), device)
                sec, reps, _ = median_repeats(lambda: obs.gradient(x, y, LAM), device, first,
                                              args.repeats, allowance - first)
                t_grad = sec if reps else first
                planner.record(gfam, n, B, t_grad)
                rows.append(dict(base, what="gradient", method="adjoint", route="sweep",
                                 seconds=t_grad, first_s=first, repeats=reps))
                log(f"  {device.type} N={n} {accname} {prop} {dname} B={B} gradient "
                    f"{fmt_s(t_grad)} (first {fmt_s(first)})")
            except Exception as e:  # noqa: BLE001
                rows.append(dict(base, what="gradient", error=f"{type(e).__name__}: {e}"))
                log(f"  ERROR gradient: {type(e).__name__}: {e}")
                t_grad = None
        # Reference minimiser for this data (CPU float64), where cheap.
        x_ref = None
        ref_ok = refs.available(n) and not args.no_reference
        routes_done = {}
        for method in args.methods:
            form = forms[method]
            what = f"reconstruct/{method}"
            solver = "direct" if method == "direct" or (method == "auto" and form != "sweep") \
                else "cg" if method in ("auto", "cg") else method
            if (solver, form) in routes_done:
                skip(cfg, what, f"same route ({solver}/{form}) as method={routes_done[solver, form]}")
                continue
            fam = ("reconstruct", accname, prop, dname, form, method)
            opts = {}
            if form == "sweep":
                # Matrix-free CG: each iteration costs about one gradient (x 51 with refinement).
                if t_grad is None:
                    skip(cfg, what, "no gradient time to plan a matrix-free solve")
                    continue
                # max_iter is always set to what the allowance buys (when below the default).
                per_iter = t_grad * ((1 + INNER_CG) if refine else 1)
                cap = fits(allowance, per_iter) - 2
                if cap < 5:
                    skip(cfg, what, f"a CG iteration takes ~{fmt_s(per_iter)}: fewer than 5 fit "
                         f"in the allowance {fmt_s(allowance)}")
                    continue
                default_max = max(200, n) if refine else max(1000, 4 * n)
                if cap < default_max:
                    opts["max_iter"] = int(cap)
            else:
                power = {"rows": 2.0, "modal": 2.5, "dense": 2.5}[form]
                pred = planner.predict(fam, n, B, power_n=power)
                if pred is not None and pred[0] > allowance:
                    skip(cfg, what, f"predicted {fmt_s(pred[0])} > allowance {fmt_s(allowance)}")
                    continue
            call = lambda: tf.reconstruct(obs, y, LAM, method=method, **opts)
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    first, res = timed(call, device)
                    sec, reps, res2 = median_repeats(call, device, first, args.repeats,
                                                     allowance - first)
                res = res2 or res
            except Exception as e:  # noqa: BLE001
                rows.append(dict(base, what=what, method=method, error=f"{type(e).__name__}: {e}"))
                log(f"  ERROR {what}: {type(e).__name__}: {e}")
                continue
            routes_done[solver, form] = method
            iters = int(res.iterations.max())
            bounded = "max_iter" in opts and iters >= opts["max_iter"]
            planner.record(fam, n, B, first)
            row = dict(base, what=what, method=method, route=res.route, form=form,
                       seconds=sec if reps else first, first_s=first, repeats=reps,
                       max_error_bound=float(res.error_bound.max()),
                       max_residual=float(res.residual.max()),
                       converged=int(res.converged.sum()), fields=res.converged.numel(),
                       iterations=iters, bounded=bounded, max_iter=opts.get("max_iter"),
                       accuracy_warnings=sum(issubclass(w.category, tf.AccuracyWarning)
                                             for w in caught),
                       device_checks=dict(x0=str(res.x0.device), iterations=str(res.iterations.device),
                                          converged=str(res.converged.device)),
                       dist_to_exact=None)
            if ref_ok:
                try:
                    if x_ref is None:
                        with torch.no_grad():
                            ne = obs64.normal_equations(0.0, "sweep")
                            b = ne.rhs(y.to(device, torch.float64)[None])[0].cpu()
                        x_ref = refs.solve((n, accname), net, acc, b)
                    d = (res.x0.detach().cpu().double() - x_ref).norm(dim=-1) / x_ref.norm(dim=-1)
                    row["dist_to_exact"] = float(d.max())
                    row["dist_within_bound"] = bool((d <= res.error_bound.cpu().double()).all())
                except Exception as e:  # noqa: BLE001
                    row["reference_error"] = f"{type(e).__name__}: {e}"
                    ref_ok = False
            rows.append(row)
            log(f"  {device.type} N={n} {accname} {prop} {dname} B={B} {method:4s} {res.route:22s} "
                f"{fmt_s(row['seconds'])} (first {fmt_s(first)}) eb {fmt_e(row['max_error_bound'])} "
                f"dist {fmt_e(row['dist_to_exact'])} conv {row['converged']}/{row['fields']}"
                + (f" [max_iter {opts['max_iter']}]" if bounded else ""))
        obs = obs64 = y = None  # free the device memory before the next row
        if device.type == "cuda":
            torch.cuda.empty_cache()
    return rows, skipped


# ------------------------------------------------------------------------------ output
def run_routes(device: torch.device, quick: bool, log) -> list:
    """The routes beyond the core table, each timed on ``device`` and checked against the same
    call on the CPU in float64: lost samples (30 % i.i.d.), a switching schedule, a prior
    covariance, the kernel-SVD and band lam routes, the streamed rows form and placement
    on a schedule.
    A row records the seconds, the route, the certificate and the largest difference to the CPU."""
    l = 10 if quick else 40
    net = tf.grid(l)
    k = max(4, net.n // 10)
    g = torch.Generator().manual_seed(0)
    acc = net.random(k, seed=0)
    x = tf.gaussian_field(net.positions)
    other = tf.from_edges(net.edges.flip(0)[: net.num_edges // 2], net.n, name="half",
                          positions=net.positions, allow_empty=True)
    sched = tf.switching([net, other, net], [0.0, 15.0, 30.0])
    mask = torch.rand(M + 1, k, generator=g) > 0.3
    C = tf.placement.prior_covariance(net, 0.2, 0.3)
    noisy = tf.Observer(net, acc).observe(x, noise=0.01, generator=g)  # one draw for both devices

    def recon(obs, **kw):
        return tf.reconstruct(obs, obs.observe(x.to(obs.device)), **kw)

    cases = {
        "lost samples (30 %)": lambda d: recon(tf.Observer(net, acc, device=d, mask=mask.to(d))),
        "switching schedule": lambda d: recon(tf.Observer(sched, acc, device=d)),
        "prior covariance": lambda d: recon(tf.Observer(net, acc, device=d), prior_cov=C.to(d),
                                            sigma=0.01),
        "rows form, streamed": lambda d: recon(tf.Observer(net, net.ratio(0.1), device=d)),
        "lam by GCV, kernel-SVD": lambda d: tf.choose_lam(
            tf.Observer(net, acc, device=d), noisy.to(d), "gcv", route="kernel-svd"),
        # the panels run on the device, the band's eigenvalues and solves in the CPU's LAPACK
        "lam by GCV, band": lambda d: tf.choose_lam(
            tf.Observer(net, acc, device=d), noisy.to(d), "gcv", route="band"),
        "placement on a schedule": lambda d: tf.place_sensors(sched, 4, T=5.0, bound=False),
    }
    rows = []
    for what, run in cases.items():
        row = {"device": device.type, "what": what, "n": net.n}
        from torchfield.normal import forms

        keep = forms.CACHE_ELEMENTS
        try:
            if what == "rows form, streamed":  # as at N = 10^6: nothing kept between calls
                forms.CACHE_ELEMENTS = 1
            t0 = time.perf_counter()
            out = run(device)
            sync(device)
            row["seconds"] = time.perf_counter() - t0
            ref = run(torch.device("cpu"))
            if hasattr(out, "accessible"):  # a Placement
                row.update(route=out.info.get("model", ""), diff_to_cpu=float(out.value - ref.value))
            elif hasattr(out, "x0"):
                row.update(route=out.route, max_error_bound=float(out.error_bound.max()),
                           converged=bool(out.converged.all()),
                           diff_to_cpu=float((out.x0.cpu().double() - ref.x0.double()).abs().max()))
            else:  # a LamChoice
                row.update(route=out.info.get("route", ""),
                           diff_to_cpu=float(abs(float(out.lam) - float(ref.lam)) / float(ref.lam)))
        except Exception as e:  # noqa: BLE001 - a row that raises is reported, not fatal
            row["error"] = f"{type(e).__name__}: {e}"
        finally:
            forms.CACHE_ELEMENTS = keep
        log(f"  {device.type} routes: {what}: {row.get('seconds', 0):.2f} s {row.get('route', '')} "
            f"{row.get('error', '')}")
        rows.append(row)
    return rows


def routes_markdown(rows) -> str:
    out = ["\nRoutes beyond the core table (each against the same call on the CPU, float64):\n",
           "| device | N | what | route | time | max error_bound | converged | difference to CPU |",
           "|---|---:|---|---|---:|---:|---|---:|"]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['device']} | {r['n']} | {r['what']} | error: {r['error']} | | | | |")
            continue
        out.append(f"| {r['device']} | {r['n']} | {r['what']} | {r.get('route', '')} | "
                   f"{fmt_s(r['seconds'])} | {fmt_e(r.get('max_error_bound'))} | "
                   f"{r.get('converged', '')} | {fmt_e(r.get('diff_to_cpu'))} |")
    return "\n".join(out) + "\n"


def markdown(report) -> str:
    rows = [r for r in report["rows"] if "error" not in r]
    devs = report["devices"]
    key = lambda r: (r["n"], r["accessible"], r["propagator"], r["dtype"], r["B"], r["what"])
    by = {}
    for r in rows:
        by.setdefault(key(r), {})[r["device"]] = r
    out = []
    t = report["tests"]
    if t:
        out.append(f"CUDA tests (`{t['command']}`): {t['passed']} passed, {t['failures']} failed, "
                   f"{t['errors']} errors, {t['skipped']} skipped in {t['seconds']:.0f} s.\n")
    m = report["machine"]
    out.append(f"Machine: {m.get('cuda_device') or 'no CUDA device'}; host {m['processor'] or m['platform']}, "
               f"{m['cpus']} CPUs, torch {m['torch']}, CPU threads {m['threads']}.\n")
    head = ["N", "acc", "prop", "dtype", "B", "what", "route"]
    for d in devs:
        head.append(f"{d} time")
    if len(devs) > 1:
        head.append(f"{devs[-1]}/{devs[0]}")
    head += ["max error_bound", "max residual", "converged", "dist to exact"]
    out.append("| " + " | ".join(head) + " |")
    out.append("|" + "|".join("---:" if h in ("N", "B") or "time" in h or "/" in h else "---"
                              for h in head) + "|")
    for k in sorted(by):
        rs = by[k]
        main = rs.get(devs[0]) or next(iter(rs.values()))
        route = main.get("route", "")
        if main.get("bounded"):
            route += f" (max_iter {main['max_iter']})"
        cells = [str(k[0]), k[1], k[2], k[3], str(k[4]), k[5].replace("reconstruct/", "rec "), route]
        for d in devs:
            cells.append(fmt_s(rs[d]["seconds"]) if d in rs else "—")
        if len(devs) > 1:
            a, b = rs.get(devs[0]), rs.get(devs[-1])
            cells.append(f"{b['seconds'] / a['seconds']:.1f}×" if a and b and a["seconds"] > 0 else "—")
        if main["what"] == "gradient":
            cells += ["", "", "", ""]
        else:
            cells += [fmt_e(main["max_error_bound"]), fmt_e(main["max_residual"]),
                      f"{main['converged']}/{main['fields']}", fmt_e(main.get("dist_to_exact"))]
        out.append("| " + " | ".join(cells) + " |")
    if report["skipped"]:
        out.append("\nSkipped:\n")
        for s in report["skipped"]:
            out.append(f"- {s['device']} N={s['n']} {s['accessible']} {s['propagator']} {s['dtype']} "
                       f"B={s['B']} {s['what']}: {s['reason']}")
    errors = [r for r in report["rows"] if "error" in r]
    if errors:
        out.append("\nErrors:\n")
        for r in errors:
            out.append(f"- {r['device']} N={r['n']} {r['accessible']} {r['propagator']} {r['dtype']} "
                       f"B={r['B']} {r['what']}: {r['error']}")
    return "\n".join(out) + "\n"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None,
                   help="cuda, cpu or a comma list (default: cuda,cpu with CUDA, else cpu)")
    p.add_argument("--quick", action="store_true",
                   help="tiny sizes (N = 36, 100), B <= 8, one repeat: a smoke test in < 1 min")
    p.add_argument("--out", default="gpu_check", help="folder for gpu_check.json and gpu_check.md")
    p.add_argument("--sizes", help="comma list of N (squares), default 100,1024,4096,16384")
    p.add_argument("--batches", help="comma list of B, default 1,64,1024")
    p.add_argument("--props", default="spectral,chebyshev")
    p.add_argument("--dtypes", default="float32,float64")
    p.add_argument("--accessible", default="rows,scattered")
    p.add_argument("--methods", default="auto,cg")
    p.add_argument("--repeats", type=int, default=None, help="timed calls after the first (3; quick 1)")
    p.add_argument("--budget", type=float, default=None,
                   help="seconds for everything (default 270; quick 40)")
    p.add_argument("--row-budget", type=float, default=None,
                   help="most seconds one row may take (default 20; quick 4)")
    p.add_argument("--no-budget", action="store_true",
                   help="no time budget: every row runs in full (deterministic rows, e.g. for tests)")
    p.add_argument("--no-tests", action="store_true", help="skip the pytest -m gpu step")
    p.add_argument("--no-reference", action="store_true", help="skip the CPU float64 minimisers")
    p.add_argument("--no-routes", action="store_true",
                   help="skip the routes beyond the core table (lost samples, schedules, a prior "
                        "covariance, the kernel-SVD lam route, the streamed rows form, placement)")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU intra-op threads (default: all cores with CUDA, 1 in --device cpu)")
    a = p.parse_args(argv)
    ints = lambda s: [int(v) for v in s.split(",") if v]
    words = lambda s: [v.strip() for v in s.split(",") if v.strip()]
    a.sizes = ints(a.sizes) if a.sizes else ([36, 100] if a.quick else [100, 1024, 4096, 16384])
    a.batches = ints(a.batches) if a.batches else ([1, 8] if a.quick else [1, 64, 1024])
    if a.quick:
        a.batches = [b for b in a.batches if b <= 8] or [1]
    a.props, a.dtypes = words(a.props), words(a.dtypes)
    a.accessible, a.methods = words(a.accessible), words(a.methods)
    a.repeats = a.repeats if a.repeats is not None else (1 if a.quick else 3)
    a.budget = a.budget if a.budget is not None else (40.0 if a.quick else 270.0)
    a.row_budget = a.row_budget if a.row_budget is not None else (4.0 if a.quick else 20.0)
    if a.no_budget:
        a.budget = a.row_budget = math.inf
    if a.device is None:
        a.device = "cuda,cpu" if torch.cuda.is_available() else "cpu"
    a.devices = words(a.device)
    for d in a.devices:
        if d not in ("cuda", "cpu"):
            p.error(f"--device takes cuda and/or cpu, got {d!r}")
        if d == "cuda" and not torch.cuda.is_available():
            p.error("--device cuda: torch.cuda.is_available() is False (is this a CUDA build of torch?)")
    for name, allowed in (("props", ("spectral", "chebyshev", "eigh", "expm", "rk4", "auto")),
                          ("dtypes", ("float32", "float64")), ("accessible", ("rows", "scattered")),
                          ("methods", tuple(SOLVERS))):
        bad = [v for v in getattr(a, name) if v not in allowed]
        if bad:
            p.error(f"--{name}: unknown {bad}; choose from {list(allowed)}")
    return a


def main(argv=None) -> int:
    args = parse_args(argv)
    threads = args.threads or (os.cpu_count() if "cuda" in args.devices else 1)
    torch.set_num_threads(threads)
    start = time.perf_counter()
    log = lambda s: print(s, flush=True)
    machine = dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count(),
                   torch=torch.__version__, threads=torch.get_num_threads(),
                   cuda=torch.version.cuda, python=platform.python_version())
    if torch.cuda.is_available():
        props = torch.cuda.get_device_properties(0)
        machine.update(cuda_device=props.name, cuda_memory_gib=round(props.total_memory / 2**30, 1))
    log(f"machine: {machine}")
    tests = None
    if not args.no_tests:
        log("running the CUDA-marked tests (pytest -m gpu) ...")
        tests = run_cuda_tests(timeout=None if math.isinf(args.budget) else max(30.0, 0.4 * args.budget))
        log(f"  {tests['passed']} passed, {tests['failures']} failed, {tests['errors']} errors, "
            f"{tests['skipped']} skipped ({tests['seconds']:.1f} s)")
        if tests["failures"] or tests["errors"] or tests["rc"] not in (0, 5):
            log(tests["tail"])
    refs = References(0 if args.no_reference else REF_MAX_N)
    rows, skipped = [], []
    left = args.budget - (time.perf_counter() - start)
    shares = {"cuda": 0.65, "cpu": 0.35} if len(args.devices) > 1 else {args.devices[0]: 1.0}
    routes = []
    if not args.no_routes:
        for d in args.devices:
            log(f"routes beyond the core table on {d} ...")
            routes += run_routes(torch.device(d), args.quick, log)
    left = args.budget - (time.perf_counter() - start)
    for d in args.devices:
        budget = max(5.0, left * shares[d]) if d == args.devices[0] else \
            max(5.0, args.budget - (time.perf_counter() - start))
        log(f"benchmark on {d} (budget {budget:.0f} s): sizes {args.sizes}, B {args.batches}, "
            f"{args.props}, {args.dtypes}, accessible {args.accessible}, methods {args.methods}")
        r, s = run_device(torch.device(d), args, refs, budget, log)
        rows += r
        skipped += s
    report = dict(machine=machine, devices=args.devices,
                  args={k: (None if isinstance(v, float) and math.isinf(v) else v)
                        for k, v in vars(args).items() if k != "devices"},
                  problem=dict(T=T, rate=RATE, M=M, lam=LAM, network="grid(l)",
                               fields="Gaussian bumps, width 0.15",
                               accessible="rows: first round(l/10) whole rows; scattered: "
                                          "net.random(k, seed=0)"),
                  tests=tests, rows=rows, skipped=skipped, routes=routes,
                  reference_seconds={f"{k[0]}/{k[1]}": v for k, v in refs.seconds.items()},
                  seconds=time.perf_counter() - start)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "gpu_check.json").write_text(json.dumps(report, indent=1))
    table = markdown(report) + (routes_markdown(routes) if routes else "")
    (out / "gpu_check.md").write_text(table)
    print()
    print(table)
    print(f"wrote {out / 'gpu_check.json'} and {out / 'gpu_check.md'} in {report['seconds']:.0f} s")
    bad_tests = tests is not None and (tests["failures"] or tests["errors"] or tests["rc"] not in (0, 5))
    return 1 if bad_tests or any("error" in r for r in rows + routes) else 0


if __name__ == "__main__":
    sys.exit(main())
