"""A rank-r approximation of the sampled Gramian with a rigorous error bound (SPEC §7, large N).

Where G cannot be held as a matrix, the lam rules and the posterior work with
``G_r = Q^T H Q``: block Lanczos with full reorthogonalisation on G (products from the
``kernel`` form for the spectral propagators, sweeps otherwise) gives the orthonormal rows
``Q`` (r x N) and ``H = Q G Q^T`` (r x r). Then

    ||G - G_r||_2 <= gap = deficit + leak + product_error,
    deficit = tr G - tr H          (= tr(P G P) >= ||P G P||_2, P = I - Q^T Q)
    leak    = ||P G Q^T||_2        (a Krylov space leaks through its last block only, and
                                    through the rows the basis cap cut from a block)

``tr G`` is exact for the G the products are of (closed form for the spectral propagators,
stepped unit vectors otherwise); ``product_error`` bounds how far that G is from the true one
(the kernel form's low-rank time kernel; ``2 tol T`` for the polynomial propagators).

so every quantity at ``lam`` is that of a Gramian within ``gap`` of G, and:

* spectral sums of functions with slope <= 1/lam (``t(lam)``, ``log det``) are low by at most
  ``deficit / lam`` (the Ritz values interlace G's eigenvalues);
* each diagonal entry of ``(G + lam I)^-1`` is within a factor ``s^2`` of that of
  ``(G_r + lam I)^-1``, ``s = (rho + (rho^2 + 4)^(1/2)) / 2``, ``rho = gap / lam``
  (from ``|d - d_r| <= ||A^-1 e_i|| ||E|| ||A_r^-1 e_i|| <= rho (d d_r)^(1/2)``), so a posterior
  std is within a relative ``s - 1 ~ rho / 2``.

The sampled Gramian's spectrum decays fast (SPEC §4), so ``gap`` falls quickly with r; the
rank a lam needs is the number of G's eigenvalues above about ``tol lam``.
"""

from __future__ import annotations

import math

import torch

__all__ = ["LowRankBasis", "LowRankGram", "std_factor"]

#: Memory the basis may take (the rows Q and the Ritz vectors), bytes.
BASIS_BYTES = 1 << 30
#: Vectors added per block Lanczos step.
BLOCK = 8

_F64 = torch.float64


def std_factor(gap: torch.Tensor, lam) -> torch.Tensor:
    """``s = (rho + (rho^2 + 4)^(1/2)) / 2`` with ``rho = gap / lam``: a std of the rank-r
    posterior is within a factor ``s`` (either way) of the exact one."""
    rho = gap / lam
    return 0.5 * (rho + torch.sqrt(rho * rho + 4.0))


class _LowRankSpectrum:
    """``f(G_r) v`` for ``G_r = V^T diag(theta) V`` (orthonormal rows V, (G, r, N)) and its zero
    complement: what the lam rules and the posterior need, shared by :class:`LowRankGram` and
    :class:`~torchfield.normal.svd.KernelSVDGram` (which define ``theta``, ``V``, ``gap``,
    ``grow``, ``rank``, ``G``, ``n``, ``device``)."""

    #: The route of :func:`torchfield.noise.choose_lam` that uses this Gramian.
    route = "lowrank"

    @property
    def maxed(self) -> bool:
        """Whether the Gramian can grow no further (its cap is reached)."""
        return self.rank >= self.cap

    @property
    def name(self) -> str:
        """What warnings call it."""
        return f"rank-{self.rank} Gramian"

    @property
    def limit(self) -> str:
        """What stops it growing, for warnings."""
        return f"basis cap {self.cap}"

    # ------------------------------------------------------------------ products
    def coordinates(self, b: torch.Tensor) -> torch.Tensor:
        """``[V b, ||b - V^T V b||]``: (G, B, r + 1) for b (G, B, N); the last entry lumps the
        complement, where G_r is 0 (see :meth:`eigenvalues`)."""
        c, perp = self._split(b.to(_F64))
        return torch.cat([c, perp.norm(dim=-1, keepdim=True)], -1)

    def eigenvalues(self, zeros: int = 1) -> torch.Tensor:
        """``[theta, 0 x zeros]``: (G, r + zeros), the Ritz values and the complement's
        eigenvalue, once for :meth:`coordinates` or N times for :class:`LowRankBasis`."""
        th = self.theta
        return torch.cat([th, th.new_zeros(self.topologies, zeros)], -1)

    def _split(self, v):
        """``(V v, v - V^T V v)``, the complement orthogonalised twice (CGS2)."""
        V = self.V
        c = torch.matmul(v, V.mT)
        perp = v - torch.matmul(c, V)
        c2 = torch.matmul(perp, V.mT)
        return c + c2, perp - torch.matmul(c2, V)

    def apply_inverse(self, v: torch.Tensor, lam: torch.Tensor, power: float = 1.0) -> torch.Tensor:
        """``(G_r + lam I)^-power v`` for v (G, B, N) and lam (G, B) (or broadcastable)."""
        lam = torch.as_tensor(lam, dtype=_F64, device=self.device)
        lam = lam.expand(v.shape[:2])[..., None]
        c, perp = self._split(v.to(_F64))
        return torch.matmul(c / (self.theta[:, None, :] + lam) ** power, self.V) + perp / lam ** power

    def inverse_diagonal(self, lam: torch.Tensor) -> torch.Tensor:
        """``diag((G_r + lam I)^-1)`` for lam (G, U) distinct values: (G, U, N)."""
        lam = torch.as_tensor(lam, dtype=_F64, device=self.device).reshape(self.topologies, -1)
        V = self.V
        q = V * V  # (G, r, N)
        rest = (1.0 - q.sum(1)).clamp_min(0.0)  # the complement's share of each robot
        inv = 1.0 / (self.theta[:, None, :] + lam[..., None])  # (G, U, r)
        return torch.matmul(inv, q) + rest[:, None, :] / lam[..., None]

    def dense_inverse(self, lam: float) -> torch.Tensor:
        """``(G_r + lam I)^-1`` as (G, N, N) (small N only)."""
        eye = torch.eye(self.n, dtype=_F64, device=self.device).expand(self.topologies, -1, -1)
        return self.apply_inverse(eye, torch.full((self.topologies, self.n), float(lam), dtype=_F64,
                                                  device=self.device))


class LowRankGram(_LowRankSpectrum):
    """``G_r = V^T diag(theta) V`` for an observer's G (every topology), grown on demand.

    Parameters
    ----------
    ne : a matrix-free form of G at lam = 0 (``obs.normal_equations(0, "kernel" | "sweep")``),
        float64.
    block : vectors per Lanczos step; max_rank : cap on r (default: :data:`BASIS_BYTES` of
        basis, at most N); generator : for the random start block (default: seeded, so the
        result is deterministic).

    Attributes (after :meth:`grow`): ``rank`` r; ``theta`` (G, r) Ritz values ascending,
    clamped at 0; ``V`` (G, r, N) orthonormal Ritz vectors; ``trace``, ``deficit``, ``leak``,
    ``gap`` (G,) float64 (seconds); ``products`` the number of G products spent.
    """

    def __init__(self, ne, block: int = BLOCK, max_rank: int | None = None,
                 generator: torch.Generator | None = None):
        if ne.dtype != _F64:
            raise ValueError("the low-rank Gramian is built in float64 (use obs.astype(torch.float64))")
        self.ne, self.n, self.topologies = ne, ne.n, ne.topologies
        self.device = ne.device
        cap = BASIS_BYTES // (2 * 8 * self.topologies * self.n)
        self.cap = int(min(self.n, cap if max_rank is None else max_rank))
        if self.cap < 1:
            raise ValueError(f"max_rank must be >= 1, got {max_rank}" if max_rank is not None else
                             f"no basis vector fits in BASIS_BYTES = {BASIS_BYTES} for G = {self.topologies} "
                             f"topologies of N = {self.n} robots")
        self.block = int(max(1, min(block, self.cap)))
        self.trace = ne.trace().to(_F64)
        self._Q = torch.empty(self.topologies, self.cap, self.n, dtype=_F64, device=self.device)
        self._H = torch.zeros(self.topologies, self.cap, self.cap, dtype=_F64, device=self.device)
        self._stored = 0  # rows of Q held (the last block's products may be pending)
        self.rank = 0  # rows whose products are in H
        self.leak = torch.full((self.topologies,), math.inf, dtype=_F64, device=self.device)
        self._dropped = torch.zeros(self.topologies, dtype=_F64, device=self.device)
        self.products = 0
        gen = generator or torch.Generator(device="cpu").manual_seed(0)
        start = torch.randn(self.topologies, self.block, self.n, generator=gen, dtype=_F64).to(self.device)
        self._store(self._orth(start))
        self._ritz = None

    # ------------------------------------------------------------------ building
    def _orth(self, Z):
        """Rows of Z (G, b, N) made orthonormal and orthogonal to the stored rows (twice: CGS2)."""
        Q = self._Q[:, :self._stored]
        for _ in range(2):
            if self._stored:
                Z = Z - torch.matmul(torch.matmul(Z, Q.mT), Q)
            q, _ = torch.linalg.qr(Z.mT)
            Z = q.mT
        return Z

    def _store(self, X):
        b = min(X.shape[1], self.cap - self._stored)
        self._Q[:, self._stored:self._stored + b] = X[:, :b]
        self._stored += b

    def _step(self):
        r0, r1 = self.rank, self._stored
        X = self._Q[:, r0:r1]
        with torch.no_grad():
            Y = self.ne.gram(X.to(self.ne.dtype)).to(_F64)
        self.products += r1 - r0
        Q = self._Q[:, :r1]
        C = torch.matmul(Q, Y.mT)  # (G, r1, b)
        Z = Y - torch.matmul(C.mT, Q)
        C2 = torch.matmul(Q, Z.mT)  # second pass: full reorthogonalisation
        Z = Z - torch.matmul(C2.mT, Q)
        C = C + C2
        H = self._H
        H[:, :r1, r0:r1] = C
        H[:, r0:r1, :r1] = C.mT
        # The residual block: what G X has outside the basis (its norm is the leak), plus what
        # the previous block left outside when the cap cut its successor short.
        q, R = torch.linalg.qr(Z.mT)
        self.leak = torch.linalg.matrix_norm(R, 2) + self._dropped
        self.rank = r1
        if r1 < self.cap:
            nxt = self._orth(q.mT)
            b = min(nxt.shape[1], self.cap - r1)
            coupling = torch.matmul(nxt[:, :b], Z.mT)  # (G, b, b): the Lanczos coupling
            H[:, r1:r1 + b, r0:r1] = coupling
            H[:, r0:r1, r1:r1 + b] = coupling.mT
            if b < nxt.shape[1]:  # rows not kept: this block's residual along them leaks
                self._dropped = torch.linalg.matrix_norm(torch.matmul(nxt[:, b:], Z.mT), 2)
            self._store(nxt)
        self._ritz = None

    def grow(self, target_gap=None, rank: int | None = None) -> LowRankGram:
        """Add blocks until ``gap <= target_gap`` (per topology; a number or (G,)) and/or
        ``rank >= rank``, or the cap is reached. Returns self."""
        want = None if target_gap is None else torch.as_tensor(target_gap, dtype=_F64,
                                                              device=self.device)
        while self.rank < self.cap:
            # The bound without the Ritz values' rounding (that needs eigh of H: once, at the end).
            if self.rank and (rank is None or self.rank >= rank) and (
                    want is None or bool((self._basis_gap() <= want).all())):
                break
            self._step()
        return self

    # ------------------------------------------------------------------ the bound
    @property
    def deficit(self) -> torch.Tensor:
        """``tr G - tr H`` plus its rounding: bounds ``||P G P||_2`` (G,)."""
        r = self.rank
        tH = torch.diagonal(self._H[:, :r, :r], dim1=-2, dim2=-1).sum(-1)
        eps = torch.finfo(_F64).eps
        slack = 64 * math.sqrt(self.n + r) * eps * self.trace
        return (self.trace - tH).clamp_min(0.0) + slack

    @property
    def gap(self) -> torch.Tensor:
        """A bound on ``||G - G_r||_2`` per topology (G,), seconds (inf before the first step)."""
        if not self.rank:
            return torch.full((self.topologies,), math.inf, dtype=_F64, device=self.device)
        neg = (-self._spectrum()[0].amin(-1)).clamp_min(0.0)  # Ritz values clamped at 0
        return self._basis_gap() + neg

    def _basis_gap(self) -> torch.Tensor:
        return self.deficit + self.leak + self.product_error

    @property
    def product_error(self) -> float:
        """How far the products' G may be from the true G (seconds): the kernel form's stated
        error, and for propagators exact only to ``e_P = propagator.product_error(T)`` (rk4,
        chebyshev's ``tol``; a spectrum computed to ``eps ||L||``) ``2 e_P T`` (``tr G`` and H
        are both of *their* G)."""
        P = self.ne.obs.propagator
        poly = 2 * P.product_error(self.ne.obs.T) * self.ne.obs.T
        return self.ne.product_error + poly

    # ------------------------------------------------------------------ Ritz pairs
    def _spectrum(self):
        if self._ritz is None:
            r = self.rank
            H = self._H[:, :r, :r]
            theta, S = torch.linalg.eigh(0.5 * (H + H.mT))
            self._ritz = (theta, S)
        return self._ritz

    @property
    def theta(self) -> torch.Tensor:
        return self._spectrum()[0].clamp_min(0.0)

    @property
    def V(self) -> torch.Tensor:
        if not hasattr(self, "_V") or self._V[0] != self.rank:
            S = self._spectrum()[1]
            self._V = (self.rank, torch.matmul(S.mT, self._Q[:, :self.rank]))
        return self._V[1]

    def __repr__(self):
        gap = self.gap if self.rank else torch.tensor([math.inf])
        return (f"LowRankGram(N={self.n}, G={self.topologies}, rank={self.rank}, gap<={float(gap.max()):.2e}, "
                f"products={self.products})")


class LowRankBasis:
    """The rank-r Gramian seen through the spectral interface of the matrix forms.

    ``project(v) = [V v, P v]`` (r + N coordinates, P = I - V^T V) and ``unproject(c) =
    V^T c[:r] + P c[r:]`` (its adjoint), with eigenvalues ``[theta, 0, ..., 0]``: an elementwise
    function ``f`` of the eigenvalues between them gives ``f(G_r) v`` exactly, so the lam
    rules, the posterior's variances, draws and covariance run unchanged on ``G_r``.
    ``lam`` is the shift of :meth:`inverse_diagonal`; products (``gram``, ``rhs``) are those of
    the matrix-free form ``ne`` (G itself, not G_r).
    """

    form = "lowrank"
    has_matrix = False

    def __init__(self, lr: LowRankGram, lam: float = 0.0):
        self.lr, self.ne, self.lam = lr, lr.ne, float(lam)
        self.n, self.topologies, self.dtype, self.device = lr.n, lr.topologies, _F64, lr.device

    def shift(self, lam: float) -> LowRankBasis:
        return LowRankBasis(self.lr, lam)

    def eigh(self):
        return self.lr.eigenvalues(self.n), None

    def project(self, v):
        c, perp = self.lr._split(v.to(_F64))
        return torch.cat([c, perp], -1)

    def unproject(self, c):
        r = self.lr.rank
        V = self.lr.V
        rest = c[..., r:].to(_F64)
        rest = rest - torch.matmul(torch.matmul(rest, V.mT), V)
        return torch.matmul(c[..., :r].to(_F64), V) + rest

    def inverse_diagonal(self):
        return self.lr.inverse_diagonal(torch.full((self.topologies, 1), self.lam, dtype=_F64,
                                                   device=self.device))[:, 0]

    def gram(self, v):
        return self.ne.gram(v)

    def rhs(self, y3, prior3=None):
        return self.ne.rhs(y3, prior3)
