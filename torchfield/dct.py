"""Orthonormal DCT-II and its inverse (DCT-III) on ``torch.fft``.

torch has no DCT of its own (pytorch #49016). These follow Makhoul (1980): reorder the
input so that one complex FFT of the same length gives the DCT, ``O(n log n)``, on any
device and dtype that ``torch.fft`` supports. They match ``scipy.fft.dct(x, type=2,
norm="ortho")`` and ``idct`` to rounding (tested).

The orthonormal DCT-II basis is exactly the eigenbasis of the path-graph Laplacian
(SPEC §4): column ``j`` is ``s_j cos(pi j (i + 1/2) / n)``, so ``dct(x)`` gives the
modal coordinates ``V^T x`` of a chain state, and ``dct`` along both lattice axes those
of a grid state.
"""

from __future__ import annotations

import math

import torch

__all__ = ["dct", "dct_basis", "idct"]


def _twiddle(n: int, dtype, device, sign: float) -> torch.Tensor:
    k = torch.arange(n, dtype=dtype, device=device)
    return torch.polar(torch.ones_like(k), sign * math.pi * k / (2 * n))


def _ortho_scale(n: int, dtype, device) -> torch.Tensor:
    s = torch.full((n,), math.sqrt(2.0 / n), dtype=dtype, device=device)
    s[0] = math.sqrt(1.0 / n)
    return s


def dct(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Orthonormal DCT-II of a real tensor along ``dim`` (same shape and dtype).

    Examples
    --------
    >>> import torch
    >>> from torchfield.dct import dct, idct
    >>> dct(torch.arange(4, dtype=torch.float64))
    tensor([ 3.0000, -2.2304,  0.0000, -0.1585], dtype=torch.float64)
    """
    x = x.movedim(dim, -1)
    n = x.shape[-1]
    v = torch.cat([x[..., ::2], x[..., 1::2].flip(-1)], dim=-1)
    V = torch.fft.fft(v, dim=-1)
    X = (V * _twiddle(n, x.dtype, x.device, -1.0)).real * _ortho_scale(n, x.dtype, x.device)
    return X.movedim(-1, dim)


def idct(X: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Inverse of :func:`dct` (the orthonormal DCT-III) along ``dim``.

    Examples
    --------
    >>> import torch
    >>> from torchfield.dct import dct, idct
    >>> x = torch.arange(4, dtype=torch.float64)
    >>> torch.allclose(idct(dct(x)), x)
    True
    """
    X = X.movedim(dim, -1)
    n = X.shape[-1]
    Xu = X / _ortho_scale(n, X.dtype, X.device)
    # W_k V_k = X_k - i X_{n-k}, with X_n = 0  (V the FFT of the reordered input).
    Xrev = torch.cat([torch.zeros_like(Xu[..., :1]), Xu[..., 1:].flip(-1)], dim=-1)
    V = torch.complex(Xu, -Xrev) * _twiddle(n, X.dtype, X.device, 1.0)
    v = torch.fft.ifft(V, dim=-1).real
    x = torch.empty_like(v)
    half = (n + 1) // 2
    x[..., ::2] = v[..., :half]
    x[..., 1::2] = v[..., half:].flip(-1)
    return x.movedim(-1, dim)


def dct_basis(n: int, dtype: torch.dtype = torch.float64,
              device: torch.device | str | None = None) -> torch.Tensor:
    """The orthonormal DCT-II basis as an (n, n) matrix ``V[i, j] = s_j cos(pi j (i + 1/2) / n)``.

    ``dct(x) == x @ V`` and ``idct(z) == z @ V.T``.
    """
    i = torch.arange(n, dtype=dtype, device=device)[:, None]
    j = torch.arange(n, dtype=dtype, device=device)[None, :]
    return torch.cos(math.pi * j * (i + 0.5) / n) * _ortho_scale(n, dtype, device)
