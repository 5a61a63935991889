"""Solver benchmarks: float32 with refinement against float64, and host syncs in the loops.

``--sections precision``: time and accuracy of ``tf.reconstruct`` in float64 and in float32
(mixed-precision refinement, the default for float32) for grids of N = 100, 1024, 4096 with
the first 30 % of robots read, B = 1 and 64 Gaussian bumps at random centres, methods
``auto`` (direct) and ``cg``. Accuracy is the distance to the float64 minimiser.

``--sections float32``: the paper's grid case in float32 with and without refinement: the
distance to the float64 minimiser, the error bound and ``converged``.

``--sections sync``: the iterative loops read their stopping masks on the host once every
``sync_every`` iterations; ``sync_every=1`` is a read every iteration (the loop's old
behaviour). Same run, same problems, CPU.

    python scripts/bench_solvers.py --sections float32,precision,sync --out docs/bench_solvers.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings

import torch

import torchfield as tf


def _fields(net, B, seed=0):
    g = torch.Generator().manual_seed(seed)
    centres = 0.2 + 0.6 * torch.rand(B, 2, generator=g, dtype=torch.float64)
    return torch.stack([tf.gaussian_field(net.positions, center=tuple(c.tolist())) for c in centres])


def _time(fn, repeat):
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def precision(sizes, batches, repeat):
    rows = []
    print("| N | B | method | float64 | float32 + refinement | ratio | f32 route | max dist. to x* | max dist. / error bound | converged |")
    print("|---:|---:|---|---:|---:|---:|---|---:|---:|---:|")
    for l in sizes:
        net = tf.grid(l)
        acc = net.ratio(0.3)
        for B in batches:
            x = _fields(net, B)
            o64 = tf.Observer(net, acc)
            o32 = tf.Observer(net, acc, dtype=torch.float32)
            y = o64.observe(x).float().double()  # data exactly representable in float32
            # x* of these very data (float64), which the float32 run's error_bound certifies
            xstar = tf.reconstruct(o64, y, 1e-6, method="direct").x0
            for method in ("auto", "cg"):
                if method == "cg" and (l * l > 1024 or (l * l > 100 and B > 1)):
                    continue  # CG needs thousands of iterations there: minutes per repeat
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", tf.AccuracyWarning)
                    # warm: the forms of G are built once per observer, as in a sweep
                    tf.reconstruct(o64, y, 1e-6, method=method)
                    tf.reconstruct(o32, y.float(), 1e-6, method=method)
                    t64, r64 = _time(lambda: tf.reconstruct(o64, y, 1e-6, method=method), repeat)
                    t32, r32 = _time(lambda: tf.reconstruct(o32, y.float(), 1e-6, method=method), repeat)
                dists = (r32.x0.double() - xstar).norm(dim=-1) / xstar.norm(dim=-1)
                d = dists.max()
                worst = float((dists / r32.error_bound.double()).max())  # <= 1: the bound holds
                row = dict(N=net.n, B=B, method=method, f64_s=t64, f32_s=t32, ratio=t32 / t64,
                           route32=r32.route, dist=float(d), bound=float(r32.error_bound.max()),
                           dist_over_bound=worst,
                           converged=f"{int(r32.converged.sum())}/{r32.converged.numel()}",
                           f64_converged=f"{int(r64.converged.sum())}/{r64.converged.numel()}")
                rows.append(row)
                print(f"| {net.n} | {B} | {method} | {t64:.3g} s | {t32:.3g} s | {t32 / t64:.2f} | "
                      f"{row['route32']} | {row['dist']:.1e} | {worst:.2f} | {row['converged']} |",
                      flush=True)
    return rows


def float32_accuracy():
    """The paper's grid case in float32, with and without refinement, against the float64 x*."""
    rows = []
    print("| method | refinement | distance to the float64 x* | error bound | converged |")
    print("|---|---|---:|---:|---|")
    net = tf.grid(10)
    x = tf.gaussian_field(net.positions)
    o64, o32 = tf.Observer(net, net.first(30)), tf.Observer(net, net.first(30), dtype=torch.float32)
    y = o64.observe(x)
    xs = tf.reconstruct(o64, y, 1e-6).x0
    for method in ("direct", "cg"):
        for refine in (False, True):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", tf.AccuracyWarning)
                r = tf.reconstruct(o32, y.float(), 1e-6, method=method, refine=refine)
            d = float((r.x0.double() - xs).norm() / xs.norm())
            rows.append(dict(method=method, refine=refine, dist=d, bound=float(r.error_bound),
                             converged=bool(r.converged)))
            print(f"| {method} | {'yes' if refine else 'no'} | {d:.1e} | {float(r.error_bound):.1e} | "
                  f"{bool(r.converged)} |", flush=True)
    return rows


def sync(repeat):
    rows = []
    print("| loop | problem | sync_every=1 | sync_every=8 | ratio | iterations |")
    print("|---|---|---:|---:|---:|---:|")
    net = tf.grid(10)
    obs = tf.Observer(net, net.first(30))
    for B in (1, 64):
        y = obs.observe(_fields(net, B))
        for method, opts in (("cg", {"operator": "gramian"}), ("cg", {"operator": "sweep"}),
                             ("adam", {"max_iter": 2000})):
            if method == "cg" and opts["operator"] == "sweep" and B > 1:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", tf.AccuracyWarning)
                t1, r1 = _time(lambda: tf.reconstruct(obs, y, 1e-6, method=method, sync_every=1, **opts), repeat)
                t8, r8 = _time(lambda: tf.reconstruct(obs, y, 1e-6, method=method, sync_every=8, **opts), repeat)
            name = f"{method} ({r8.info['operator']})"
            rows.append(dict(loop=name, B=B, sync1_s=t1, sync8_s=t8, ratio=t8 / t1,
                             iterations=int(r8.iterations.max()), same=bool(torch.allclose(r1.x0, r8.x0, atol=1e-10))))
            print(f"| {name} | grid 10x10, B = {B} | {t1:.3g} s | {t8:.3g} s | {t8 / t1:.2f} | "
                  f"{int(r1.iterations.max())} / {int(r8.iterations.max())} |", flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sections", default="float32,precision,sync")
    ap.add_argument("--sizes", default="10,32,64", help="grid sides (N = l^2)")
    ap.add_argument("--batches", default="1,64")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    out = {"threads": a.threads, "torch": torch.__version__}
    for s in a.sections.split(","):
        if s == "precision":
            out["precision"] = precision([int(v) for v in a.sizes.split(",")],
                                         [int(v) for v in a.batches.split(",")], a.repeat)
        elif s == "sync":
            out["sync"] = sync(a.repeat)
        elif s == "float32":
            out["float32"] = float32_accuracy()
        else:
            raise SystemExit(f"unknown section {s!r}; use precision, float32, sync")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
