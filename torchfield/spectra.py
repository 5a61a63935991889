"""The eigendecomposition of graph Laplacians, with the kernel put in exactly (SPEC §1, §3).

``L = V diag(lam) V^T`` for symmetric graph Laplacians. The kernel of a Laplacian is known
exactly: one constant vector per connected component. It is put in exactly, so that the
slowest modes, which never decay, carry no eigensolver error: the kernel ``K`` (orthonormal
indicator columns) is moved just below the spectrum (``L - s K K^T``, ``s`` 1e-3 of the
Gershgorin bound ``2 max_i L_ii``, far above eigh's error and below ``lambda_max``, so the norm
is unchanged; ``K`` commutes with ``L``), eigh returns the rest of the spectrum apart from it
however close to 0 a slow mode lies, and the returned basis is ``[K, rest]`` with the rest
orthogonalised against ``K`` twice (orthogonal to rounding) and its eigenvalues clamped at 0
(``L >= 0``). Every consumer of a Laplacian eigenbasis (the eigh propagator, placement's modal
models, observability, the link-weight models) takes it from :func:`laplacian_eigh`.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["component_labels", "laplacian_eigh"]

#: Where the kernel is put: this fraction of the Gershgorin bound below 0.
KERNEL_SHIFT = 1e-3


def component_labels(L: torch.Tensor) -> torch.Tensor:
    """The connected component of each robot (N,) long, from the links (non-zero off-diagonal
    entries) of a dense Laplacian (N, N): a link of weight 0 is no link."""
    from scipy.sparse import csgraph, csr_matrix

    A = L.detach().cpu().double().numpy()
    adj = np.abs(A - np.diag(np.diag(A))) > 0
    _, labels = csgraph.connected_components(csr_matrix(adj), directed=False)
    return torch.from_numpy(labels.astype(np.int64))


def laplacian_eigh(L: torch.Tensor, labels=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(lam, V, kernel_dim)`` of Laplacians ``L`` (N, N) or (G, N, N) (module docstring).

    ``lam`` (..., N) ascending, the first ``kernel_dim`` exactly 0; ``V`` (..., N, N) with the
    eigenvectors as columns, the first ``kernel_dim`` the normalised component indicators;
    ``kernel_dim`` (...,) long. ``labels``: each topology's component labels (N,) (a tensor
    for one Laplacian, a list for a batch), if known; else read from ``L``'s links."""
    one = L.dim() == 2
    Ls = L[None] if one else L
    if labels is None:
        labels = [component_labels(Lg) for Lg in Ls]
    elif one or isinstance(labels, torch.Tensor):
        labels = [labels] if one else list(labels)
    G = Ls.shape[0]
    dtype, dev = Ls.dtype, Ls.device
    with torch.no_grad():
        shifted = Ls.detach().clone()
        kernels = []
        for g in range(G):
            lab = labels[g].to(dev)
            K = torch.nn.functional.one_hot(lab, int(lab.max()) + 1).to(dtype)
            K = K / K.sum(0).sqrt()
            gershgorin = max(2.0 * float(Ls[g].diagonal().max()), 1.0)
            shifted[g] -= KERNEL_SHIFT * gershgorin * (K @ K.T)
            kernels.append(K)
        lam, V = torch.linalg.eigh(shifted)
        dims = []
        for g, K in enumerate(kernels):
            c = K.shape[1]
            rest, lam_rest = V[g, :, c:], lam[g, c:].clamp_min(0.0)
            for _ in range(2):  # twice: orthogonal to K to rounding
                rest = rest - K @ (K.T @ rest)
            V[g] = torch.cat([K, rest / rest.norm(dim=0).clamp_min(torch.finfo(dtype).tiny)], 1)
            lam[g] = torch.cat([torch.zeros(c, dtype=dtype, device=dev), lam_rest])
            dims.append(c)
    kdim = torch.tensor(dims)
    return (lam[0], V[0], kdim[0]) if one else (lam, V, kdim)
