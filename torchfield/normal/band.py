"""The sampled Gramian reduced to band form: the lam rules without its eigenvectors (SPEC §7).

Every rule of SPEC §7 needs, per topology and field, ``t(lam) = sum_i g_i / (g_i + lam)``,
``log det(I + G / lam)`` and the data sums ``S_j(lam) = b^T (G + lam I)^-j b`` (j = 1..4),
``b = b0 - G p``. With G's eigendecomposition they are sums over eigenpairs; but forming the
eigenvectors is two thirds of an eigendecomposition's time (the back-transformation and the
tridiagonal eigenvectors, both O(N^3)), and the rules never use them. Here, per block of a
matrix form (one N x N block for the modal form),

    G = Q H Q^T          H banded with half-bandwidth p, Q orthogonal (4/3 N^3 flops),
    g = eig(H)           G's eigenvalues (LAPACK ``dsbevd``, O(N^2 p), no vectors),
    w = Q^T b            the data in H's coordinates (the reflectors, O(N^2) per field),
    S_j(lam) = w^T (H + lam I)^-j w
                         two band Cholesky solves per lam (O(N p^2)):
                         x1 = (H + lam I)^-1 w, x2 = (H + lam I)^-1 x1,
                         S1 = w^T x1, S2 = x1^T x1, S3 = x1^T x2, S4 = x2^T x2.

The reduction: a block of ``bs < BAND_MIN_N`` rows goes to tridiagonal form (p = 1) by LAPACK's
``dsytrd``, whose matrix-vector half is bound by memory bandwidth. A larger one goes to band
form (p = :data:`BAND_WIDTH`) by panels: the Householder QR of the ``p`` columns below the
band, then the two-sided update ``A <- A - V W^T - W V^T`` of the trailing matrix, all matrix
products (torch, so on the block's device); ``scripts/bench_lam_rules.py`` times it.

Everything is exact to rounding, as the eigendecomposition route is: ``H`` is orthogonally
similar to G to ``O(eps ||G||)``, and the Cholesky solves of ``H + lam I`` are backward stable.
Where rounding leaves H with eigenvalues below 0 (at most ``O(eps ||G||)``), the solves use
``lam + delta``, ``delta`` twice that deficit (the eigendecomposition route clamps such
eigenvalues at 0: the two differ by ``delta / lam`` relative, the same order as either's own
rounding there).

The eigenvalues and the solves run in LAPACK on the CPU (scipy). The modal form's G (every
sample received) is built for the reduction directly, without the form's cached copy; other
forms' blocks are copied one at a time. The reflectors are used and dropped block by block.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import torch
from scipy.linalg import lapack

from ..memory import check_memory

__all__ = ["BAND_MIN_N", "BAND_WIDTH", "BandSpectrum"]

_F64 = torch.float64

#: Blocks with at least this many rows are reduced to band form by panels (matrix products);
#: smaller ones to tridiagonal form by LAPACK's ``dsytrd``.
BAND_MIN_N = 2048
#: The half-bandwidth of the panel reduction: wider panels make faster products but a band
#: whose eigenvalues (``dsbevd``, O(N^2 p)) and solves (O(N p^2)) cost more.
BAND_WIDTH = 32


def _tridiagonal(block: torch.Tensor, data: np.ndarray):
    """``dsytrd`` of one symmetric block (n, n): ``(ab, w)``, ``ab`` (2, n) the lower band of T,
    ``w = Q^T data`` (n, B)."""
    n = block.shape[0]
    a = np.array(block.to(_F64).cpu().numpy().T, order="F")  # dsytrd overwrites its copy
    w = np.array(data, dtype=np.float64)
    if n == 1:
        return a[0].reshape(1, 1).copy(), w
    lwork = int(lapack.dsytrd_lwork(n, lower=1)[0])
    c, d, e, tau, info = lapack.dsytrd(a, lower=1, lwork=max(lwork, 1), overwrite_a=1)
    if info != 0:  # pragma: no cover - LAPACK reports only illegal arguments here
        raise RuntimeError(f"dsytrd failed (info = {info})")
    # lower: Q = H(1) ... H(n-1), H(i) = I - tau_i v v^T with v = (0_i, 1, c[i+2:, i]);
    # Q^T w = H(n-1) ... H(1) w, one column of the reflectors at a time (read in place).
    for i in range(n - 1):
        t = tau[i]
        if t == 0.0:
            continue
        v = c[i + 2:, i]
        s = (w[i + 1] + v @ w[i + 2:]) * t
        w[i + 1] -= s
        w[i + 2:] -= np.outer(v, s)
    ab = np.zeros((2, n))
    ab[0], ab[1, :n - 1] = d, e
    return ab, w


def _banded(A: torch.Tensor, W: torch.Tensor, p: int):
    """Reduce the symmetric ``A`` (n, n; overwritten) to half-bandwidth ``p`` and ``W`` (n, B)
    to ``Q^T W`` in place; returns ``ab`` (p + 1, n), the lower band (``ab[d, i] = H[i + d, i]``).

    Panel j (columns j..j+p-1): the QR ``A[r:, j:j+p] = (I - V T V^T) R`` (r = j + p) puts R in
    the band; the trailing ``A22 = A[r:, r:]`` becomes ``Q^T A22 Q = A22 - V Y^T - Y V^T`` with
    ``X = A22 V T`` and ``Y = X - V (T^T V^T X) / 2``, one product with A22 and one rank-2p
    update per panel (``T`` from ``T^-1 = diag(1/tau) + striu(V^T V)``)."""
    n = A.shape[0]
    eye = torch.eye(p, dtype=A.dtype, device=A.device)
    for j in range(0, n - p - 1, p):
        r = j + p
        a, tau = torch.geqrf(A[r:, j:r])
        kk = tau.shape[0]
        ok = tau != 0  # tau = 0: no reflection (the column is already 0 below the band)
        V = torch.tril(a[:, :kk], -1)
        V.diagonal().fill_(1.0)
        V = V * ok
        Tinv = torch.triu(V.mT @ V, 1)
        Tinv.diagonal().copy_(torch.where(ok, 1.0 / torch.where(ok, tau, 1.0), 1.0))
        T = torch.linalg.solve_triangular(Tinv, eye[:kk, :kk], upper=True)
        A[r:, j:r] = 0.0
        A[r:r + kk, j:r] = torch.triu(a[:kk, :])
        A22 = A[r:, r:]
        Xt = (V @ T).mT @ A22  # X^T = (A22 V T)^T, A22 symmetric
        Yt = Xt - 0.5 * ((Xt @ V) @ T) @ V.mT
        A22.addmm_(torch.cat([V, Yt.mT], 1), torch.cat([Yt, V.mT], 0), alpha=-1.0)
        Wr = W[r:]
        Wr.sub_(V @ (T.mT @ (V.mT @ Wr)))
    ab = torch.zeros(p + 1, n, dtype=A.dtype, device=A.device)
    for d in range(p + 1):
        ab[d, :n - d] = torch.diagonal(A, -d)
    return ab.cpu().numpy()


def _reduce(block: torch.Tensor, data: np.ndarray, fresh: bool):
    """``(ab, w)`` of one block: tridiagonal below :data:`BAND_MIN_N` rows, banded above.
    ``fresh``: the block may be overwritten."""
    n = block.shape[0]
    if n < BAND_MIN_N or n <= 2 * BAND_WIDTH:
        return _tridiagonal(block, data)
    with torch.inference_mode(False), torch.no_grad():
        A = (block if fresh else block.clone()).to(_F64)
        W = torch.as_tensor(np.array(data, dtype=np.float64), device=A.device)
        ab = _banded(A, W, BAND_WIDTH)
        return ab, W.cpu().numpy()


class BandSpectrum:
    """G's eigenvalues and the data sums ``S_j(lam)`` from its reduction to band form.

    Parameters
    ----------
    ne : a matrix form of the observer's normal equations at lam = 0 (``has_matrix``: the
        modal, dense or rows form), float64.
    b : (G, B, N) float64, the data ``b0 - G p`` in robot coordinates.

    Attributes: ``G``, ``B``, ``n`` (N), ``blocks`` (the form's block count), ``width`` (the
    largest half-bandwidth used: 1 where every block went to tridiagonal form), ``g`` (G, N)
    the eigenvalues (float64, block by block, unsorted across blocks, on ``b``'s device).
    The reduction costs 4/3 bs^3 flops per block (no eigenvectors), then each lam costs
    O(N B p^2). Memory: one block at a time (the modal G's N x N for the modal form), and
    (G, N, B) for ``w``.
    """

    route = "band"

    def __init__(self, ne, b: torch.Tensor):
        if not getattr(ne, "has_matrix", False):
            raise ValueError(f"the band reduction needs G as a matrix, not the {ne.form!r} form")

        self.topologies, self.B, self.n = int(b.shape[0]), int(b.shape[1]), ne.n
        self.blocks, bs = ne.nb, ne.bs
        self.device = b.device
        check_memory(8 * (bs * bs + 2 * self.topologies * self.n * (self.B + 2 + BAND_WIDTH)),
                     f"the band reduction of G ({bs} x {bs} blocks, G = {self.topologies})",
                     hint="use route='lowrank'", device=ne.device)
        sb = ne.to_blocks(b.to(_F64)).cpu().numpy()  # (G, B, nb, bs)
        self._ab = [[None] * self.blocks for _ in range(self.topologies)]
        self._w = [[None] * self.blocks for _ in range(self.topologies)]
        P = ne.obs.propagator
        if ne.form == "modal" and ne.obs.sampling.mask is None:  # built for the reduction alone
            for gi in range(self.topologies):
                self._set(gi, 0, *_reduce(P._build_modal_gramian(ne.obs.M, gi), sb[gi, :, 0].T, True))
        else:
            with torch.inference_mode(False), torch.no_grad():
                for lo, hi in ne._chunks():
                    mats = ne.blocks(lo, hi)  # (G | 1, hi - lo, bs, bs), shared: not overwritten
                    for gi in range(self.topologies):
                        for j in range(hi - lo):
                            m = mats[gi if mats.shape[0] > 1 else 0, j]
                            self._set(gi, lo + j, *_reduce(m, sb[gi, :, lo + j].T, False))
                    del mats
        self.width = max(ab.shape[0] - 1 for row in self._ab for ab in row)
        g = np.empty((self.topologies, self.blocks, bs))
        delta = np.empty((self.topologies, self.blocks))
        for gi in range(self.topologies):
            for j in range(self.blocks):
                ab = self._ab[gi][j]
                if ab.shape[0] == 2:  # tridiagonal
                    vals, info = lapack.dsterf(ab[0].copy(), ab[1, :-1].copy())
                    if info != 0:  # pragma: no cover - dsterf converges for any tridiagonal
                        raise RuntimeError(f"dsterf did not converge (info = {info})")
                else:
                    vals = sla.eigvals_banded(ab, lower=True, check_finite=False)
                g[gi, j] = vals
                # The shift that keeps H + lam I positive definite for every lam > 0.
                delta[gi, j] = 2.0 * max(0.0, -float(vals.min()))
        self._delta = delta
        self.g = torch.from_numpy(g.reshape(self.topologies, self.n)).to(self.device)

    def _set(self, gi, j, ab, w):
        self._ab[gi][j], self._w[gi][j] = ab, w

    # ------------------------------------------------------------------ the sums
    def _solve_sums(self, gi: int, j: int, lam: float, w: np.ndarray, powers) -> dict:
        """``{p: (nrhs,)}`` of block j of topology gi at one lam, for the columns of ``w``."""
        ab = self._ab[gi][j].copy()
        ab[0] += lam + self._delta[gi, j]
        try:
            cb = sla.cholesky_banded(ab, lower=True, check_finite=False)
        except np.linalg.LinAlgError as e:
            raise RuntimeError(f"H + lam I is not positive definite at lam = {lam:.3g} ({e}); "
                               "lam is below G's rounding") from e
        solve = lambda v: sla.cho_solve_banded((cb, True), v, check_finite=False)
        x1 = solve(w)
        out = {1: (w * x1).sum(0), 2: (x1 * x1).sum(0)}
        if max(powers) > 2:
            x2 = solve(x1)
            out[3], out[4] = (x1 * x2).sum(0), (x2 * x2).sum(0)
        return out

    def grid_sums(self, lams: torch.Tensor, powers=(1, 2)) -> dict:
        """lams (n,) shared by every field -> ``{j: (G, B, n)}`` (float64, on the data's device)."""
        lv = lams.detach().to(_F64).cpu().numpy()
        out = {p: np.zeros((self.topologies, self.B, lv.size)) for p in powers}
        for gi in range(self.topologies):
            for j in range(self.blocks):
                w = self._w[gi][j]
                for i, lam in enumerate(lv):
                    s = self._solve_sums(gi, j, float(lam), w, powers)
                    for p in powers:
                        out[p][gi, :, i] += s[p]
        return {p: torch.from_numpy(v).to(self.device) for p, v in out.items()}

    def field_sums(self, lam: torch.Tensor, powers=(1, 2)) -> dict:
        """lam (G, B, J), one value per field and point -> ``{j: (G, B, J)}``."""
        lv = lam.detach().to(_F64).cpu().numpy()
        J = lv.shape[-1]
        out = {p: np.zeros((self.topologies, self.B, J)) for p in powers}
        for gi in range(self.topologies):
            for f in range(self.B):
                for i in range(J):
                    value = float(lv[gi if lv.shape[0] > 1 else 0, f if lv.shape[1] > 1 else 0, i])
                    for j in range(self.blocks):
                        s = self._solve_sums(gi, j, value, self._w[gi][j][:, f:f + 1], powers)
                        for p in powers:
                            out[p][gi, f, i] += s[p][0]
        return {p: torch.from_numpy(v).to(self.device) for p, v in out.items()}
