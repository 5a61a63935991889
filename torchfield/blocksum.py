"""Products whose contraction runs over many samples, summed block by block.

A float64 GEMM whose inner dimension holds 10^5 samples can be off by thousands of units in the
last place (one long accumulation: measured with torch 2.13's MKL on CPU, chain(4) read for
200 s at 500 Hz), far beyond the rounding the certificate of SPEC §3 allows for G and b. Summed
in blocks of at most :data:`BLOCK` samples, whose partial products are then added by
``torch.sum`` (a cascade), the same product is within a few units (tests/test_blocksum.py).
"""

from __future__ import annotations

import torch

__all__ = ["BLOCK", "sample_matmul"]

#: Samples per block of a long contraction.
BLOCK = 256
#: Elements of the blocks' partial products held at once (2^22: 32 MiB in float64).
PARTIALS = 1 << 22


def sample_matmul(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``A @ B`` for ``A`` (..., m, K) and ``B`` (..., K, n) (batch dimensions broadcast),
    with the contraction over K summed in blocks of :data:`BLOCK` (module docstring). Where K
    is at most two blocks (the paper's 501 samples), a plain ``torch.matmul``: within ~8 units,
    and the blocks' copies would cost more than the product. Blocks are multiplied a group at a
    time (:data:`PARTIALS`) and the groups' sums added in turn. Plain torch ops: any device,
    dtype and autograd."""
    K = A.shape[-1]
    if K <= 2 * BLOCK:
        return torch.matmul(A, B)
    m, n = A.shape[-2], B.shape[-1]
    # the broadcast batch is at most the larger of the two (torch.broadcast_shapes imports sympy)
    per_block = max(1, m * n * max(A.shape[:-2].numel(), B.shape[:-2].numel()))
    whole = K // BLOCK
    group = max(1, min(whole, PARTIALS // per_block))
    total = None
    for g0 in range(0, whole, group):
        g1 = min(whole, g0 + group)
        a = A[..., g0 * BLOCK:g1 * BLOCK].unflatten(-1, (g1 - g0, BLOCK)).movedim(-2, -3)
        b = B[..., g0 * BLOCK:g1 * BLOCK, :].unflatten(-2, (g1 - g0, BLOCK))
        part = torch.matmul(a, b).sum(-3)  # (..., m, n): the blocks' products, a cascade sum
        total = part if total is None else total + part
    if whole * BLOCK < K:
        total = total + torch.matmul(A[..., whole * BLOCK:], B[..., whole * BLOCK:, :])
    return total
