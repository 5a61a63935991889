"""torchfield against general-purpose tools on the same problem: one gradient of J and one
reconstruction (SPEC §3).

Problems: grid 10 x 10 and 32 x 32, the first round(l/10) whole rows accessible
(``net.first(round(l / 10) * l)``: k = 10 and 96), T = 50 s at 10 Hz (M = 500), lam = 1e-6,
the Gaussian bump ``tf.gaussian_field(net.positions)``, noise-free data ``obs.observe(x)``.

Rows (each in a fresh subprocess, 1 thread; peak memory = the larger of the rise of
``ru_maxrss`` over the process's own set-up and tracemalloc's peak, which sees numpy's
allocations):

- ``torchfield``: ``obs.gradient`` (the hand adjoint), on one field and on B = 64 fields at
  once, and the default ``tf.reconstruct``;
- ``torchdiffeq``: ``odeint_adjoint`` (dopri5, rtol = atol = 1e-9) for the forward map,
  its adjoint ODE for the gradient; reconstruction by CG on the normal equations, each
  product ``A v = grad J(v) - grad J(0)`` one forward and one adjoint ODE solve;
- ``torchode``: dopri5 (same tolerances) on B = 64 different fields at once, autograd
  through the solver for the gradient (the time is for all 64; per field = time / 64);
- ``scipy``: ``scipy.sparse.linalg.expm_multiply`` for the forward map (all M + 1 samples
  in one call) and the adjoint recursion ``p <- expm(-L h) p + w_m C^T r_m``;
  ``scipy.sparse.linalg.cg`` on ``(G + lam I) x = b`` and ``lsqr`` on the stacked
  least-squares operator, both as LinearOperators.

The peer reconstructions are bounded: at most ``iters`` iterations, and none started after
``budget`` seconds (lsqr has no callback: its iteration bound is fitted to the budget from
the cost of one product pair). Every row is killed after ``--timeout`` s plus its budget
and then reported as "> T s" with the last iterate's error it printed.

Accuracy: gradients at x = 0.5 x_true + 0.1 (for the batched rows, that field scaled by
1..2) against the exact ``(G + lam I) x - b``; reconstructions against the exact minimiser
x*. Both from a dense float64 reference independent of torchfield (numpy ``eigh`` of L,
the sampled Gramian in closed form, ``scipy.linalg.solve``). The ratio column is
torchfield's time per field over the fastest peer's. The optional tools are imported only
where their rows run; a missing one is reported.

    python scripts/bench_peers.py                 # both grids (~8 min on 2 cores)
    python scripts/bench_peers.py --quick         # grid 10 x 10 only, 20 s budgets
    python scripts/bench_peers.py --json docs/bench_peers.json --md docs/bench_peers.md
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

T, RATE, LAM, RTOL = 50.0, 10.0, 1e-6, 1e-9
M = round(T * RATE)
TOOLS = ("torchfield", "torchdiffeq", "torchode", "scipy")


# ------------------------------------------------------------------------ shared set-up
def setup(side):
    import torch

    import torchfield as tf

    torch.set_num_threads(1)
    net = tf.grid(side)
    acc = net.first(round(side / 10) * side)  # the first round(side/10) whole rows
    obs = tf.Observer(net, acc, T=T, rate=RATE)
    x0 = tf.gaussian_field(net.positions)
    y = obs.observe(x0)
    L = net.dense_laplacian(torch.float64).numpy()
    w = np.full(M + 1, 1.0 / RATE)
    w[0] = w[-1] = 0.5 / RATE
    x_eval = 0.5 * x0 + 0.1  # gradients are evaluated here, not at 0
    return dict(net=net, acc=acc.numpy(), obs=obs, x0=x0, y=y, L=L, w=w, n=net.n,
                x_eval=x_eval)


def exact(P):
    """Dense float64 reference, from numpy's eigh of L (independent of torchfield).

    Returns the minimiser x*, the matrix A = G + lam I and b, so that grad J(x) = A x - b.
    """
    import scipy.linalg

    lam, V = np.linalg.eigh(P["L"])
    lam = np.clip(lam, 0.0, None)
    t = np.arange(M + 1) / RATE
    Vc = V[P["acc"]]  # (k, N)
    E = np.exp(-np.outer(t, lam))  # (M+1, N)
    wE = P["w"][:, None] * E
    y = P["y"].numpy()
    b = V @ (wE * (y @ Vc)).sum(0)  # sum_m w_m e^{-L t_m} C^T y_m
    K = wE.T @ E  # K_ij = sum_m w_m e^{-(lam_i + lam_j) t_m}
    G = V @ ((Vc.T @ Vc) * K) @ V.T
    A = 0.5 * (G + G.T) + LAM * np.eye(P["n"])
    return scipy.linalg.solve(A, b, assume_a="pos"), A, b


class OutOfTime(Exception):
    def __init__(self, x, it):
        super().__init__(f"stopped after {it} iterations")
        self.x, self.it = x, it


def progress(P, x, it, t0):
    """Print where an iterative peer is (read back by the parent if the row is killed)."""
    err = float(np.linalg.norm(np.asarray(x, float) - P["x_star"]) / np.linalg.norm(P["x_star"]))
    print("PROG " + json.dumps(dict(it=it, seconds=time.perf_counter() - t0, rel_error=err)),
          flush=True)


# ------------------------------------------------------------------------------- tasks
# Each task returns fn() -> (output, info); info may hold the iterations it ran.
def torch_cg(matvec, b, iters, budget, report):
    """Plain CG (float64 torch tensors): at most ``iters`` iterations, none started after
    ``budget`` seconds."""
    import torch

    t0 = time.perf_counter()
    x = torch.zeros_like(b)
    r = b.clone()
    d = r.clone()
    rr = r @ r
    it = 0
    while it < iters and time.perf_counter() - t0 < budget:
        Ad = matvec(d)
        a = rr / (d @ Ad)
        x = x + a * d
        r = r - a * Ad
        it += 1
        report(x.numpy(), it)
        rr_new = r @ r
        if rr_new.sqrt() < 1e-14 * b.norm():
            break
        d = r + (rr_new / rr) * d
        rr = rr_new
    return x, it


def task_torchfield(P, what, opts):
    import torch

    import torchfield as tf

    obs, y = P["obs"], P["y"]
    if what == "gradient":
        B = opts.get("batch", 1)
        x = P["x_eval"] if B == 1 else P["x_eval"] * torch.linspace(1.0, 2.0, B, dtype=torch.float64)[:, None]
        return lambda: (obs.gradient(x, y, LAM).numpy(), {})
    return lambda: (tf.reconstruct(obs, y, LAM).x0.numpy(), {})


def _odefunc(P):
    import torch

    Lt = torch.as_tensor(P["L"]).to_sparse_csr()

    class Heat(torch.nn.Module):
        def forward(self, t, x):  # x: (N,) or (N, B)
            return -(Lt @ x)

    return Heat()


def task_torchdiffeq(P, what, opts):
    import torch
    from torchdiffeq import odeint_adjoint

    f = _odefunc(P)
    t = torch.arange(M + 1, dtype=torch.float64) / RATE
    acc = torch.as_tensor(P["acc"])
    w = torch.as_tensor(P["w"])
    y = P["y"]

    def grad(x):
        x = x.detach().clone().requires_grad_(True)
        X = odeint_adjoint(f, x, t, rtol=RTOL, atol=RTOL, method="dopri5", adjoint_params=())
        r = X[:, acc] - y
        J = 0.5 * (w[:, None] * r * r).sum() + 0.5 * LAM * (x * x).sum()
        (g,) = torch.autograd.grad(J, x)
        return g

    if what == "gradient":
        return lambda: (grad(P["x_eval"]).numpy(), {})

    def solve():
        t0 = time.perf_counter()
        g0 = grad(torch.zeros(P["n"], dtype=torch.float64))  # = -b
        x, it = torch_cg(lambda v: grad(v) - g0, -g0, opts["iters"],
                         opts["budget"] - (time.perf_counter() - t0),
                         lambda x, it: progress(P, x, it, t0))
        return x.numpy(), dict(iterations=it)

    return solve


def task_torchode(P, what, opts):
    import torch
    import torchode as to

    B = opts["batch"]
    Lt = torch.as_tensor(P["L"]).to_sparse_csr()
    acc = torch.as_tensor(P["acc"])
    w = torch.as_tensor(P["w"])
    y = P["y"]
    term = to.ODETerm(lambda t, x: -(Lt @ x.T).T)
    step = to.Dopri5(term=term)
    ctrl = to.IntegralController(atol=RTOL, rtol=RTOL, term=term)
    solver = to.AutoDiffAdjoint(step, ctrl)
    t_eval = (torch.arange(M + 1, dtype=torch.float64) / RATE).expand(B, -1)
    # B different fields: x_eval scaled by 1..2 (the same fields as torchfield's batched row)
    X0 = P["x_eval"] * torch.linspace(1.0, 2.0, B, dtype=torch.float64)[:, None]

    def grad():
        x = X0.clone().requires_grad_(True)
        sol = solver.solve(to.InitialValueProblem(y0=x, t_eval=t_eval))
        r = sol.ys[:, :, acc] - y  # (B, M+1, k)
        J = 0.5 * (w[:, None] * r * r).sum() + 0.5 * LAM * (x * x).sum()
        (g,) = torch.autograd.grad(J, x)
        return g.numpy(), dict(steps=int(sol.stats["n_steps"].max()))

    return grad


def task_scipy(P, what, opts):
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator, cg, expm_multiply, lsqr

    A = sp.csr_matrix(-P["L"])
    h = 1.0 / RATE
    Ah, trh = A * h, float(A.diagonal().sum()) * h
    acc, w, n = P["acc"], P["w"], P["n"]
    yk = P["y"].numpy()

    def forward(x):  # (M+1, k): all samples in one call
        return expm_multiply(A, x, start=0.0, stop=T, num=M + 1, endpoint=True)[:, acc]

    def adjoint(r):  # sum_m e^{-L t_m} C^T r_m by p <- expm(-L h) p + C^T r_m
        p = np.zeros(n)
        for m in range(M, -1, -1):
            if m < M:
                p = expm_multiply(Ah, p, traceA=trh)
            p[acc] += r[m]
        return p

    wy = w[:, None] * yk
    if what == "gradient":
        x = P["x_eval"].numpy()
        return lambda: (adjoint(w[:, None] * (forward(x) - yk)) + LAM * x, {})

    if what == "cg":
        def solve():
            t0 = time.perf_counter()
            b = adjoint(wy)
            op = LinearOperator((n, n), matvec=lambda v: adjoint(w[:, None] * forward(v)) + LAM * v,
                                dtype=float)
            count = [0]

            def cb(xk):
                count[0] += 1
                progress(P, xk, count[0], t0)
                if time.perf_counter() - t0 > opts["budget"]:
                    raise OutOfTime(xk.copy(), count[0])

            try:
                x, _ = cg(op, b, rtol=1e-14, maxiter=opts["iters"], callback=cb)
            except OutOfTime as e:
                x = e.x
            return x, dict(iterations=count[0])
        return solve

    sw = np.sqrt(w)[:, None]
    k = len(acc)

    def mv(v):
        return np.concatenate([(sw * forward(v)).ravel(), np.sqrt(LAM) * v])

    def rmv(u):
        return adjoint(sw * u[: (M + 1) * k].reshape(M + 1, k)) + np.sqrt(LAM) * u[(M + 1) * k:]

    def solve():
        # lsqr has no callback: its iteration bound is fitted to the budget from the cost of
        # one product pair (each lsqr iteration is one mv and one rmv)
        t0 = time.perf_counter()
        rhs = np.concatenate([(sw * yk).ravel(), np.zeros(n)])
        rmv(mv(np.ones(n)))
        per_it = time.perf_counter() - t0
        iters = max(1, min(opts["iters"], int((opts["budget"] - per_it) / per_it)))
        op = LinearOperator(((M + 1) * k + n, n), matvec=mv, rmatvec=rmv, dtype=float)
        out = lsqr(op, rhs, atol=1e-14, btol=1e-14, iter_lim=iters)
        return out[0], dict(iterations=int(out[2]))

    return solve


TASKS = {"torchfield": task_torchfield, "torchdiffeq": task_torchdiffeq,
         "torchode": task_torchode, "scipy": task_scipy}


def run_row(spec) -> dict:
    """One row, in this process: set-up, warm-up, timed repeats, accuracy, peak memory."""
    P = setup(spec["side"])
    P["x_star"], A, b = exact(P)
    fn = TASKS[spec["tool"]](P, spec["what"], spec)
    import tracemalloc

    tracemalloc.start()  # numpy/scipy allocations (torch's are not traced: ru_maxrss covers them)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    times, out, info = [], None, {}
    for i in range(spec["repeats"]):
        t0 = time.perf_counter()
        out, info = fn()
        times.append(time.perf_counter() - t0)
        if sum(times) > spec["time_cap"]:
            break
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    traced = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out = np.asarray(out, dtype=float)
    if spec["kind"] == "gradient":
        B = spec.get("batch", 1)
        if B == 1:
            ref = A @ P["x_eval"].numpy() - b
        else:  # the batched rows' fields: x_eval * s_j, s_j = 1..2
            ref = (P["x_eval"].numpy()[None, :] * np.linspace(1.0, 2.0, B)[:, None]) @ A - b
        err = float((np.linalg.norm(out - ref, axis=-1) / np.linalg.norm(ref, axis=-1)).max())
    else:
        err = float(np.linalg.norm(out - P["x_star"]) / np.linalg.norm(P["x_star"]))
    sec = statistics.median(times)
    return dict(spec, seconds=sec, runs=len(times), rel_error=err, info=info,
                peak_mib=max((peak - base) / 1024.0, traced / 2**20),
                per_field_s=sec / spec.get("batch", 1))


def rows_for(side, quick):
    small = side <= 10
    bud = (20.0 if quick else 40.0)  # seconds per bounded peer reconstruction
    r = 3 if small else 1  # repeats of the peer gradients (one run where one costs > ~5 s)
    tf_b = dict(tool="torchfield", what="gradient", kind="gradient",
                label="`obs.gradient`, B = 64 fields", batch=64, repeats=5)
    return [
        dict(tool="torchfield", what="gradient", kind="gradient", label="`obs.gradient`",
             repeats=5),
        tf_b,
        dict(tool="torchdiffeq", what="gradient", kind="gradient",
             label="`odeint_adjoint`, dopri5", repeats=1),
        dict(tool="torchode", what="gradient", kind="gradient",
             label="dopri5, B = 64 fields, autograd", batch=64, repeats=r),
        dict(tool="scipy", what="gradient", kind="gradient",
             label="`expm_multiply` + adjoint recursion", repeats=3),
        dict(tool="torchfield", what="reconstruct", kind="reconstruct",
             label="`tf.reconstruct` (auto)", repeats=5),
        dict(tool="torchdiffeq", what="reconstruct", kind="reconstruct",
             label="CG on `odeint_adjoint` gradients", iters=50, budget=bud, repeats=1),
        dict(tool="scipy", what="cg", kind="reconstruct", label="`cg`, normal equations",
             iters=200, budget=bud, repeats=1),
        dict(tool="scipy", what="lsqr", kind="reconstruct", label="`lsqr`, stacked forward map",
             iters=200, budget=bud, repeats=1),
    ]


def fmt_s(s):
    return "—" if s is None else (f"{s * 1e3:.1f} ms" if s < 1 else f"{s:.2f} s")


def how(r):
    """The "how" cell: the label plus what a bounded row ran."""
    lab, info = r["label"], r.get("info") or {}
    if "iterations" in info:
        lab += f", {info['iterations']} it. (bound: {r['iters']} it. or {r['budget']:.0f} s)"
    if "steps" in info:
        lab += f", {info['steps']} steps"
    return lab


def markdown(rows, machine, command):
    out = [f"`{command}` — {machine}\n",
           "| grid | N | k | what | tool | how | time | per field | rel. error | peak memory "
           "| torchfield / best peer |",
           "|---|---:|---:|---|---|---|---:|---:|---:|---:|---:|"]
    for side in sorted({r["side"] for r in rows}):
        k = round(side / 10) * side
        for kind in ("gradient", "reconstruct"):
            group = [r for r in rows if r["side"] == side and r["kind"] == kind]
            peers = [r for r in group if r["tool"] != "torchfield" and "seconds" in r]
            best = min(peers, key=lambda r: r["per_field_s"], default=None)
            for r in group:
                head = f"| {side}×{side} | {side * side} | {k} | {kind} | {r['tool']} |"
                if "seconds" not in r:
                    reached = r.get("reached")
                    cell = (f"it. {reached['it']}, " if reached else "")
                    err = f"{reached['rel_error']:.1e}" if reached else ""
                    out.append(f"{head} {r['label']} ({cell}{r.get('error', 'not run')}) | "
                               f"{r.get('time_cell', '—')} | | {err} | | |")
                    continue
                ratio = ""
                if r["tool"] == "torchfield" and best:
                    # a bounded peer that stopped short of x* would need longer: an upper bound
                    le = "≤ " if best["rel_error"] > 1e-6 else ""
                    ratio = f"{le}{r['per_field_s'] / best['per_field_s']:.1e} ({best['tool']})"
                runs = "median of %d" % r["runs"] if r["runs"] > 1 else "1 run"
                per = fmt_s(r["per_field_s"]) if r.get("batch", 1) > 1 else ""
                out.append(f"{head} {how(r)} | {fmt_s(r['seconds'])} ({runs}) | {per} | "
                           f"{r['rel_error']:.1e} | {r['peak_mib']:.0f} MiB | {ratio} |")
    return "\n".join(out) + "\n"


def run_sub(spec, timeout):
    """Run one row in a fresh subprocess; a row past ``timeout`` s is killed and reported as
    "> timeout s" with the last progress it printed."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    try:
        proc = subprocess.run([sys.executable, __file__, "--row", json.dumps(spec)],
                              capture_output=True, text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        text = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        prog = [json.loads(s[5:]) for s in text.splitlines() if s.startswith("PROG ")]
        return dict(spec, error="killed", time_cell=f"> {timeout:.0f} s",
                    reached=prog[-1] if prog else None)
    line = [s for s in proc.stdout.splitlines() if s.startswith("ROW ")]
    if proc.returncode or not line:
        return dict(spec, error=(proc.stderr.strip().splitlines() or ["failed"])[-1])
    return json.loads(line[0][4:])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--sides", default=None, help="grid sides, default 10,32 (quick: 10)")
    p.add_argument("--tools", default=",".join(TOOLS))
    p.add_argument("--json", default="bench_peers.json")
    p.add_argument("--md", default=None, help="also write the markdown table here")
    p.add_argument("--time-cap", type=float, default=30.0, help="stop repeating a row after this")
    p.add_argument("--timeout", type=float, default=90.0,
                   help="kill a row after this many seconds (plus its budget, if it has one)")
    p.add_argument("--row", help=argparse.SUPPRESS)  # internal: run one row (JSON) and print it
    a = p.parse_args(argv)
    if a.row:
        print("ROW " + json.dumps(run_row(json.loads(a.row))))
        return 0
    sides = [int(s) for s in (a.sides or ("10" if a.quick else "10,32")).split(",")]
    tools = a.tools.split(",")
    import importlib.metadata as md

    def ver(name):
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            return "not installed"

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(s.split(":", 1)[1].strip() for s in f if s.startswith("model name"))
    except (OSError, StopIteration):
        pass
    machine = (f"{cpu}, {os.cpu_count()} CPUs, "
               f"torch {ver('torch')}, torchdiffeq {ver('torchdiffeq')}, "
               f"torchode {ver('torchode')}, scipy {ver('scipy')}, 1 thread")
    rows = []
    t_start = time.perf_counter()
    for side in sides:
        for spec in rows_for(side, a.quick):
            if spec["tool"] not in tools:
                continue
            spec.update(side=side, time_cap=a.time_cap)
            if spec["tool"] not in ("torchfield", "scipy"):
                try:
                    __import__(spec["tool"])
                except ImportError:
                    rows.append(dict(spec, error=f"{spec['tool']} not installed"))
                    print(f"skip {spec['tool']}: not installed (pip install {spec['tool']})")
                    continue
            row = run_sub(spec, a.timeout + spec.get("budget", 0.0))
            rows.append(row)
            if "seconds" not in row:
                print(f"ERROR {side} {spec['tool']} {spec['what']}: {row['error']} "
                      f"{row.get('reached') or ''}", flush=True)
                continue
            print(f"grid {side}: {row['tool']:11s} {row['what']:11s} {fmt_s(row['seconds']):>10s} "
                  f"err {row['rel_error']:.1e} peak {row['peak_mib']:.0f} MiB {row['info']}",
                  flush=True)
    command = "python scripts/bench_peers.py" + " ".join([""] + (argv if argv is not None else sys.argv[1:]))
    table = markdown(rows, machine, command)
    print()
    print(table)
    with open(a.json, "w") as f:
        json.dump(dict(machine=machine, command=command, rows=rows,
                       seconds=time.perf_counter() - t_start), f, indent=1)
    if a.md:
        with open(a.md, "w") as f:
            f.write(table)
    print(f"{time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
