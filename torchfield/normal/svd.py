"""The sampled Gramian of a spectral propagator from one thin factorisation (SPEC §4, §7).

With ``L = V diag(mu) V^T`` and the time kernel in low rank, ``K ~ A A^T``
(:func:`~torchfield.timekernel.time_factor`, columns ``a_1 .. a_r`` ordered by weight), the
kernel form's Gramian in modal coordinates is

    G_hat = (V_S^T V_S) o (A A^T) = sum_j diag(a_j) V_S^T V_S diag(a_j) = B^T B,
    B = [V_S diag(a_1); ...; V_S diag(a_r)]        (r k x N),

so for ``r k < N`` its ``N - r k`` remaining eigenvalues are exactly 0 and the others follow
from a thin factorisation of ``B``: the Householder QR ``B_J^T = Y R`` (first ``J`` time
terms) and ``eigh(R R^T) = U diag(theta) U^T`` give ``G_J = (Y U) diag(theta) (Y U)^T`` with
``Y U`` orthonormal to rounding (no squared condition number, unlike ``eigh(B B^T)``). The
data's coordinates ``U^T Y^T b`` and the norm of its component outside ``range(Y)`` (where
``G_J`` is 0) come from the Householder reflectors in O(N J k) per field.

The bound. ``G - G_J = (V_S^T V_S) o (K - A A^T) + (V_S^T V_S) o (A_{>J} A_{>J}^T)``: the first
term is the kernel form's ``product_error`` (Schur: ``(V_S^T V_S)_nn <= 1``), the second is
positive semidefinite with trace ``tail_J = sum_n ||V_S e_n||^2 sum_{j > J} a_j(mu_n)^2`` and
2-norm at most ``max_n sum_{j > J} a_j(mu_n)^2`` (Schur again, with ``||V_S^T V_S||_2 = 1``),
so with ``norm_tail_J`` the smaller of the two

    ||G - G_J||_2 <= gap = norm_tail_J + product_error (+ the propagator's own error and rounding).

The eigenvalues of ``G_J`` differ from G's by at most ``tail_J + N product_error`` in sum
(Lidskii), so ``t(lam)`` and ``log det`` are within that over lam. The number of time terms
``J`` is the smallest whose gap meets a target (:meth:`KernelSVDGram.grow`); at ``J = r`` the
gap is the kernel form's own error (~1e-10 s at T = 50 s), so every lam above ~1e-8 is
resolved to 1 %.

:class:`KernelSVDGram` offers the interface of :class:`~torchfield.normal.lowrank.LowRankGram`
(``theta``, ``V``, ``gap``, ``coordinates``, ``apply_inverse``, ``inverse_diagonal``,
``grow``), so the lam rules and the posterior of the low-rank route run on it unchanged.
"""

from __future__ import annotations

import math

import torch

from ..memory import check_memory
from ..propagators import LatticePropagator, lattice_transform
from .lowrank import _LowRankSpectrum

__all__ = ["KernelSVDGram"]

_F64 = torch.float64


def _fast_decode(P):
    """The propagator's ``decode`` (modal -> robot coordinates) for many vectors: for a 2-D
    lattice as two small dense products (the 1-D inverse transforms as matrices), which for
    ~10^3 vectors is several times faster than the FFT-based transforms; else ``P.decode``."""
    shape = getattr(P, "shape", None)
    if not isinstance(P, LatticePropagator) or len(shape) != 2:
        return P.decode
    l1, l2 = shape
    eye = lambda n: torch.eye(n, dtype=_F64, device=P.device)
    M1 = lattice_transform(eye(l1), P.kind, (l1,), inverse=True)  # x @ M1: along a row
    M2 = lattice_transform(eye(l2), P.kind, (l2,), inverse=True)

    def decode(s):
        y = torch.matmul(s.reshape(*s.shape[:-1], l2, l1), M1)
        return torch.matmul(y.mT, M2).mT.reshape(s.shape)

    return decode


class KernelSVDGram(_LowRankSpectrum):
    """``G_J = B_J^T B_J`` of a float64 observer with a spectral propagator, factorised once per J.

    Parameters
    ----------
    ne : the observer's kernel form (``obs.normal_equations(0.0, "kernel")``): its time factor
        ``A`` and ``product_error`` are used, its products serve the posterior's CG.
    time_rank : the number of time terms J to factor at once (default: none until
        :meth:`grow` says how many).

    Attributes: ``J`` (time terms used), ``r`` (all of them), ``rank`` (``min(J k, N)``, the
    eigenpairs held), ``theta`` (G, rank) ascending, ``tail`` (G, r + 1): ``tail_J`` (the trace
    of the left-out terms) for every J, ``norm_tail`` (G, r + 1) a bound on their 2-norm,
    ``gap`` (G,) the bound on ``||G - G_J||_2`` (seconds), ``deficit`` (G,) on its trace,
    ``products`` (0: no G products).
    """

    route = "kernel-svd"

    def __init__(self, ne, time_rank: int | None = None):
        obs = ne.obs
        if ne.dtype != _F64:
            raise ValueError("the kernel-SVD Gramian is built in float64 (use obs.astype(torch.float64))")
        if getattr(ne, "form", None) != "kernel":
            raise ValueError(f"the kernel-SVD Gramian needs the kernel form, got {ne.form!r}")
        self.ne, self.obs, self.P = ne, obs, obs.propagator
        self.n, self.topologies, self.k = ne.n, ne.topologies, obs.k
        self.device = ne.device
        self.products = 0
        self._a = ne._a[:, 0].to(_F64)  # (G|1, r, N): a_j(mu_n), one row per time term
        self.r = int(self._a.shape[1])
        Vs = self.P.accessible_modes().to(_F64)  # (G, k, N): C V, modal coordinates
        self._Vs = Vs
        Pnn = (Vs * Vs).sum(1)  # (G, N): ||V_S e_n||^2 <= 1
        mass = torch.matmul(self._a * self._a, Pnn[..., None])[..., 0]  # (G, r): trace of term j
        mass = mass.expand(self.topologies, -1)
        # tail[:, J] = sum_{j >= J} mass_j (0-based: the terms a J-term factor leaves out)
        suffix = lambda t: torch.flip(torch.cumsum(torch.flip(t, [-1]), -1), [-1])
        tail = suffix(mass)
        self.tail = torch.cat([tail, tail.new_zeros(self.topologies, 1)], -1)  # (G, r + 1)
        self.trace = tail[:, 0].clone()  # tr G_hat (all r terms)
        # The 2-norm of the left-out part P o (A_>J A_>J^T), P = V_S^T V_S: by Schur's bound
        # with the roles swapped, at most ||P||_2 max_n sum_{j>=J} a_j(mu_n)^2, and ||P||_2 =
        # ||V_S V_S^T||_2 = 1 (orthonormal rows of V; 1e-8 allowed for their rounding). Often
        # far below the trace (k/N of it for well-spread modes).
        peak = suffix((self._a * self._a).mT).amax(-2).expand(self.topologies, -1) * (1 + 1e-8)  # (G, r)
        self.norm_tail = torch.minimum(self.tail, torch.cat([peak, peak.new_zeros(self.topologies, 1)], -1))
        eps = torch.finfo(_F64).eps
        poly = 2 * self.P.product_error(obs.T) * obs.T  # the propagator's own spectrum error
        # Rounding of the QR and of eigh(R R^T): the same model as the low-rank deficit's.
        self._const = float(ne.product_error) + poly
        self._slack = 64 * math.sqrt(self.n + min(self.r * self.k, self.n)) * eps * self.trace
        self.J = self.rank = 0
        self._V = None
        self._decode = _fast_decode(self.P)
        if time_rank is not None:
            self._factor(int(time_rank))

    # ------------------------------------------------------------------ building
    def gap_at(self, J: int) -> torch.Tensor:
        """The bound on ``||G - G_J||_2`` (G,) with J time terms, seconds (J = 0: G_0 = 0)."""
        return self.norm_tail[:, J] + self._const + self._slack

    @property
    def gap(self) -> torch.Tensor:
        return self.gap_at(self.J)

    @property
    def product_error(self) -> float:
        """The part of the gap no time term removes (seconds): the kernel form's
        ``product_error`` (its low-rank time kernel and the rounding of ``A A^T``) plus the
        propagator's ``2 e_P T`` (a spectrum computed to ``eps ||L||``; 0 for the lattices)."""
        return self._const

    @property
    def deficit(self) -> torch.Tensor:
        """``tr G_hat - tr G_J`` (G,): the trace the left-out time terms hold."""
        return self.tail[:, self.J] + self._slack

    @property
    def cap(self) -> int:
        return min(self.r * self.k, self.n)

    @property
    def maxed(self) -> bool:
        """No more time terms to add."""
        return self.J >= self.r

    @property
    def name(self) -> str:
        return f"kernel-SVD Gramian ({self.J} of {self.r} time terms, rank {self.rank})"

    @property
    def limit(self) -> str:
        return f"all {self.r} time terms"

    def _factor(self, J: int):
        J = int(min(max(J, 1), self.r))
        if J == self.J:
            return

        G, N, Jk = self.topologies, self.n, J * self.k
        n = min(Jk, N)
        check_memory(8 * G * (2 * N * Jk + 2 * n * n), f"the kernel-SVD factorisation of G "
                     f"(B: {Jk} x {N} per topology, G = {G})",
                     hint="use route='lowrank' or fewer sensors", device=self.device)
        with torch.inference_mode(False), torch.no_grad():
            a = self._a[:, :J, None, :].expand(G, J, 1, N)
            Bt = (a * self._Vs[:, None]).reshape(G, Jk, N).mT  # (G, N, J k): B_J^T
            qr, tau = torch.geqrf(Bt)
            del Bt
            R = torch.triu(qr[:, :n, :])  # (G, n, J k)
            C = torch.matmul(R, R.mT)
            theta, U = torch.linalg.eigh(0.5 * (C + C.mT))
        self.J, self.rank = J, n
        self._qr, self._tau, self._theta, self._U = qr, tau, theta, U
        self._V = None

    def grow(self, target_gap=None, rank: int | None = None) -> KernelSVDGram:
        """The fewest time terms with ``gap <= target_gap`` (per topology; a number or (G,))
        and ``rank >= rank``, never fewer than now; all of them where none suffices."""
        J = self.J
        if target_gap is not None:
            want = torch.as_tensor(target_gap, dtype=_F64, device=self.device).expand(self.topologies)
            ok = torch.stack([(self.gap_at(j) <= want).all() for j in range(self.r + 1)])
            hits = ok.nonzero()
            J = max(J, int(hits[0]) if hits.numel() else self.r)
        if rank is not None:
            J = max(J, -(-int(rank) // self.k))
        self._factor(J)
        return self

    # ------------------------------------------------------------------ the spectrum
    @property
    def theta(self) -> torch.Tensor:
        return self._theta.clamp_min(0.0)

    @property
    def V(self) -> torch.Tensor:
        """The eigenvectors of G_J in robot coordinates, rows (G, rank, N), orthonormal
        (formed on first use: the posterior needs them, the lam rules do not)."""
        if self._V is None:
            n = self.rank
            with torch.inference_mode(False), torch.no_grad():
                Y = torch.linalg.householder_product(self._qr[..., :n], self._tau[..., :n])
                W = torch.matmul(self._U.mT, Y.mT)  # (G, n, N): (Y U)^T, modal coordinates
                del Y
                self._V = self._decode(W).to(_F64)
        return self._V

    def coordinates(self, b: torch.Tensor) -> torch.Tensor:
        """``[U^T Y^T b, ||b - Y Y^T b||]`` (G, B, rank + 1) for b (G, B, N) in robot
        coordinates, from the Householder reflectors (no eigenvectors formed)."""
        with torch.no_grad():
            s = self.P.encode(b.to(_F64)).mT  # (G, N, B), modal
            z = torch.ormqr(self._qr, self._tau, s.contiguous(), transpose=True)  # Q^T s
            n = self.rank
            c = torch.matmul(self._U.mT, z[:, :n])  # (G, n, B)
            perp = z[:, n:].norm(dim=1)  # (G, B)
        return torch.cat([c.mT, perp[..., None]], -1)

    def __repr__(self):
        return (f"KernelSVDGram(N={self.n}, G={self.topologies}, k={self.k}, time terms {self.J}/{self.r}, "
                f"rank={self.rank}, gap<={float(self.gap.max()):.2e})")
