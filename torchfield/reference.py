"""High-precision references for verification (needs ``mpmath``, in the ``dev`` extra).

:func:`exact_minimiser` computes the minimiser x* of J (SPEC §3) to many digits, for checking
a result's ``error_bound`` against the truth where float64 cannot resolve it (stiff links,
extreme data scales): ``python scripts/bench_certificate.py`` and the tests use it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["exact_minimiser"]


def exact_minimiser(L, acc, T, rate, y, lam, prior=None, dps=60):
    """The minimiser x* of J (SPEC §3) with mpmath at ``dps`` digits, for the Laplacian whose
    off-diagonal entries are those of ``L`` (N, N; the diagonal is their exact sum), accessible robots ``acc`` (k,), ``T`` (s), ``rate`` (Hz), data ``y`` (M+1, k), ``lam``
    and an optional ``prior`` (N,), all taken exactly as their float64 values; ``t_m = m / rate``
    and trapezoid weights as in SPEC §3. Returns float64 (N,).

    In L's eigenbasis (mpmath's ``eigsy``) the sampled Gramian is closed-form,
    ``G^_ij = A_ij sum_m w_m exp(-(l_i + l_j) t_m)`` with ``A = V_acc^T V_acc`` (a geometric
    sum), so the cost is O(M k N) for the data and O(N^3) for the solve, in multiple
    precision: meant for tens of robots."""
    import mpmath as mp

    L = np.asarray(L, dtype=float)
    y = np.asarray(y, dtype=float)
    N, M = L.shape[0], y.shape[0] - 1
    with mp.workdps(dps):
        # The Laplacian of the given links exactly: off-diagonal entries as given, the diagonal
        # their exact sums (a float64 diagonal is rounded, so its rows do not sum to 0 and its
        # kernel would be off by ~eps ||L||: the wrong reference for stiff links)
        Lm = mp.matrix(L.tolist())
        for i in range(N):
            Lm[i, i] = -mp.fsum(Lm[i, j] for j in range(N) if j != i)
        ev, V = mp.eigsy(Lm)
        h = mp.mpf(1) / mp.mpf(rate)
        lam = mp.mpf(float(lam))
        Vacc = [[V[a, j] for j in range(N)] for a in acc]  # (k, N)
        decay = [mp.exp(-ev[i] * h) for i in range(N)]
        # b^ = sum_m w_m D_m V_acc^T y_m, with D_m = diag(decay^m)
        bhat = [mp.mpf(0)] * N
        for i in range(N):
            d, s = mp.mpf(1), mp.mpf(0)
            for m in range(M + 1):
                w = h / 2 if m in (0, M) else h
                s += w * d * mp.fsum(Vacc[a][i] * mp.mpf(float(y[m, a])) for a in range(len(acc)))
                d *= decay[i]
            bhat[i] = s

        def timesum(s):  # sum_m w_m exp(-s t_m), trapezoid weights, for s = l_i + l_j >= 0
            # expm1, not 1 - r: the kernel's computed eigenvalue is ~10^-dps ||L||, not 0, and
            # 1 - exp(-s h) would keep only a few of its digits
            s = max(s, mp.mpf(0))
            geo = mp.mpf(M + 1) if s == 0 else mp.expm1(-s * h * (M + 1)) / mp.expm1(-s * h)
            return h * (geo - (1 + mp.exp(-s * h * M)) / 2)

        A = mp.matrix(N, N)
        for i in range(N):
            for j in range(N):
                a = mp.fsum(Vacc[q][i] * Vacc[q][j] for q in range(len(acc)))
                A[i, j] = a * timesum(ev[i] + ev[j])
            A[i, i] += lam
        p = np.zeros(N) if prior is None else np.asarray(prior, dtype=float)
        rhs = mp.matrix([bhat[i] + lam * mp.fsum(V[j, i] * mp.mpf(float(p[j])) for j in range(N))
                         for i in range(N)])
        xhat = mp.lu_solve(A, rhs)
        x = [mp.fsum(V[i, j] * xhat[j] for j in range(N)) for i in range(N)]
        return np.array([float(v) for v in x])
