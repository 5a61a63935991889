"""The general case of SPEC §12: dense N x N covariances, updated in information form.

For observers, received samples or priors that differ between windows (no shared eigenbasis).
With the predicted covariance ``P- = L L^T`` (Cholesky; an eigen-root where P- is singular) and
the window's ``S = H^T H``, the update ``P+ = (P-^-1 + S / sigma^2)^-1`` is formed as

    K = I + L^T S L / sigma^2 = Lk Lk^T,     P+ = W^T W,  W = Lk^-1 L^T

(K has every eigenvalue >= 1: a well-conditioned Cholesky whatever P- is), the mean as
``m+ = m- + P+ (H^T y~ - S m-) / sigma^2`` and the window's log-likelihood with
``log det(sigma^2 I + H P- H^T) = n log sigma^2 + 2 sum log diag Lk`` (determinant lemma) and the
Woodbury form of the quadratic, never the (M+1)k-square matrix. The smoother is
Rauch-Tung-Striebel with ``A_j = P_j F^T (P-_{j+1})^-1`` by Cholesky solves.

Memory: the filtered and predicted covariances of every window, ``2 J N^2`` float64 (stated up
front by :func:`general_memory`), plus the smoothed ones when kept.
"""

from __future__ import annotations

import math

import torch

from ..memory import check_memory, estimate_bytes

__all__ = ["dense_filter_step", "dense_predict", "dense_smooth", "general_memory"]

_F64 = torch.float64
_LOG2PI = math.log(2.0 * math.pi)


def general_memory(n: int, J: int, keep_cov: bool = True) -> int:
    """Bytes the general route holds for J windows of N robots (float64)."""
    return estimate_bytes(n, n, copies=(3 if keep_cov else 2) * J + 4)


def check_general_memory(n: int, J: int, keep_cov: bool = True) -> int:
    nbytes = general_memory(n, J, keep_cov)
    check_memory(nbytes, f"the tracking filter's dense covariances ({J} windows of N = {n} robots)",
                 hint="fewer robots or windows, or one observer with F = a I and prior_std (the "
                      "fast route, O(N J))")
    return nbytes


def _root(P):
    """``L`` with ``P = L L^T``: Cholesky, else the eigen-root of the PSD part (P singular)."""
    L, info = torch.linalg.cholesky_ex(P)
    if not int(info):
        return L, True
    w, V = torch.linalg.eigh(0.5 * (P + P.T))
    return V * w.clamp_min(0.0).sqrt(), False


def dense_predict(m, P, F, Q):
    """``m- = F m`` (rows of ``m`` (B, N)), ``P- = F P F^T + Q``."""
    mp = m @ F.T
    Pp = F @ P @ F.T + Q
    return mp, 0.5 * (Pp + Pp.T)


def dense_filter_step(mp, Pp, info, sigma, p):
    """One update: ``(m+ (B, N), P+ (N, N), log-lik (B,))`` from the predicted anomaly mean ``mp``
    and covariance ``Pp``. ``info.n == 0``: no update, log-likelihood 0."""
    B = mp.shape[0]
    if info.n == 0:
        return mp, Pp, torch.zeros(B, dtype=_F64)
    S = info.matrix()
    s2 = sigma * sigma
    Sp = S @ p
    bt = info.b - Sp  # H^T (y - H p)
    yt = info.yy - 2.0 * (info.b @ p) + float(p @ Sp)
    L, _ = _root(Pp)
    n = S.shape[0]
    K = torch.eye(n, dtype=_F64) + (L.T @ S @ L) / s2
    Lk = torch.linalg.cholesky(0.5 * (K + K.T))
    W = torch.linalg.solve_triangular(Lk, L.T, upper=False)
    Pf = W.T @ W
    Pf = 0.5 * (Pf + Pf.T)
    Smp = mp @ S
    g = bt - Smp  # H^T (y~ - H m-)
    gP = g @ Pf
    mf = mp + gP / s2
    rr = yt - 2.0 * (mp * bt).sum(-1) + (Smp * mp).sum(-1)
    quad = rr / s2 - (gP * g).sum(-1) / (s2 * s2)
    logdet = info.n * math.log(s2) + 2.0 * torch.log(Lk.diagonal()).sum()
    ll = -0.5 * (info.n * _LOG2PI + logdet + quad)
    return mf, Pf, ll


def _solve_predicted(Pp, X):
    """``Pp^-1 X`` by Cholesky; the pseudo-inverse where ``Pp`` is singular (no change: RTS gain 0
    on the null space)."""
    L, info = torch.linalg.cholesky_ex(Pp)
    if not int(info):
        return torch.cholesky_solve(X, L)
    return torch.linalg.pinv(Pp, hermitian=True) @ X


def dense_smooth(mf, Pf, mp, Pp, F, keep_cov: bool = True):
    """Rauch-Tung-Striebel: lists of filtered ``mf`` (B, N), ``Pf`` and predicted ``mp``, ``Pp``
    (index j: the prediction for window j) -> smoothed means (J, B, N), variances (J, N) and, with
    ``keep_cov``, the smoothed covariances (list of J (N, N))."""
    J = len(mf)
    ms = [None] * J
    vs = [None] * J
    covs = [None] * J if keep_cov else None
    m_next, P_next = mf[-1], Pf[-1]
    ms[-1], vs[-1] = m_next, P_next.diagonal().clone()
    if keep_cov:
        covs[-1] = P_next
    for j in range(J - 2, -1, -1):
        A = _solve_predicted(Pp[j + 1], F @ Pf[j]).T  # P_j F^T Pp^-1
        m = mf[j] + (m_next - mp[j + 1]) @ A.T
        P = Pf[j] + A @ (P_next - Pp[j + 1]) @ A.T
        P = 0.5 * (P + P.T)
        ms[j], vs[j] = m, P.diagonal().clone()
        if keep_cov:
            covs[j] = P
        m_next, P_next = m, P
    return torch.stack(ms), torch.stack(vs).clamp_min(0.0), covs
