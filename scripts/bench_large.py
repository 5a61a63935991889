"""Reconstruction at large N: the default route on grids of 10^4 to 10^6 robots.

Each size runs in its own subprocess (so its peak memory is its own): build the observer,
observe a Gaussian field (paper's T = 50 s at 10 Hz, the first 10 % of the robots read,
lam = 1e-6), and reconstruct with ``tf.reconstruct``'s default. ``--reference`` also solves
the same problem through the dense modal form (an N x N matrix, independent of the
block-by-block route) where N allows, and reports the distance between the two.

    python scripts/bench_large.py --sizes 100,320,1000 --reference 100 --out docs/bench_large.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

ROW = """
import json, resource, sys, time, torch, torchfield as tf
torch.set_num_threads({threads})
l, ref = {l}, {ref}
t0 = time.perf_counter()
net = tf.grid(l); acc = net.ratio(0.1)
obs = tf.Observer(net, acc)
x = tf.gaussian_field(net.positions)
t1 = time.perf_counter(); y = obs.observe(x); t2 = time.perf_counter()
res = tf.reconstruct(obs, y, 1e-6)
t3 = time.perf_counter()
row = dict(N=net.n, k=obs.k, route=res.route, observe_s=t2 - t1, reconstruct_s=t3 - t2,
           total_s=t3 - t0, residual=float(res.residual), error_bound=float(res.error_bound),
           converged=bool(res.converged), rel_error=float(res.relative_error(x)))
if ref:
    t4 = time.perf_counter()
    ne = obs.normal_equations(1e-6, "modal")
    _, y3, _, p3, _ = obs._pair(torch.zeros(net.n), y, 1e-6, None)
    xs = ne.solve(ne.rhs(y3, p3))[0, 0]
    row["reference_s"] = time.perf_counter() - t4
    row["dist_to_reference"] = float((res.x0 - xs).norm() / xs.norm())
row["peak_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
if {floor}:
    # the floor: Cholesky factorisations of l blocks of l x l (SPD), in chunks of 64 blocks,
    # as the rows form factors them (its blocks come from a closed form)
    g = torch.Generator().manual_seed(0)
    B = torch.randn(min(64, l), l, l, generator=g, dtype=torch.float64)
    B = B @ B.mT + l * torch.eye(l, dtype=torch.float64)
    t5 = time.perf_counter()
    for lo in range(0, l, 64):
        torch.linalg.cholesky(B[: min(64, l - lo)])
    row["floor_s"] = time.perf_counter() - t5
print(json.dumps(row))
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="100,320,1000", help="grid sides l (N = l^2; 10 %% must be whole rows: l a multiple of 10)")
    ap.add_argument("--reference", default="100", help="sides at which to solve the dense reference too")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--floor", action="store_true",
                    help="also time the l Cholesky factorisations of l x l blocks (the rows form's floor)")
    ap.add_argument("--out", default=None, help="JSON file for the rows")
    a = ap.parse_args(argv)
    refs = {int(s) for s in a.reference.split(",") if s}
    rows = []
    print("| N | k | route | observe | reconstruct | residual | error bound | dist. to dense x* | peak RSS"
          + (" | Cholesky floor | ratio |" if a.floor else " |"))
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|" + ("---:|---:|" if a.floor else ""))
    for l in (int(s) for s in a.sizes.split(",")):
        code = ROW.format(threads=a.threads, l=l, ref=l in refs, floor=a.floor)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        if out.returncode:
            last = (out.stderr.strip().splitlines() or [f"exit status {out.returncode}"])[-1]
            print(f"| {l * l} | failed: {last} |", flush=True)
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(r)
        dist = f"{r['dist_to_reference']:.1e}" if "dist_to_reference" in r else "—"
        print(f"| {r['N']} | {r['k']} | {r['route']} | {r['observe_s']:.1f} s | {r['reconstruct_s']:.1f} s | "
              f"{r['residual']:.1e} | {r['error_bound']:.1e} | {dist} | {r['peak_rss_gib']:.2f} GiB |"
              + (f" {r['floor_s']:.1f} s | {r['reconstruct_s'] / r['floor_s']:.2f} |" if a.floor else ""),
              flush=True)
        if a.out:
            with open(a.out, "w") as f:
                json.dump({"threads": a.threads, "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
