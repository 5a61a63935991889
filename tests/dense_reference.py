"""Dense float64 references for lost samples and switching networks (SPEC §9): scipy's expm
per interval, the Gramian and right-hand side summed sample by sample, numpy solves. Shared by
tests/test_sampling.py and tests/test_schedule.py."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl


def flows(laplacians, times, M, h):
    """``Phi(t_m)`` (M+1, N, N) for Laplacians switching at ``times`` (times[0] = 0), by scipy."""
    n = laplacians[0].shape[0]
    ends = [*times[1:], np.inf]
    out = []
    for m in range(M + 1):
        t, P = m * h, np.eye(n)
        for L, t0, t1 in zip(laplacians, times, ends):
            if t <= t0 and t0 > 0:
                break
            P = sl.expm(-L * (min(t, t1) - t0)) @ P
        out.append(P)
    return np.stack(out)


def model(laplacians, times, acc, M, h, mask=None):
    """(reads operator R (M+1, k, N), per-sample weights W (M+1, k)) of the series y_m = C Phi_m x."""
    Phi = flows(laplacians, times, M, h)
    R = Phi[:, acc, :]
    w = np.full(M + 1, h)
    w[0] = w[-1] = h / 2
    W = np.repeat(w[:, None], len(acc), 1)
    if mask is not None:
        W = W * np.asarray(mask, dtype=float)
    return R, W


def gramian(R, W):
    return np.einsum("mak,ma,mal->kl", R, W, R)


def minimiser(R, W, y, lam, prior=None):
    """argmin 1/2 sum W (R x - y)^2 + lam/2 |x - prior|^2, lost samples (NaN in y) ignored."""
    y = np.nan_to_num(np.asarray(y, dtype=float))
    G = gramian(R, W)
    b = np.einsum("mak,ma,ma->k", R, W, y)
    p = np.zeros(G.shape[0]) if prior is None else np.asarray(prior, dtype=float)
    return np.linalg.solve(G + lam * np.eye(len(G)), b + lam * p)
