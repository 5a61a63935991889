"""The dense propagator ``expm`` (SPEC §2): the one-step matrix ``exp(-L h)`` by
``torch.matrix_exp``; exact, O(N^2) per step, for moderate N.
"""

from __future__ import annotations

import torch

from .base import _CACHE_ENTRIES, BLOCK_ELEMENTS, Propagator, _scatter

__all__ = ["ExpmPropagator", "matrix_exp"]


def matrix_exp(A: torch.Tensor) -> torch.Tensor:
    """``torch.linalg.matrix_exp`` of a batch (G, N, N), accurate to rounding for any G.

    torch's kernel evaluates a single matrix (G = 1) by Taylor polynomials of degree 4 and 8
    with a wrong coefficient (pytorch/pytorch#196592): for norms around 0.01 to 0.05 the
    result errs by up to ~1e-11 in float64 (measured in tests/test_propagators.py), while a
    batch of two takes the correct path. A lone matrix is therefore evaluated beside a copy."""
    if A.dim() == 3 and A.shape[0] == 1:
        return torch.linalg.matrix_exp(A.expand(2, -1, -1))[:1].clone()
    return torch.linalg.matrix_exp(A)


def _dense_laplacians(networks, dtype, device) -> torch.Tensor:
    return torch.stack([net.dense_laplacian(dtype, device) for net in networks])


class ExpmPropagator(Propagator):
    """Dense one-step matrix ``Phi = exp(-L h)`` by ``torch.matrix_exp``; a step is ``x Phi``."""

    name = "expm"
    _batched = ("acc", "phi")

    def __init__(self, networks, acc, h, dtype, device):
        super().__init__(networks, acc, h, dtype, device)
        self.phi = matrix_exp(-self.h * _dense_laplacians(networks, dtype, device))

    def step(self, s):
        return torch.matmul(s, self.phi)  # Phi symmetric: (Phi x^T)^T = x Phi

    irregular_times = True

    def step_by(self, s, dt):
        """``exp(-L dt)`` by ``torch.matrix_exp`` of its own, kept for the last
        :data:`_CACHE_ENTRIES` x 64 distinct steps (a jittered log repeats few of them)."""
        ops = self.__dict__.setdefault("_ops", {})  # dropped by select(), as the batch's are
        cache = ops.setdefault("steps", {})
        phi = cache.get(dt)
        if phi is None:
            if len(cache) >= 64 * _CACHE_ENTRIES:
                cache.pop(next(iter(cache)))
            with torch.inference_mode(False), torch.no_grad():
                if "laplacians" not in ops:
                    ops["laplacians"] = _dense_laplacians(self.networks, self.dtype, self.device)
                phi = cache[dt] = matrix_exp(-float(dt) * ops["laplacians"])
        return torch.matmul(s, phi)

    def block_size(self, B):
        # The block holds C Phi^j for j < c: (G, N, c * k).
        return int(max(1, min(32, BLOCK_ELEMENTS // max(1, self.topologies * self.k * self.n))))

    def _read_ops(self, c):
        """(C Phi^j)^T for j = 0..c-1 as (G, N, c*k), and Phi^c; cached per block length.

        The (N, c*k) layout makes the forward read one matmul and the adjoint one matmul with
        the transposed operand, neither of which copies the block."""
        def build():
            # Phi^j is symmetric, so its accessible columns (C Phi^j)^T = Phi^j C^T: advance
            # only those k columns (N^2 k per power), never the N x N powers themselves.
            cols = [_scatter(torch.eye(self.k, dtype=self.dtype, device=self.device)
                             .expand(self.topologies, -1, -1), self.acc, self.n).transpose(1, 2)]
            for _ in range(c - 1):
                cols.append(self.phi @ cols[-1])
            # One N x N power to jump a block: log2(c) products once, not c steps per block.
            R = torch.stack(cols, 2).reshape(self.topologies, self.n, c * self.k)  # (G, N, c, k) flattened
            return R, torch.linalg.matrix_power(self.phi, c)

        return self._cached(c, build)

    def forward_block(self, s, c):
        R, power = self._read_ops(c)
        G, B, _ = s.shape
        return torch.matmul(s, R).reshape(G, B, c, self.k), torch.matmul(s, power)

    def adjoint_block(self, p, q):
        G, B, c, k = q.shape
        R, power = self._read_ops(c)
        acc = torch.matmul(q.reshape(G, B, c * k), R.transpose(1, 2))
        return acc if p is None else acc + torch.matmul(p, power)
