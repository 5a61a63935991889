import numpy as np
import pytest
import scipy.fft
import torch

from torchfield.dct import dct, dct_basis, idct
from torchfield.networks import path_eigenvalues


@pytest.mark.parametrize("n", [1, 2, 3, 8, 15, 64, 101])
def test_dct_matches_scipy_and_inverts(n):
    x = torch.randn(3, n, 2, dtype=torch.float64)
    ref = scipy.fft.dct(x.numpy(), type=2, norm="ortho", axis=1)
    np.testing.assert_allclose(dct(x, dim=1).numpy(), ref, atol=1e-13)
    np.testing.assert_allclose(idct(torch.from_numpy(ref), dim=1).numpy(),
                               scipy.fft.idct(ref, type=2, norm="ortho", axis=1), atol=1e-13)
    assert torch.allclose(idct(dct(x, 1), 1), x, atol=1e-13)


def test_dct_basis_diagonalises_the_path_laplacian():
    n = 12
    L = np.diag(np.r_[1.0, np.full(n - 2, 2.0), 1.0]) - np.eye(n, k=1) - np.eye(n, k=-1)
    V = dct_basis(n).numpy()
    np.testing.assert_allclose(V.T @ V, np.eye(n), atol=1e-13)
    np.testing.assert_allclose(V.T @ L @ V, np.diag(path_eigenvalues(n).numpy()), atol=1e-12)


def test_dct_float32():
    x = torch.randn(5, 33)
    ref = scipy.fft.dct(x.numpy().astype(np.float64), type=2, norm="ortho")
    assert dct(x).dtype == torch.float32
    np.testing.assert_allclose(dct(x).numpy(), ref, atol=1e-5)
