"""The exact fast case of SPEC §12: one eigenbasis, N scalar recursions per window.

When every window has the same ``S = H^T H`` (one observer, the same received samples),
``F = a I`` and ``P_0 = tau^2 I``, ``Q = q I``, every covariance of the filter and the smoother
is ``U diag(v) U^T`` with ``S = U diag(d) U^T``. With a prior covariance C (``P_0 = C``,
``Q = q C``) the same holds after whitening by its Cholesky factor ``C = L L^T``: in
``w = L^-1 (x - p)``, ``P_0 = I``, ``Q = q I`` and the information is ``L^T S L = U diag(d) U^T``.
Either way the basis vectors at the robots are the columns of ``V = L U`` (``L = tau I`` folded
into v without C), every covariance is ``V diag(v) V^T``, and in the coordinates z (``x - p = V z``)
each mode i is a scalar Kalman filter with information ``d_i / sigma^2`` per window and data
``beta = V^T H^T (y - H p)``::

    v+ = v- / (1 + v- d / sigma^2),   z+ = z- + v+ (beta - d z-) / sigma^2     (update)
    z- = a z+,                        v- = a^2 v+ + q                          (predict)

and the window's log-likelihood (determinant lemma and Woodbury, never the (M+1)k-square matrix)::

    -1/2 [ n log(2 pi sigma^2) + sum_i log(1 + v-_i d_i / sigma^2)
           + |y - H m-|^2 / sigma^2 - sum_i v+_i (beta_i - d_i z-_i)^2 / sigma^4 ]

with ``|y - H m-|^2 = |y~|^2 - 2 z-.beta + sum_i d_i z-_i^2`` and ``y~ = y - H p``.
A window with no received sample is a pure prediction. Memory: V (N^2) and O(N J) per history.
"""

from __future__ import annotations

import math

import torch

from ..memory import check_memory, estimate_bytes

__all__ = ["Basis", "BlockBasis", "fast_filter_step", "fast_smooth", "make_basis"]

_F64 = torch.float64
_LOG2PI = math.log(2.0 * math.pi)


class Basis:
    """The shared basis: ``V = L U`` (N, N) with ``L^T H^T H L = U diag(d) U^T`` (``L = I``, or
    the Cholesky factor of the prior covariance), d (N,) >= 0, its key, the prior mean p and
    ``H^T H p``, ``p^T H^T H p``. ``U = None``: the identity (before any data)."""

    def __init__(self, U, d, key, p, Sp, pSp: float):
        self.U, self.d, self.key, self.p, self.Sp, self.pSp = U, d, key, p, Sp, pSp
        self._W = None

    def data(self, info):
        """``(beta (B, N), |y~|^2 (B,))`` of a window in the basis (anomaly data)."""
        bt = info.b - self.Sp  # H^T (y - H p)
        yt = info.yy - 2.0 * (info.b @ self.p) + self.pSp
        return self.from_robots(bt), yt

    def from_robots(self, v):
        """``V^T v`` for v (..., N)."""
        return v if self.U is None else v @ self.U

    def to_robots(self, z):
        """``V z`` for z (..., N): an anomaly at the robots."""
        return z if self.U is None else z @ self.U.T

    def to_robots_mean(self, z):
        return self.p + self.to_robots(z)

    def to_robots_var(self, v):
        """``diag(V diag(v) V^T)`` for v (N,) or (J, N) -> (J, N): one row-matrix product either
        way, so a window's variances are the same numbers online and offline."""
        v = v if v.dim() == 2 else v[None]
        if self.U is None:
            return v.clone()
        if self._W is None:
            self._W = (self.U * self.U).T.contiguous()
        return v @ self._W

    def matrix(self) -> torch.Tensor:
        """V (N, N) float64 (its columns are the basis vectors at the robots)."""
        return torch.eye(self.p.shape[0], dtype=_F64) if self.U is None else self.U

    @property
    def nbytes(self) -> int:
        """Bytes the basis holds (V, and its squares once variances were asked)."""
        return 0 if self.U is None else 2 * self.U.numel() * 8

    def covariance(self, v) -> torch.Tensor:
        """``V diag(v) V^T`` (N, N) for v (N,)."""
        V = self.matrix()
        return (V * v) @ V.T


class BlockBasis(Basis):
    """The basis of an ``H^T H`` held in blocks (:class:`~torchfield.normal.forms.BlockForm`):
    its per-block eigenvectors, never an N x N matrix (a grid read on whole rows: one
    ``l2 x l2`` block per column frequency, SPEC §4). The same interface as :class:`Basis`."""

    def __init__(self, form, d, key, p, Sp, pSp: float):
        super().__init__(None, d, key, p, Sp, pSp)
        self.form = form

    def _in(self, v):
        f = self.form
        return v.reshape(1, -1, v.shape[-1]).to(f.dtype).to(f.device)

    def from_robots(self, v):
        return self.form.project(self._in(v))[0].to(_F64).cpu().reshape(v.shape)

    def to_robots(self, z):
        return self.form.unproject(self._in(z))[0].to(_F64).cpu().reshape(z.shape)

    def to_robots_var(self, v):
        v = v if v.dim() == 2 else v[None]
        f = self.form
        return f._weighted_eigvec_diag(v.to(f.dtype).to(f.device)).to(_F64).cpu()

    @property
    def nbytes(self) -> int:
        """The blocks, their eigenvectors and those squared at the robots' rows: 3 N l2."""
        f = self.form
        return 3 * f.topologies * f.nb * f.bs * f.bs * (torch.finfo(f.dtype).bits // 8)

    def matrix(self) -> torch.Tensor:
        n = self.p.shape[0]
        check_memory(estimate_bytes(n, n, copies=2), f"the tracking basis as an N x N matrix (N = {n})",
                     hint="one observer with the same received samples in every window keeps it "
                          "in blocks (the fast route)")
        return self.to_robots(torch.eye(n, dtype=_F64)).T.contiguous()


def make_basis(info, p, L=None) -> Basis:
    """One eigendecomposition of the window's ``H^T H`` (or of ``L^T H^T H L``), float64: block
    by block where ``H^T H`` is held in blocks and there is no prior covariance to whiten by."""
    n = info.b.shape[-1]
    if info.form is not None and L is None:
        d = info.form.eigh()[0].reshape(-1).to(_F64).cpu()
        Sp = info.product(p)
        return BlockBasis(info.form, d.clamp_min(0.0), info.key, p, Sp, float(p @ Sp))
    check_memory(estimate_bytes(n, n, copies=4), f"the eigendecomposition of H^T H (N = {n})",
                 hint="fewer robots")
    S = info.matrix()
    if L is None:
        d, U = torch.linalg.eigh(S)
    else:
        Sw = L.T @ S @ L
        d, U = torch.linalg.eigh(0.5 * (Sw + Sw.T))
        U = L @ U
    Sp = S @ p
    return Basis(U=U, d=d.clamp_min(0.0), key=info.key, p=p, Sp=Sp, pSp=float(p @ Sp))


def fast_filter_step(zp, vp, info, basis, sigma):
    """One update in the eigenbasis: ``(z+ (B, N), v+ (N,), log-lik (B,))`` from the predicted
    ``zp`` (B, N), ``vp`` (N,). ``info.n == 0``: no update, log-likelihood 0."""
    B = zp.shape[0]
    if info.n == 0:
        return zp, vp, torch.zeros(B, dtype=_F64)
    s2 = sigma * sigma
    d = basis.d
    beta, yt = basis.data(info)
    r = vp * d / s2
    vf = vp / (1.0 + r)
    g = beta - d * zp
    zf = zp + g * (vf / s2)
    rr = yt - 2.0 * (zp * beta).sum(-1) + (d * zp * zp).sum(-1)
    quad = rr / s2 - (vf * g * g).sum(-1) / (s2 * s2)
    logdet = info.n * math.log(s2) + torch.log1p(r).sum()
    ll = -0.5 * (info.n * _LOG2PI + logdet + quad)
    return zf, vf, ll


def fast_smooth(zf, vf, zp, vp, a):
    """Rauch-Tung-Striebel per mode: filtered ``zf`` (J, B, N), ``vf`` (J, N), predicted ``zp``,
    ``vp`` -> smoothed ``(zs, vs)``. ``A_j = a vf_j / vp_{j+1}`` (0 where ``vp_{j+1} = 0``)."""
    J = zf.shape[0]
    zs, vs = zf.clone(), vf.clone()
    for j in range(J - 2, -1, -1):
        den = vp[j + 1]
        A = torch.where(den > 0, a * vf[j] / torch.where(den > 0, den, torch.ones_like(den)),
                        torch.zeros_like(den))
        zs[j] = zf[j] + A * (zs[j + 1] - zp[j + 1])
        vs[j] = vf[j] + A * A * (vs[j + 1] - vp[j + 1])
    return zs, vs.clamp_min(0.0)
