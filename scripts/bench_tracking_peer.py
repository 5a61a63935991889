"""torchfield's tracker against a general state-space library: dynamax's information-form
Kalman filter and RTS smoother (JAX on CPU, float64) on the same model (SPEC §12). Tables only.

    pip install "torchfield[bench]"            # jax and dynamax among the peers
    python scripts/bench_tracking_peer.py      # N = 400 and 1000, J = 50 (minutes on 2 cores)

The model: a random walk ``x_{j+1} = x_j + e_j``, ``e_j ~ N(0, q I)``, ``x_0 ~ N(0, tau^2 I)``,
window j read as ``y_j = H x_j + noise``, i.i.d. ``N(0, sigma^2)`` on every sample. H is the
observer's reads of the N unit fields (``(M+1) k x N``), given to dynamax as its emission matrix
with the precisions ``I / tau^2``, ``I / q`` and ``I / sigma^2`` (``lgssm_info_smoother``,
jitted; the compile is timed apart). torchfield: ``tf.track`` on a fresh observer each run (its
fast route: one eigenbasis of ``H^T H``, N scalar recursions per window). Both get the same
float64 windows; the table gives the largest differences of the smoothed and filtered means and
stds and of the log-likelihood, and the medians of 3 runs (one thread each side unless
``--threads``). ``--reference`` adds an independent dense float64 Kalman filter and RTS smoother
in numpy (moment form, Cholesky of each window's innovation covariance, H from scipy's expm)
and the distance of each side's smoothed means and stds to it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

import torchfield as tf

F64 = torch.float64


def _jax():
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    try:
        import jax
        import jax.numpy as jnp
        from dynamax.linear_gaussian_ssm.info_inference import (
            ParamsLGSSMInfo,
            lgssm_info_smoother,
        )
    except ImportError as err:  # pragma: no cover - the optional peer
        raise SystemExit(f"this benchmark needs jax and dynamax (pip install 'torchfield[bench]'): {err}")
    jax.config.update("jax_enable_x64", True)
    return jax, jnp, ParamsLGSSMInfo, lgssm_info_smoother


def dense_reference(H, Y, q: float, sigma: float, tau: float):
    """Smoothed means and stds (J, N) of the random walk by a dense moment-form Kalman filter
    and RTS smoother in numpy float64 (independent of both libraries)."""
    import scipy.linalg as sl

    n = H.shape[1]
    m, P = np.zeros(n), tau ** 2 * np.eye(n)
    mf, Pf, mp, Pp = [], [], [], []
    for j, y in enumerate(Y):
        if j:
            P = P + q * np.eye(n)
        mp.append(m.copy())
        Pp.append(P.copy())
        K = sl.cho_solve(sl.cho_factor(H @ P @ H.T + sigma ** 2 * np.eye(H.shape[0])), H @ P).T
        m = m + K @ (y - H @ m)
        P = P - K @ H @ P
        P = 0.5 * (P + P.T)
        mf.append(m.copy())
        Pf.append(P.copy())
    ms, Ps = [None] * len(Y), [None] * len(Y)
    ms[-1], Ps[-1] = mf[-1], Pf[-1]
    for j in range(len(Y) - 2, -1, -1):
        A = sl.solve(Pp[j + 1], Pf[j], assume_a="pos").T
        ms[j] = mf[j] + A @ (ms[j + 1] - mp[j + 1])
        Ps[j] = Pf[j] + A @ (Ps[j + 1] - Pp[j + 1]) @ A.T
    return np.stack(ms), np.sqrt(np.stack([np.diag(p) for p in Ps]))


def reads_by_expm(net, acc, M: int, h: float) -> np.ndarray:
    """``((M+1) k, N)``: row (m, a) = e_a^T exp(-L m h), by scipy's expm (sample-major)."""
    import scipy.linalg as sl

    E = sl.expm(-net.dense_laplacian(F64).numpy() * h)
    P, rows = np.eye(net.n), []
    for _ in range(M + 1):
        rows.append(P[acc])
        P = E @ P
    return np.concatenate(rows)


def case(l1: int, l2: int, rows: int, J: int, T: float, rate: float, q: float, sigma: float,
         tau: float, repeats: int, reference: bool = False) -> str:
    jax, jnp, Params, smoother = _jax()
    net = tf.grid(l1, l2)
    acc = net.first(rows * l1)  # whole rows
    make = lambda: tf.Observer(net, acc, T=T, rate=rate)
    obs = make()
    g = torch.Generator().manual_seed(0)
    pos = net.positions.double()
    X = torch.stack([tf.gaussian_field(pos, center=(0.3 + 0.01 * j, 0.5)).double() for j in range(J)])
    Y = torch.stack([obs.observe(X[j], noise=sigma, generator=g) for j in range(J)])  # (J, M+1, k)
    n, d_obs = net.n, (obs.M + 1) * obs.k

    t_tf = []
    for _ in range(repeats):
        o = make()
        t0 = time.perf_counter()
        tr = tf.track(o, Y, q=q, sigma=sigma, prior_std=tau)
        t_tf.append(time.perf_counter() - t0)

    H = obs.forward(torch.eye(n, dtype=F64)[None])[0].reshape(n, d_obs).T.contiguous().numpy()
    eye = jnp.eye(n)
    params = Params(initial_mean=jnp.zeros(n), dynamics_weights=eye, emission_weights=jnp.asarray(H),
                    initial_precision=eye / tau ** 2, dynamics_precision=eye / q,
                    emission_precision=jnp.eye(d_obs) / sigma ** 2,
                    dynamics_input_weights=jnp.zeros((n, 0)), dynamics_bias=jnp.zeros(n),
                    emission_input_weights=jnp.zeros((d_obs, 0)), emission_bias=jnp.zeros(d_obs))
    run = jax.jit(smoother)
    emissions = jnp.asarray(Y.reshape(J, d_obs).numpy())
    t0 = time.perf_counter()
    post = jax.block_until_ready(run(params, emissions))
    t_compile = time.perf_counter() - t0
    t_dx = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        post = jax.block_until_ready(run(params, emissions))
        t_dx.append(time.perf_counter() - t0)

    def moments(etas, precs):
        covs = jnp.linalg.inv(precs)
        means = jnp.einsum("jab,jb->ja", covs, etas)
        return (torch.from_numpy(jax.device_get(means).copy()),
                torch.from_numpy(jax.device_get(jnp.sqrt(jnp.diagonal(covs, axis1=1, axis2=2))).copy()))

    sm, ss = moments(post.smoothed_etas, post.smoothed_precisions)
    fm, fs = moments(post.filtered_etas, post.filtered_precisions)
    scale_m = float(sm.abs().max())
    d_mean = max(float((tr.mean - sm).abs().max()), float((tr.filtered_mean - fm).abs().max())) / scale_m
    d_std = max(float(((tr.std - ss) / ss).abs().max()), float(((tr.filtered_std - fs) / fs).abs().max()))
    ll = float(post.marginal_loglik)
    d_ll = abs(tr.log_likelihood - ll) / abs(ll)
    a, b = statistics.median(t_tf), statistics.median(t_dx)
    ref = ""
    if reference:
        rm, rs = dense_reference(reads_by_expm(net, acc.numpy(), obs.M, 1.0 / rate),
                                 Y.reshape(J, d_obs).numpy(), q, sigma, tau)
        scale = np.abs(rm).max()
        ref = " | " + " | ".join(f"{x:.1e}" for x in (
            np.abs(tr.mean.numpy() - rm).max() / scale, np.abs((tr.std.numpy() - rs) / rs).max(),
            np.abs(sm.numpy() - rm).max() / scale, np.abs((ss.numpy() - rs) / rs).max()))
    return (f"| grid {l1}x{l2} (N = {n}), k = {obs.k}, M = {obs.M} | {J} | {a:.3f} | {b:.2f} | "
            f"{t_compile:.1f} | {b / a:.0f} | {d_mean:.1e} | {d_std:.1e} | {d_ll:.1e} | {tr.route}{ref} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="threads for torch and XLA (default 1)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--J", type=int, default=50)
    ap.add_argument("--sizes", default="400,1000", help="which problems: 400 (grid 20x20), 1000 (grid 40x25)")
    ap.add_argument("--reference", action="store_true",
                    help="also a dense numpy Kalman filter and smoother (minutes at N = 1000)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    os.environ.setdefault("XLA_FLAGS", f"--xla_cpu_multi_thread_eigen={'true' if args.threads > 1 else 'false'} "
                                       f"intra_op_parallelism_threads={args.threads}")
    print(f"torch threads: {torch.get_num_threads()}; random walk, q = 1e-4, sigma = 0.01, tau = 1, "
          f"T = 5 s at 10 Hz, whole rows read; relative differences (means: of the largest |mean|)\n")
    extra = (" torchfield to dense: mean | std | dynamax to dense: mean | std |" if args.reference else "")
    print("| problem | J | torchfield track s | dynamax info smoother s | dynamax compile s | "
          "time ratio | mean diff | std diff | log-lik diff | torchfield route |" + extra + "\n"
          "|---|---|---|---|---|---|---|---|---|---|" + ("---|" * 4 if args.reference else ""), flush=True)
    problems = {"400": (20, 20, 2), "1000": (40, 25, 2)}
    for size in args.sizes.split(","):
        l1, l2, rows = problems[size]
        print(case(l1, l2, rows, args.J, 5.0, 10.0, 1e-4, 0.01, 1.0, args.repeats, args.reference),
              flush=True)


if __name__ == "__main__":
    main()
