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
    """The 60-digit minimiser of J (torchfield.reference, mpmath): an independent algorithm in
    independent arithmetic."""
    from torchfield.reference import exact_minimiser

    return exact_minimiser(L, acc, T, rate, y, lam, prior=prior, dps=dps)
