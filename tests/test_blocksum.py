"""Products over long runs of samples, summed block by block (torchfield/blocksum.py), against
long-double sums."""

import numpy as np
import pytest
import torch

from torchfield import blocksum
from torchfield.blocksum import BLOCK, sample_matmul

EPS = np.finfo(np.float64).eps


def _exact(A, B):
    return np.matmul(A.numpy().astype(np.longdouble), B.numpy().astype(np.longdouble))


@pytest.mark.parametrize("K", [2 * BLOCK + 1, 5 * BLOCK - 3, 100_003])
def test_a_long_contraction_is_within_a_few_units_of_the_exact_sum(K):
    g = torch.Generator().manual_seed(K)
    # positive terms decaying along the samples, as the time sums are: no cancellation to hide in
    decay = torch.exp(-torch.arange(K, dtype=torch.float64) / K)
    A = torch.rand(2, 3, K, generator=g, dtype=torch.float64) * decay
    B = torch.rand(1, K, 4, generator=g, dtype=torch.float64)
    C = sample_matmul(A, B)
    exact = _exact(A, B)
    assert C.shape == (2, 3, 4)
    assert float(np.abs(C.numpy() - exact).max() / np.abs(exact).max()) <= 8 * EPS


def test_short_contractions_are_torchs_own_product():
    A, B = torch.randn(3, 2 * BLOCK, dtype=torch.float64), torch.randn(2 * BLOCK, 5, dtype=torch.float64)
    assert torch.equal(sample_matmul(A, B), torch.matmul(A, B))


def test_groups_of_blocks_and_strided_operands_give_the_same_product(monkeypatch):
    g = torch.Generator().manual_seed(0)
    A = torch.randn(4, 7 * BLOCK + 11, 3, generator=g, dtype=torch.float64).transpose(1, 2)  # strided
    B = torch.randn(7 * BLOCK + 11, 2, generator=g, dtype=torch.float64)
    whole = sample_matmul(A, B)
    monkeypatch.setattr(blocksum, "PARTIALS", 1)  # one block at a time
    np.testing.assert_allclose(sample_matmul(A, B).numpy(), whole.numpy(), rtol=0, atol=64 * EPS * float(whole.abs().max()))
    np.testing.assert_allclose(whole.numpy(), _exact(A, B).astype(np.float64), rtol=0, atol=64 * EPS * float(whole.abs().max()))


def test_gradients_flow_through_the_blocks():
    a = torch.randn(2, 3, 3 * BLOCK + 5, dtype=torch.float64, requires_grad=True)
    b = torch.randn(3 * BLOCK + 5, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(sample_matmul, (a, b))
