"""The polynomial propagators ``rk4`` and ``chebyshev`` (SPEC §2): ``exp(-L h)`` by sparse
products with the Laplacian, to a stated tolerance over [0, T], for any N and any graph;
their sub-steps or degree, and the floor estimates of a sweep's seconds that
:func:`~torchfield.propagators.registry.check_work` refuses slow work by.
"""

from __future__ import annotations

import math

import torch

from ..networks import to_csr
from ..threads import is_small, single_threaded
from .base import RK4_WARN_WORK, Propagator

__all__ = ["ChebyshevPropagator", "RK4Propagator", "chebyshev_coefficients", "rk4_substeps"]

#: The least one small torch operation costs on a CPU (dispatch and a pass over a short
#: vector), seconds: a floor, so that the estimates of :func:`check_work` err on the fast side.
#: Measured per operation of an rk4 stage (a sparse product, a scaling, a subtraction) on 25
#: robots: about 15 us on one thread of a 2-core machine busy with other processes.
OP_SECONDS = 3e-6

#: The least one multiply-add of a sparse product costs (seconds), also a floor.
MULADD_SECONDS = 1e-9


def rk4_substeps(lam_max: float, h: float, M: int, tol: float, max_substeps: int = 100_000) -> int:
    """Fewest RK4 sub-steps per sample interval ``h`` keeping the propagated error below ``tol``.

    For symmetric ``L`` the error of ``m`` samples on an eigenmode ``lambda`` is
    ``|R(-lambda h / s)^(s m) - exp(-lambda h m)|`` with ``R`` the RK4 stability polynomial;
    its maximum over ``lambda in [0, lam_max]`` and ``m = 1..M`` bounds the 2-norm error
    relative to ``||x0||``. ``lambda`` is sampled finely (the error is smooth in it); ``m`` is
    scanned in chunks, so memory stays O(2049 * chunk) whatever M is.
    """
    lam = torch.linspace(0.0, float(lam_max), 2049, dtype=torch.float64)
    s = max(1, math.ceil(lam_max * h / 2.5))  # stability: |lambda dt| < 2.78 for RK4
    M = max(M, 1)
    while s <= max_substeps:
        z = -lam * h / s
        R = 1 + z * (1 + z / 2 * (1 + z / 3 * (1 + z / 4)))
        if (R <= 0).any():  # never for |z| <= 2.5, where R > 0.27
            s = math.ceil(s * 1.25)
            continue
        # err(m) = |e^(A m) - e^(B m)|, A = s log R, B = -lambda h: a difference of two
        # exponentials has one extremum, at m* = log(B / A) / (A - B); so the maximum over
        # m = 1..M is at m = 1, M or an integer next to m* (O(2049) work, any M).
        A, B = s * torch.log(R), -lam * h
        with torch.no_grad():
            ratio = torch.where((A < 0) & (B < 0) & (A != B), B / A, torch.ones_like(A))
            mstar = torch.where(ratio > 0, torch.log(ratio) / torch.where(A != B, A - B, 1.0), 1.0)
            mstar = mstar.nan_to_num(1.0).clamp(1, M)
            cands = torch.stack([torch.ones_like(A), torch.full_like(A, float(M)), mstar.floor(),
                                 mstar.ceil().clamp(max=M)])
            err = float((torch.exp(A * cands) - torch.exp(B * cands)).abs().max())
        if err <= tol:
            return s
        s = math.ceil(s * 1.25)
    raise ValueError(f"RK4 needs more than {max_substeps} sub-steps for tol={tol}; use 'spectral' or 'expm'")


class _SparsePropagator(Propagator):
    """Shared by the polynomial propagators: the block-diagonal sparse (CSR) Laplacian of all
    ``G`` topologies and the state layout (G*N, B), so one sparse product serves every
    topology and field. Subclasses choose their polynomial from ``lam_max`` (Gershgorin)."""

    _batched = ()
    #: torch operations per sparse product of a step (the product and its vector updates)
    _ops_per_product = 1

    def __init__(self, networks, acc, h, dtype, device, T: float = 50.0, tol: float = 1e-11,
                 lam_max: float | None = None, allow_slow: bool = False):
        super().__init__(networks, acc, h, dtype, device)
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (0 < tol < math.inf):
            raise ValueError(f"{self.name} tol must be a finite number > 0, got {tol!r}")
        if not isinstance(allow_slow, bool):
            raise TypeError(f"{self.name} allow_slow must be True or False, got {allow_slow!r}")
        self.allow_slow = allow_slow
        n = self.n
        blocks = [net.laplacian(dtype) for net in networks]
        idx = torch.cat([b.indices() + g * n for g, b in enumerate(blocks)], dim=1)
        val = torch.cat([b.values() for b in blocks])
        L = torch.sparse_coo_tensor(idx, val, (self.topologies * n, self.topologies * n), check_invariants=False).coalesce()
        self.L = to_csr(L).to(device)
        # Gershgorin: the spectrum of L lies in [0, 2 * max weighted degree] (of the whole
        # batch; select() passes it on so that a topology keeps the batch's polynomial).
        if lam_max is None:
            lam_max = 2.0 * max(float(net.degrees.max()) for net in networks)
        self.lam_max = float(lam_max)
        self.M = max(1, round(T / h))
        self.T, self.tol = float(T), float(tol)

    def encode(self, x):
        G, B, n = x.shape
        return x.permute(0, 2, 1).reshape(G * n, B)

    def decode(self, s):
        B = s.shape[1]
        return s.reshape(self.topologies, self.n, B).permute(0, 2, 1)

    def _norm_L(self) -> float:
        return self.lam_max

    def product_error(self, T: float) -> float:
        """The stated ``tol`` of the polynomial, plus the rounding of its steps."""
        return self.tol + super().product_error(T)

    @property
    def products_per_sample(self) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample_seconds(self, B: int = 1) -> float:
        """A floor on one step's seconds for ``B`` fields: its sparse products, each with its
        vector updates at :data:`OP_SECONDS` an operation, and their multiply-adds."""
        p = self.products_per_sample
        return p * (self._ops_per_product * OP_SECONDS + self.L._nnz() * B * MULADD_SECONDS)

    def sweep_seconds(self, B: int = 1) -> float:
        return (self.M + 1) * self.sample_seconds(B)

    def work_description(self) -> str:
        """The work of a sweep in counts: the polynomial per sample, products per sweep."""
        return (f"{self._polynomial()} per sample, {self.products_per_sample * (self.M + 1):.3g} "
                f"sparse products per sweep of {self.M + 1} samples")

    def _small(self, s) -> bool:
        """Steps on tensors this small run on one thread (torchfield.threads): a sub-step is
        a few microseconds of work, less than the hand-off to other threads."""
        return is_small(self.L, s)

    def select(self, g):
        # Rebuild: the block-diagonal matrix cannot be sliced cheaply. The same polynomial
        # (spectrum bound) as the batch, so that the result is the batch's topology g exactly.
        g = range(self.topologies)[g]
        new = type(self)([self.networks[g]], self.acc[g : g + 1], self.h, self.dtype,
                         self.device, T=self.T, tol=self.tol, lam_max=self.lam_max,
                         allow_slow=self.allow_slow)
        new.requested = self.requested
        return new


class RK4Propagator(_SparsePropagator):
    """Batched classical RK4, ``substeps`` per sample interval, on the sparse Laplacian."""

    name = "rk4"
    exact = False
    _ops_per_product = 3  # a stage: the sparse product, its scaling, the subtraction

    def __init__(self, networks, acc, h, dtype, device, T: float = 50.0, tol: float = 1e-11,
                 lam_max: float | None = None, allow_slow: bool = False):
        super().__init__(networks, acc, h, dtype, device, T=T, tol=tol, lam_max=lam_max,
                         allow_slow=allow_slow)
        self.substeps = rk4_substeps(self.lam_max, h, self.M, tol)
        self.dt = h / self.substeps
        work = 4 * self.substeps * self.M * max(1, self.L._nnz())  # one sweep, multiply-adds
        self.sweep_work = work
        if work > RK4_WARN_WORK:
            import logging

            logging.getLogger("torchfield").warning(
                "rk4 needs %d sub-steps per sample for tol=%g: about %.1e multiply-adds per sweep "
                "and field (a CG solve takes hundreds of sweeps). 'chebyshev' reaches the same "
                "tol with a few sparse products per sample; 'spectral' is exact for chains, "
                "grids, rings and tori", self.substeps, tol, work)

    @property
    def products_per_sample(self) -> int:
        return 4 * self.substeps

    def _polynomial(self) -> str:
        return f"{self.substeps} sub-steps of 4 sparse products (h ||L|| <= {self.h * self.lam_max:.3g})"

    def step(self, s):
        dt = self.dt
        with single_threaded(self._small(s)):
            for _ in range(self.substeps):
                y = s
                for j in (4, 3, 2, 1):  # Horner: (I - dt L (I - dt L/2 (I - dt L/3 (I - dt L/4))))
                    y = s - (dt / j) * torch.sparse.mm(self.L, y)
                s = y
        return s

    def __repr__(self):
        return super().__repr__()[:-1] + f", substeps={self.substeps})"


def chebyshev_coefficients(alpha: float, M: int, tol: float, max_degree: int = 10_000) -> torch.Tensor:
    """Coefficients ``c_0..c_d`` (float64) of ``exp(-alpha (1 + t)) = sum_j c_j T_j(t)`` on [-1, 1].

    ``c_0 = e^-alpha I_0(alpha)``, ``c_j = 2 (-1)^j e^-alpha I_j(alpha)`` (the Bessel generating
    function). The degree ``d`` is the least with ``M * sum_{j>d} |c_j| <= tol``: since
    ``|T_j| <= 1`` on the spectrum, one step then errs by at most ``tol / M`` in the 2-norm and
    M steps by at most ``tol`` relative to ``||x0||``.
    """
    from scipy.special import ive  # exponentially scaled: e^-alpha I_j(alpha), no overflow

    j = torch.arange(0, max_degree + 2, dtype=torch.float64)
    c = torch.as_tensor(ive(j.numpy(), alpha), dtype=torch.float64) * 2.0 * (-1.0) ** j
    c[0] /= 2.0
    # tail[d] = sum_{j>d} |c_j|; for large alpha the terms fall like exp(-j^2 / (2 alpha)).
    tail = c.abs().flip(0).cumsum(0).flip(0)[1:]
    ok = torch.nonzero(M * tail <= tol)
    if ok.numel() == 0:
        raise ValueError(f"Chebyshev needs a degree above {max_degree} for tol={tol}")
    return c[: int(ok[0]) + 1]


class ChebyshevPropagator(_SparsePropagator):
    """``exp(-L h)`` by its truncated Chebyshev expansion on the sparse Laplacian.

    With ``L = (lam_max / 2)(I + L~)`` the spectrum of ``L~`` is in [-1, 1] and
    ``exp(-L h) = sum_j c_j T_j(L~)`` with Bessel coefficients (:func:`chebyshev_coefficients`);
    the three-term recurrence costs one sparse product per degree. For the paper's grids
    (``lam_max h <= 0.8``) degree 11 bounds the truncation error by 1e-13 over M = 500
    samples, where RK4 needs ~470 sparse products per sample for 1e-11. Rounding adds to
    ``tol``: about 1e-13 to 1e-11 in float64 (more for large ``lam_max h``), ~1e-6 in float32.
    The polynomial is symmetric in ``L``, so the adjoint recursion uses the same step.
    """

    name = "chebyshev"
    exact = False
    _ops_per_product = 7  # a degree: the product, the recurrence's 4 vector ops, the sum's 2

    def __init__(self, networks, acc, h, dtype, device, T: float = 50.0, tol: float = 1e-13,
                 lam_max: float | None = None, allow_slow: bool = False):
        super().__init__(networks, acc, h, dtype, device, T=T, tol=tol, lam_max=lam_max,
                         allow_slow=allow_slow)
        self.coef = chebyshev_coefficients(0.5 * self.lam_max * h, self.M, tol).tolist()
        self.degree = len(self.coef) - 1
        self._scale = 2.0 / self.lam_max  # L~ = scale * L - I

    @property
    def products_per_sample(self) -> int:
        return max(1, self.degree)

    def _polynomial(self) -> str:
        return f"degree {self.degree} (one sparse product a degree; ||L|| h / 2 <= {0.5 * self.lam_max * self.h:.3g})"

    def step(self, s):
        c, scale = self.coef, self._scale
        if len(c) == 1:
            return c[0] * s
        with single_threaded(self._small(s)):
            t_prev, t = s, scale * torch.sparse.mm(self.L, s) - s
            out = c[0] * t_prev + c[1] * t
            for cj in c[2:]:
                t_prev, t = t, 2.0 * (scale * torch.sparse.mm(self.L, t) - t) - t_prev
                out = out + cj * t
        return out

    def __repr__(self):
        return super().__repr__()[:-1] + f", degree={self.degree})"
