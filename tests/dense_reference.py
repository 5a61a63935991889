"""Dense float64 references for lost samples and switching networks (SPEC §9): scipy's expm
per interval, the Gramian and right-hand side summed sample by sample, numpy solves. Shared by
tests/test_sampling.py and tests/test_schedule.py; the cached flows of one fixed network
(stepped_flows, sampled_gramian, sampled_rhs) by tests/test_solvers.py and tests/test_posterior.py;
chain_minimiser, in long double on a chain's analytic basis, by tests/test_certificate.py and
scripts/check_long_sums.py."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl


def flows(laplacians, times, M, h):
    """``Phi(t_m)`` (M+1, N, N) for Laplacians switching at ``times`` (times[0] = 0), by scipy."""
    return flows_at(laplacians, times, [m * h for m in range(M + 1)])


def flows_at(laplacians, times, ts):
    """``Phi(t)`` (len(ts), N, N) at the sample times ``ts`` (any spacing), by scipy."""
    n = laplacians[0].shape[0]
    ends = [*times[1:], np.inf]
    out = []
    for t in ts:
        P = np.eye(n)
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


# ------------------------------------------------ the fixed network's flows, stepped and cached
_STEPPED: dict = {}


def stepped_flows(L, T, rate, every=25):
    """``Phi(t_m) = expm(-L t_m)`` for ``t_m = m / rate``, m = 0..M, as an (M+1, N, N) read-only
    array, by scipy: ``expm(-L t)`` itself at every ``every``-th sample and ``Phi(t_{m+1}) =
    expm(-L h) Phi(t_m)`` in between (an expm per sample to ~3e-15 absolute on the paper's
    N = 100, M = 500, at a tenth of the cost). Independent of torchfield. Cached per (L, T, rate):
    several tests share one reference; the four most recent are kept."""
    L = np.ascontiguousarray(L, dtype=float)
    M = round(T * rate)
    key = (L.shape, L.tobytes(), M, float(rate), every)
    if key not in _STEPPED:
        h = 1.0 / rate
        step = sl.expm(-L * h)
        out = np.empty((M + 1, *L.shape))
        for m in range(M + 1):
            out[m] = sl.expm(-L * (m * h)) if m % every == 0 else step @ out[m - 1]
        out.setflags(write=False)
        while len(_STEPPED) >= 4:
            _STEPPED.pop(next(iter(_STEPPED)))
        _STEPPED[key] = out
    return _STEPPED[key]


def trapezoid_weights(M, rate):
    w = np.full(M + 1, 1.0 / rate)
    w[0] = w[-1] = 0.5 / rate
    return w


def sampled_gramian(L, acc, T, rate, power=1):
    """``sum_m w_m^power Phi_m^T C^T C Phi_m`` (trapezoid weights w) from :func:`stepped_flows`."""
    R = stepped_flows(L, T, rate)[:, np.asarray(acc), :]
    w = trapezoid_weights(R.shape[0] - 1, rate) ** power
    n = R.shape[-1]
    return R.reshape(-1, n).T @ (w[:, None, None] * R).reshape(-1, n)


def sampled_rhs(L, acc, T, rate, y):
    """``b = sum_m w_m Phi_m^T C^T y_m`` for a series y (M+1, k) from :func:`stepped_flows`."""
    R = stepped_flows(L, T, rate)[:, np.asarray(acc), :]
    w = trapezoid_weights(R.shape[0] - 1, rate)
    wy = w[:, None] * np.asarray(y, dtype=float)
    return R.reshape(-1, R.shape[-1]).T @ wy.reshape(-1)


def chain_minimiser(n, acc, times, rows, lam):
    """x* of chain(n) read at robots ``acc`` at per-robot ``times`` (each robot's trapezoid
    weights, SPEC §13) with values ``rows``: G and b summed in long double from the chain's
    analytic spectrum and basis (no eigensolver error, which over 100 s would exceed a float64
    certificate), then one float64 solve of ``(G + lam I) x = b``."""
    pi = np.longdouble(np.pi)
    j = np.arange(n, dtype=np.longdouble)
    mu = 2 - 2 * np.cos(pi * j / n)
    U = np.cos(pi * np.outer(j + np.longdouble(0.5), j) / n) * np.sqrt(np.longdouble(2) / n)
    U[:, 0] = 1 / np.sqrt(np.longdouble(n))
    G = np.zeros((n, n), dtype=np.longdouble)
    b = np.zeros(n, dtype=np.longdouble)
    for i, t, y in zip(acc, times, rows):
        t = np.asarray(t, dtype=np.longdouble)
        w = np.zeros_like(t)
        w[1:] += np.diff(t) / 2
        w[:-1] += np.diff(t) / 2
        r = (U[i] * np.exp(-np.outer(t, mu))) @ U.T  # (n_s, n): rows of exp(-L t)
        G += (r.T * w) @ r
        b += (r.T * w) @ np.asarray(y, dtype=np.longdouble)
    return np.linalg.solve((G + lam * np.eye(n)).astype(np.float64), b.astype(np.float64))
