import numpy as np
import pytest
import scipy.linalg
import torch


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    np.random.seed(0)


def dense_series(L, acc, x0, T, rate):
    """Independent reference: y_m = C expm(-L t_m) x0 with scipy, (B, M+1, k)."""
    L = np.asarray(L, dtype=float)
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    M = round(T * rate)
    out = np.empty((x0.shape[0], M + 1, len(acc)))
    for m in range(M + 1):
        E = scipy.linalg.expm(-L * m / rate)
        out[:, m] = (x0 @ E.T)[:, acc]
    return out


def trapezoid(M, rate):
    w = np.full(M + 1, 1.0 / rate)
    w[0] = w[-1] = 0.5 / rate
    return w


def dense_gramian(L, acc, T, rate):
    """Independent sampled Gramian: sum_m w_m E_m^T C^T C E_m with scipy expm."""
    L = np.asarray(L, dtype=float)
    M = round(T * rate)
    w = trapezoid(M, rate)
    G = np.zeros_like(L)
    for m in range(M + 1):
        E = scipy.linalg.expm(-L * m / rate)[acc]
        G += w[m] * E.T @ E
    return G


requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


# The suite runs tiny problems on 2 shared cores: intra-op threads only add synchronisation
# (sparse CSR products were seen 100x slower with 2 threads on a loaded machine).
torch.set_num_threads(1)


def mp_minimiser(L, acc, T, rate, y, lam, prior=None, dps=60):
    """Independent high-precision minimiser x* of J (SPEC §3) with mpmath at ``dps`` digits,
    for a Laplacian ``L`` (N, N) and data ``y`` (M+1, k) taken exactly as their float64 values.

    In L's eigenbasis (mpmath's ``eigsy``) the sampled Gramian is closed-form:
    ``G^_ij = A_ij sum_m w_m exp(-(l_i + l_j) t_m)`` with ``A = V_acc^T V_acc``, so the cost is
    O(M k N) for the data and O(N^3) for the solve. Returns float64 (N,)."""
    import mpmath as mp

    L = np.asarray(L, dtype=float)
    y = np.asarray(y, dtype=float)
    N, M = L.shape[0], y.shape[0] - 1
    with mp.workdps(dps):
        ev, V = mp.eigsy(mp.matrix(L.tolist()))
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

        def timesum(r):  # sum_m w_m r^m, trapezoid weights
            geo = mp.mpf(M + 1) if r == 1 else (1 - r ** (M + 1)) / (1 - r)
            return h * (geo - (1 + r ** M) / 2)

        A = mp.matrix(N, N)
        for i in range(N):
            for j in range(N):
                a = mp.fsum(Vacc[q][i] * Vacc[q][j] for q in range(len(acc)))
                A[i, j] = a * timesum(decay[i] * decay[j])
            A[i, i] += lam
        p = np.zeros(N) if prior is None else np.asarray(prior, dtype=float)
        rhs = mp.matrix([bhat[i] + lam * mp.fsum(V[j, i] * mp.mpf(float(p[j])) for j in range(N))
                         for i in range(N)])
        xhat = mp.lu_solve(A, rhs)
        x = [mp.fsum(V[i, j] * xhat[j] for j in range(N)) for i in range(N)]
        return np.array([float(v) for v in x])
