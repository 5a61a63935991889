"""The model in the link weights: ``L(w)``, a network with new weights, and the dense model
``y_m = C exp(-L(w) t_m) x0`` with its Jacobians in the fields and the weights (SPEC §10,
docs/structure.md). Used by calibration and the model-mismatch prediction."""

from __future__ import annotations

import numpy as np
import torch

from ..linkgrad import exp_derivative_kernel
from ..networks import Network, from_edges
from ..spectra import laplacian_eigh
from ..validate import renamed_keyword

__all__ = ["laplacian_from_weights", "with_weights"]

_F64 = torch.float64


def laplacian_from_weights(n: int, edges: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Dense ``L(w) = sum_e w_e (e_i - e_j)(e_i - e_j)^T`` (N, N); differentiable in ``weights``
    (any sign: a weight < 0 gives a symmetric matrix that is no longer a Laplacian)."""
    i, j = edges[:, 0], edges[:, 1]
    w = weights
    L = torch.zeros(n, n, dtype=w.dtype, device=w.device)
    L = L.index_put((i, j), -w, accumulate=True).index_put((j, i), -w, accumulate=True)
    deg = torch.zeros(n, dtype=w.dtype, device=w.device).index_add(0, i, w).index_add(0, j, w)
    return L + torch.diag(deg)


@renamed_keyword("net", "network")
def with_weights(network: Network, weights, name: str | None = None) -> Network:
    """``network`` with new edge weights (E,) on the same edges; edges of weight 0 are dropped
    (a cut link). Negative or non-finite weights are refused, naming the edge."""
    w = torch.as_tensor(np.asarray(weights, dtype=np.float64))
    if w.shape != (network.num_edges,):
        raise ValueError(f"weights must have one entry per edge of {network.name}: shape "
                         f"({network.num_edges},), got {tuple(w.shape)}")
    bad = ~torch.isfinite(w) | (w < 0)
    if bad.any():
        e = int(bad.nonzero()[0, 0])
        i, j = network.edges[e].tolist()
        raise ValueError(f"edge ({i}, {j}) would get weight {float(w[e]):g}: weights must be finite "
                         "and >= 0 (0 cuts the link)")
    keep = w > 0
    return from_edges(network.edges[keep], network.n, w[keep], network.positions,
                      name or f"{network.name}*")


class _Model:
    """``y_m = C exp(-L(w) t_m) x0`` for one network's edges at weights ``w`` (float64), by the
    eigendecomposition of the dense L(w), and its Jacobians (SPEC §10, docs/structure.md)."""

    def __init__(self, n, edges, w, acc, M, h, t=None):
        self.n, self.edges, self.acc, self.M, self.h = n, edges, acc, M, h
        self.w = w
        # a link at weight 0 is no link: the kernel follows the weights (torchfield.spectra)
        self.lam, self.V, _ = laplacian_eigh(laplacian_from_weights(n, edges, w))
        self.Vc = self.V[acc]  # (k, N)
        self.beta = self.V[edges[:, 0]] - self.V[edges[:, 1]]  # (E, N)
        # the sample times: the grid m h, or the union grid of per-robot times (SPEC §13)
        self.t = torch.arange(M + 1, dtype=_F64) * h if t is None else t.to(_F64)
        self.decay = torch.exp(-self.t[:, None] * self.lam[None, :])  # (M+1, N)

    def reads(self, x):
        """(B, N) -> (B, M+1, k)."""
        s = x @ self.V
        return torch.einsum("bn,mn,kn->bmk", s, self.decay, self.Vc)

    def field_jacobian(self):
        """``d y_m / d x0`` (M+1, k, N), the same for every field."""
        return torch.einsum("kn,mn,jn->mkj", self.Vc, self.decay, self.V)

    def weight_jacobian(self, x, chunk_elements: int = 1 << 22):
        """``d y_m / d w_e`` (B, M+1, k, E): ``C V (beta_e o (F_m (beta_e o s)))``."""
        s = x @ self.V  # (B, N)
        B, N, E = s.shape[0], self.n, len(self.edges)
        U = self.beta[None] * s[:, None, :]  # (B, E, N)
        out = torch.empty(B, self.M + 1, len(self.acc), E, dtype=_F64)
        c = max(1, chunk_elements // max(1, B * E * N + N * N))
        li, lj = self.lam[None, :, None], self.lam[None, None, :]
        for m0 in range(0, self.M + 1, c):
            m1 = min(self.M + 1, m0 + c)
            F = exp_derivative_kernel(li, lj, self.t[m0:m1, None, None])  # (c, N, N)
            Z = torch.einsum("mij,bej->bmei", F, U) * self.beta[None, None]  # (B, c, E, N)
            out[:, m0:m1] = torch.einsum("bmei,ki->bmke", Z, self.Vc)
        return out


def _check_edge_weights(w, E: int, what: str, nonnegative: bool, edges) -> torch.Tensor:
    w = torch.as_tensor(np.asarray(w, dtype=np.float64))
    if w.shape != (E,):
        raise ValueError(f"{what} must have one entry per edge, shape ({E},), got {tuple(w.shape)}")
    bad = ~torch.isfinite(w)
    if nonnegative:
        bad |= w < 0
    if bad.any():
        e = int(bad.nonzero()[0, 0])
        i, j = edges[e].tolist()
        need = "finite and >= 0 (nonnegative=True)" if nonnegative else "finite"
        raise ValueError(f"{what}: edge ({i}, {j}) has weight {float(w[e]):g}; weights must be {need}")
    return w
