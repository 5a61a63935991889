"""The interface every form of the normal equations ``(G + lam I) x = b`` offers (SPEC §3, §7).

``G = sum_m w_m exp(-L t_m) C^T C exp(-L t_m)`` is the sampled Gramian of an
:class:`~torchfield.observer.Observer`; every solver, error bound, lambda rule, posterior
and placement criterion needs its products, its spectrum or its diagonal. One object per
*form* of G (how its products are formed), one interface:

=====================  ===========================================================
``gram(v)``            ``G v``                         every form
``matvec(v)``          ``(G + lam I) v``               every form
``rhs(y, prior)``      ``sum_m w_m exp(-L t_m) C^T y_m + lam prior``
``shift(lam)``         the same G at another lam, sharing every cached factor
``with_prior(P)``      the same G with the prior precision ``Lam`` (:mod:`~torchfield.normal.prior`)
``norm_bound()``       an upper bound on ``||G||_2`` (seconds)
``lower_bound()``      a lower bound on ``lambda_min(G + lam I)`` (rigorous)
``eigh()``             eigenvalues ``g`` (ascending) and eigenvectors, in the form's coordinates
``project(v)``         ``U^T v``: coordinates in G's eigenbasis; ``unproject`` the inverse
``solve(b)``           ``(G + lam I)^-1 b`` (Cholesky, cached per lam)
``diagonal()``         ``diag(G)``; ``inverse_diagonal()``: ``diag((G + lam I)^-1)``
``logdet()``           ``log det(G + lam I)``
=====================  ===========================================================

Vectors use the observer's internal layout (G, B, N): topology, field, robot. Forms that
cannot offer a spectral method (the matrix-free sweeps) raise ``NotImplementedError``
naming the form that can.

With a prior precision ``Lam = sigma^2 h C^-1`` (``ne.prior``, a
:class:`~torchfield.normal.prior.PriorPrecision`; SPEC §8, "Smooth priors") the regulariser is
``lam I + Lam``: ``matvec``, ``rhs``, ``lower_bound``, ``solve``, ``inverse_diagonal`` and
``logdet`` are those of ``G + lam I + Lam``; ``gram``, ``norm_bound``, ``eigh``, ``project``
and ``diagonal`` stay those of G.
"""

from __future__ import annotations

import copy

import torch

from ..errors import DivergenceError
from ..validate import check_lam

__all__ = ["DivergenceError", "NormalEquations", "check_lam"]


class NormalEquations:
    """``G + lam I`` of one observer (all its topologies), in one form.

    Build it with :func:`torchfield.normal.normal_equations` (or ``obs.normal_equations``);
    the subclasses are the forms. ``lam`` is a float shared by every topology and field.
    """

    form = "base"
    #: The prior precision ``Lam`` added to ``lam I`` (a PriorPrecision), or None.
    prior = None
    #: The form holds G as a matrix (so ``solve``/``eigh``/``diagonal`` are available).
    has_matrix = False
    #: A bound on ``||G_form - G||_2`` (seconds) beyond rounding: nonzero where the products
    #: are those of an approximation of G (the ``kernel`` form's low-rank time kernel).
    product_error = 0.0

    def __init__(self, obs, lam: float = 0.0):
        self.obs = obs
        self.lam = check_lam(lam)
        self.n, self.topologies = obs.n, obs.topologies
        self.dtype, self.device = obs.dtype, obs.device
        self._cache: dict = {}  # factors shared by every shift(); keys name lam where they depend on it

    # --------------------------------------------------------------- products
    def gram(self, v: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        """``G v`` for v (G, B, N)."""
        raise NotImplementedError

    def matvec(self, v: torch.Tensor) -> torch.Tensor:
        """``(G + lam I) v`` for v (G, B, N) (``+ Lam v`` with a prior precision)."""
        Gv = self.gram(v)
        if self.prior is not None:
            Gv = Gv + self.prior.apply(v)
        return Gv + self.lam * v if self.lam else Gv

    def rhs(self, y3: torch.Tensor, prior3: torch.Tensor | None = None) -> torch.Tensor:
        """``b = sum_m w_m exp(-L t_m) C^T y_m + lam prior`` for y (G, B, M+1, k): (G, B, N)
        (``+ Lam prior`` with a prior precision)."""
        b = self.obs.data_rhs(y3)
        if self.lam and prior3 is not None:
            b = b + self.lam * prior3
        if self.prior is not None and prior3 is not None:
            b = b + self.prior.apply(prior3)
        return b

    @property
    def _chol_key(self):
        """The cache key of the factorisation of ``G + lam I (+ Lam)``."""
        return ("chol", self.lam) if self.prior is None else ("chol", self.lam, self.prior)

    def factor_cached(self) -> bool:
        """Whether a factorisation at this lam is kept, so that another solve is O(N^2)."""
        return self._chol_key in self._cache

    def shift(self, lam: float) -> NormalEquations:
        """The same G at another ``lam``; cached factorisations are shared, not recomputed."""
        new = copy.copy(self)
        new.lam = check_lam(lam)
        return new

    def with_prior(self, prior) -> NormalEquations:
        """The same G and lam with the prior precision ``prior`` (a
        :class:`~torchfield.normal.prior.PriorPrecision` of N robots, or None) added to
        ``lam I``; cached factors of G are shared."""
        if prior is not None and prior.n != self.n:
            raise ValueError(f"the prior precision is of {prior.n} robots, the observer has {self.n}")
        new = copy.copy(self)
        new.prior = prior
        return new

    # ------------------------------------------------------------- spectrum
    def norm_bound(self) -> torch.Tensor:
        """Upper bound on ``||G||_2`` per topology (G,): ``sum_m w_m`` (``||C exp(-L t)|| <= 1``),
        or the largest eigenvalue when the spectrum has been computed."""
        # With lost samples G may be formed as G_full less the lost terms, whose rounding is
        # relative to ||G_full|| <= sum_m w_m: keep that bound (SPEC §9).
        if "eigh" in self._cache and self.obs.sampling.mask is None:
            g = self._cache["eigh"][0]
            return g.amax(-1).clamp_min(0.0) * (1 + 8 * self.n * torch.finfo(self.dtype).eps)
        return torch.full((self.topologies,), float(self.obs.weights.sum()), dtype=self.dtype,
                          device=self.device)

    def lower_bound(self) -> torch.Tensor:
        """A rigorous lower bound on ``lambda_min(G + lam I)`` per topology (G,).

        ``lam`` (G is positive semidefinite), plus ``lambda_min(Lam)``'s bound with a prior
        precision (Weyl), raised by G's smallest eigenvalue less its rounding error when the
        spectrum is known."""
        reg = self.lam + (self.prior.min if self.prior is not None else 0.0)
        lo = torch.full((self.topologies,), reg, dtype=torch.float64, device=self.device)
        # With lost samples G may be formed as G_full less the lost terms, whose rounding is
        # relative to ||G_full|| <= sum_m w_m: keep that bound (SPEC §9).
        if "eigh" in self._cache and self.obs.sampling.mask is None:
            g = self._cache["eigh"][0].double().reshape(self.topologies, -1)
            slack = 8 * self.n * torch.finfo(self.dtype).eps * g.abs().amax(-1)
            lo = lo + (g.amin(-1) - slack).clamp_min(0.0)
        return lo

    def _no(self, what: str):
        raise NotImplementedError(
            f"the {self.form!r} form of G has no {what}: it is matrix-free. Use a form that "
            "holds G (form='modal' for spectral propagators, 'dense' for moderate N)")

    def eigh(self):
        """``(g, U)``: eigenvalues (G, N) and eigenvectors in the form's own coordinates and order
        (block by block for block-diagonal forms; :meth:`eigvalsh` sorts)."""
        self._no("eigendecomposition")

    def eigvalsh(self) -> torch.Tensor:
        """Eigenvalues of G, (G, N) ascending."""
        return self.eigh()[0].reshape(self.topologies, self.n).sort(-1).values

    def project(self, v: torch.Tensor) -> torch.Tensor:
        """``U^T v``: v (G, B, N) in G's eigenbasis (orthonormal)."""
        self._no("eigenbasis")

    def unproject(self, c: torch.Tensor) -> torch.Tensor:
        """``U c``: the inverse of :meth:`project`."""
        self._no("eigenbasis")

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        """``(G + lam I)^-1 b`` for b (G, B, N)."""
        self._no("factorisation")

    def diagonal(self) -> torch.Tensor:
        """``diag(G)``, (G, N)."""
        self._no("diagonal")

    def inverse_diagonal(self) -> torch.Tensor:
        """``diag((G + lam I)^-1)``, (G, N): the posterior variances up to ``sigma^2 h`` (SPEC §7)."""
        self._no("inverse diagonal")

    def logdet(self) -> torch.Tensor:
        """``log det(G + lam I)`` per topology (G,)."""
        if self.prior is not None:
            self._no("log-determinant with a prior precision")
        g = self.eigvalsh().double()
        return torch.log(g.clamp_min(0.0) + self.lam).sum(-1)

    def trace(self) -> torch.Tensor:
        """``tr G`` per topology (G,)."""
        return self.diagonal().sum(-1)

    def __repr__(self):
        prior = "" if self.prior is None else f", prior={self.prior}"
        return f"{type(self).__name__}(form={self.form}, G={self.topologies}, N={self.n}, lam={self.lam:g}{prior})"
