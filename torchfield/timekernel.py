"""The sampled time kernel of the Gramian in modal coordinates (SPEC §4, modal form).

``K_ij = sum_m w_m exp(-(a_i + b_j) t_m)`` with the trapezoid weights ``w_m`` on
``t_m = m h``, ``m = 0..M`` (SPEC §3): a geometric series in ``q = exp(-(a_i + b_j) h)``,
summed in closed form with ``expm1`` so that slow modes (``(a + b) h << 1``) keep full
relative precision. With ``L = V diag(lambda) V^T`` the sampled Gramian of an accessible set
``S`` is ``V ((V_S^T V_S) o K(lambda, lambda)) V^T`` and one robot's share is
``V ((v_i v_i^T) o K) V^T``.
"""

from __future__ import annotations

import math

import torch

from .sampling import trapezoid_weights

__all__ = ["sampled_kernel", "split_kernel", "split_tables", "time_factor"]


#: Entries per chunk of :func:`sampled_kernel` (its temporaries fit in a CPU's cache).
_KERNEL_CHUNK = 1 << 16


def sampled_kernel(a: torch.Tensor, b: torch.Tensor, M: int, h: float,
                   ends: tuple[float, float] = (0.5, 0.5)) -> torch.Tensor:
    """``K[..., i, j] = sum_{m=0..M} w_m exp(-(a_i + b_j) m h)``; seconds.

    Parameters
    ----------
    a : (..., Na) rates (eigenvalues of L, 1/s, >= 0; an entry below 0, as rounding leaves a
        Laplacian's zero eigenvalue, counts as 0); b : (..., Nb) rates.
    M : number of sample steps (M + 1 samples); h : sample interval (s).
    ends : the weights are ``h`` less ``ends[0] h`` at m = 0 and ``ends[1] h`` at m = M: the
        trapezoid (default), or ``(0, 0)`` for samples inside a longer series (an interval of
        a switching schedule, SPEC §9).

    Returns
    -------
    (..., Na, Nb) tensor in the promoted dtype of ``a`` and ``b``. At ``a_i + b_j = 0`` it is
    ``M h``.
    """
    # sum_{m=0..M} q^m = expm1(-(M+1) s) / expm1(-s), s = (a_i + b_j) h; trapezoid: minus
    # the two end terms' shares. No transcendental per entry: with x' = expm1(x),
    # expm1(x + y) = x' + y' + x' y' = x' + y' (1 + x'), two terms of one sign for x, y <= 0,
    # so the relative precision of expm1 is kept (slow modes too) at a few flops per entry.
    dtype = torch.promote_types(a.dtype, b.dtype)
    a, b = (a.to(dtype) * h).clamp_min(0.0), (b.to(dtype) * h).clamp_min(0.0)
    ta = (torch.expm1(-a), torch.expm1(-(M + 1.0) * a), torch.exp(-M * a))  # per-rate tables
    tb = (torch.expm1(-b), torch.expm1(-(M + 1.0) * b), torch.exp(-M * b))
    lead = torch.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    na, nb = a.shape[-1], b.shape[-1]
    out = torch.empty(*lead, na, nb, dtype=a.dtype, device=a.device)
    # Rows a chunk at a time: the entrywise steps then run in cache instead of streaming
    # N x N temporaries through memory.
    step = max(1, _KERNEL_CHUNK // max(1, nb * max(1, math.prod(lead))))
    for lo in range(0, na, step):
        hi = min(na, lo + step)
        ea, Ea, xa = (t[..., lo:hi, None] for t in ta)
        eb, Eb, xb = (t[..., None, :] for t in tb)
        den = torch.addcmul(ea + eb, ea, eb)  # expm1(-s)
        pos = den < 0  # a_i + b_j > 0
        geo = torch.addcmul(Ea + Eb, Ea, Eb).div_(den.where(pos, -1.0))
        geo = torch.where(pos, geo, M + 1.0)
        out[..., lo:hi, :] = geo.sub_(ends[0]).sub_(ends[1] * (xa * xb)).mul_(h)
    return out


def split_tables(r: torch.Tensor, M: int, h: float, scale: torch.Tensor | None = None) -> tuple:
    """The per-entry tables of :func:`split_kernel` for rates ``r`` (n,): computed once and
    passed as ``tables=`` where the same ``r`` serves many calls (the rows form's chunks)."""
    rr = ((r[:, None] + r[None, :]) * h).clamp_min(0.0)
    P = torch.ones_like(rr) if scale is None else scale.to(rr.dtype)
    Q = P * (0.5 * h)
    # expm1(-r_ij h), expm1(-(M+1) r_ij h), h P, h P / 2 and half the last term's factor
    # exp(-M r_ij h) P h / 2, and where r_ij = 0
    return (torch.expm1(-rr), torch.expm1(-(M + 1) * rr), P * h, Q, Q * torch.exp(-M * rr),
            (rr == 0).nonzero(as_tuple=True))


def split_kernel(c: torch.Tensor, r: torch.Tensor, M: int, h: float,
                 scale: torch.Tensor | None = None, tables: tuple | None = None) -> torch.Tensor:
    """``K[a, i, j] = sum_{m=0..M} w_m exp(-(c_a + r_i + r_j) m h)`` (trapezoid ``w_m``); seconds.

    :func:`sampled_kernel` of rates that split into a per-block and a per-entry part (a grid
    read on whole rows: ``c_a = 2 mu_a``, ``r_i = nu_i``, SPEC §4), without a transcendental per
    entry: with ``x' = expm1(x)``, ``expm1(x + y) = x' + y' + x' y'``, and for ``x, y <= 0`` the
    three terms cancel by at most a factor 2 (``|x' y'| <= min(|x'|, |y'|)``), so the series
    ``expm1(-(M+1) s) / expm1(-s)`` keeps the relative precision of the direct formula while
    each entry costs a few multiply-adds on the (A,) and (n, n) tables, two blocks at a time
    (their temporaries stay in cache: 2.7x faster than whole chunks at n = 1000).

    Parameters
    ----------
    c : (A,) rates >= 0 (1/s); r : (n,) rates >= 0 (1/s).
    M : number of sample steps; h : sample interval (s).
    scale : optional (n, n) factor multiplied in, ``K[a] o scale`` (the rows form's
        ``U[R]^T U[R]``), at no extra pass.
    tables : :func:`split_tables` of the same ``r``, ``M``, ``h`` and ``scale``, if at hand.

    Returns
    -------
    (A, n, n) tensor in the dtype of ``c``; ``M h`` (times ``scale``) where ``c_a + r_i + r_j = 0``.
    """
    cc = (c * h).clamp_min(0.0)[:, None, None]
    X1, XM, AM = torch.expm1(-cc), torch.expm1(-(M + 1) * cc), torch.exp(-M * cc)
    # QZ: half the last term, exp(-M s) = exp(-M c_a h) exp(-M r_ij h)
    Y1, YM, Ph, Q, QZ, zero = tables if tables is not None else split_tables(r, M, h, scale)
    za = (cc.reshape(-1) == 0).nonzero()[:, 0].tolist()  # s = 0 where also r_ij = 0: M + 1 ones
    out = torch.empty(c.shape[0], *Y1.shape, dtype=Y1.dtype, device=Y1.device)
    for a0 in range(0, c.shape[0], 2):
        a1 = min(c.shape[0], a0 + 2)
        den = torch.addcmul(X1[a0:a1], Y1, 1.0 + X1[a0:a1])  # expm1(-s)
        num = torch.addcmul(XM[a0:a1], YM, 1.0 + XM[a0:a1], out=out[a0:a1])  # expm1(-(M+1) s)
        for a in (a for a in za if a0 <= a < a1):
            den[a - a0][zero], num[a - a0][zero] = 1.0, M + 1.0
        num.div_(den).mul_(Ph).sub_(Q).addcmul_(QZ, AM[a0:a1], value=-1.0)
    return out


#: Rates sampled (at most) to find the time basis of :func:`time_factor`.
_BASIS_RATES = 4096
#: Elements of the (rates x samples) temporaries formed at once.
_TIME_CHUNK = 1 << 23


def _exp_rows(rates: torch.Tensor, M: int, h: float) -> torch.Tensor:
    """``F[n, m] = w_m^(1/2) exp(-rates_n t_m)``: (n, M + 1), rates 1-D."""

    t = torch.arange(M + 1, dtype=rates.dtype, device=rates.device) * h
    w = trapezoid_weights(M, h, rates.dtype, rates.device)
    return torch.exp(-rates[:, None] * t[None, :]) * w.sqrt()


def time_factor(rates: torch.Tensor, M: int, h: float, tol: float | None = None):
    """A low-rank factor of the sampled kernel: ``K(rates, rates) ~ A A^T`` (SPEC §4).

    ``K = F F^T`` with ``F[n, m] = w_m^(1/2) exp(-rates_n t_m)`` has numerical rank ~20-40
    whatever N and M are (the exponentials ``exp(-r t)`` on a bounded range of ``r t`` are
    nearly dependent), so ``A = F Z`` with ``Z`` the leading right singular vectors of ``F``
    turns ``(V_S^T V_S) o K`` into a sum of ``r`` rank-``k`` terms:
    ``G_hat s = sum_j a_j o V_S^T V_S (a_j o s)`` -- ``2 r`` transforms per product instead of
    the sweeps' ``2 (M + 1)``.

    Parameters
    ----------
    rates : (..., N) eigenvalues of L (1/s, >= 0), float64 recommended.
    M, h : samples ``t_m = m h``, m = 0..M (SPEC §2).
    tol : truncation, relative: ``||K - A A^T||_2 <= tol ||K||_2`` (default: the dtype's eps,
        i.e. the rounding of K itself).

    Returns
    -------
    (A, err): A (..., N, r); ``err`` a float bounding ``||K - A A^T||_2`` (seconds):
    ``||R||_F^2`` with ``R = F (I - Z Z^T)`` evaluated at every rate (rigorous), plus the
    rounding of ``A A^T``, ``8 (M + 1 + r)^(1/2) eps ||K||``.

    Z comes from the SVD of F at (at most :data:`_BASIS_RATES`) rates spread over the sorted
    distinct values; the bound ``err`` is then checked on all of them, and the basis grows
    until it holds.
    """
    eps = torch.finfo(rates.dtype).eps
    tol = eps if tol is None else float(tol)
    flat = rates.reshape(-1).clamp_min(0.0)
    uniq, counts = torch.unique(flat, return_counts=True)
    if uniq.numel() > _BASIS_RATES:  # the basis from spread-out rates; checked on all below
        pick = torch.linspace(0, uniq.numel() - 1, _BASIS_RATES, device=uniq.device).round().long()
        sample = uniq[pick.unique()]
    else:
        sample = uniq
    _, s, Vh = torch.linalg.svd(_exp_rows(sample, M, h), full_matrices=False)
    top = float(s[0]) ** 2  # <= ||K||_2
    # Truncate where the discarded part of K (s_j^2 summed, times the rates) is below tol ||K||.
    tail = torch.flip(torch.cumsum(torch.flip(s * s, [0]), 0), [0])  # tail[j] = sum_{i>=j} s_i^2
    need = (tail * max(1.0, uniq.numel() / sample.numel()) > tol * top).sum()
    r = int(min(s.numel(), max(1, int(need))))
    while True:
        Z = Vh[:r].T  # (M + 1, r)
        err = 0.0  # ||R||_F^2 over every rate, repeats counted
        step = max(1, _TIME_CHUNK // (M + 1))
        for lo in range(0, uniq.numel(), step):
            F = _exp_rows(uniq[lo:lo + step], M, h)
            R = F - (F @ Z) @ Z.T
            c = counts[lo:lo + step].to(F.dtype)
            err += float(((R * R).sum(-1) * c).sum())
        if err <= tol * top or r == s.numel():
            break
        r = min(s.numel(), r + max(2, r // 4))
    # A for every rate (repeats included), in chunks over the rates.
    out = torch.empty(flat.numel(), r, dtype=rates.dtype, device=rates.device)
    step = max(1, _TIME_CHUNK // (M + 1))
    for lo in range(0, flat.numel(), step):
        out[lo:lo + step] = _exp_rows(flat[lo:lo + step], M, h) @ Z
    # ||K|| <= ||A||^2 + ||R||^2; plus the rounding of A A^T (inner products of length M + 1,
    # the same model as the solvers' certificates).
    knorm = float(torch.linalg.matrix_norm(out.T @ out, 2)) + err
    return out.reshape(*rates.shape, r), err + 8 * math.sqrt(M + 1 + r) * eps * knorm
