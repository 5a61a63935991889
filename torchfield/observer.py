"""The measurement model, the objective and its hand-written discrete adjoint (SPEC §2, §3).

An :class:`Observer` holds the Laplacian(s), the accessible robots, the sampling
(``T``, ``rate``), dtype, device and a propagator. It maps initial fields to the accessible
robots' time series (:meth:`Observer.observe`), evaluates the Tikhonov objective ``J``
(:meth:`Observer.objective`) and its gradient by the discrete adjoint recursion
(:meth:`Observer.gradient`)::

    p_M = w_M C^T r_M;   p_m = exp(-L h) p_{m+1} + w_m C^T r_m;   grad J = p_0 + lam (x0 - prior)

which needs one state per field plus one block of at most 64 samples (not M+1 states) and
equals autograd's gradient to rounding. ``operator="gramian"`` computes the same gradient
from one adjoint sweep over the data and one product with the cached sampled Gramian. The
optimisers (``lbfgs``, ``adam``) evaluate J and its gradient every 25th time by the sweeps
and in between by the Taylor expansion about that exact evaluation, one product with the
Gramian each, where it is closed-form (``operator="auto"``, float64).

Shapes
------
One network: ``x0`` is (N,) or (B, N) and ``y`` is (M+1, k) or (B, M+1, k).
A batch of ``G`` topologies (``Observer([net1, net2, ...], ...)``, all with the same N and
k): the topology is the first batch dimension; ``x0`` is (G, N) or (G, B, N), and an (N,)
field is broadcast to every topology; ``y`` is (G, M+1, k) or (G, B, M+1, k). Internally
everything is (G, B, ...), the layout the propagators batch over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .networks import Network
from .normal.base import check_lam
from .propagators import Propagator, make_propagator, resolve_propagator
from .sampling import trapezoid_weights

__all__ = ["ANCHOR_EVERY", "OPERATORS", "Observer", "as_accessible", "check_number"]

#: How products with the sampled Gramian G are formed (``operator=`` of gradients and solvers).
OPERATORS = ("auto", "sweep", "gramian")

#: Optimisers evaluating J through the Gramian re-anchor on an exact sweep evaluation this
#: often (see :meth:`Observer._quadratic`).
ANCHOR_EVERY = 25


def as_accessible(accessible, n: int) -> torch.Tensor:
    """Validate an accessible set: a 1-D integer index list of distinct robots in ``0..n-1``.

    Returns a LongTensor (k,). A 2-D (G, k) tensor gives one set per topology.
    """
    if isinstance(accessible, (int, float)) and not isinstance(accessible, bool):
        raise TypeError("accessible must be an index list (use net.first(k) or net.ratio(rho))")
    if isinstance(accessible, (str, bytes)):
        raise TypeError(f"accessible must be an index list such as [0, 1], not the string "
                        f"{accessible!r} (use net.first(k) or net.ratio(rho))")
    try:
        acc = torch.as_tensor(accessible)
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"accessible must be a list of integer robot indices, got {accessible!r:.80}") from None
    if acc.dtype == torch.bool:
        if acc.shape[-1] != n:
            raise ValueError(f"a boolean accessible mask needs length N={n}, got {acc.shape[-1]}")
        acc = acc.nonzero()[:, -1].reshape(*acc.shape[:-1], -1)
    if (acc.is_floating_point() or acc.is_complex()) and not torch.equal(acc, acc.round()):
        raise TypeError("accessible indices must be integers")
    acc = acc.long().cpu()
    if acc.dim() not in (1, 2):
        raise ValueError(f"accessible must be 1-D (k,) or 2-D (G, k), got shape {tuple(acc.shape)}")
    if acc.shape[-1] == 0:
        raise ValueError("the accessible set is empty: at least one robot must be read (k >= 1)")
    if acc.shape[-1] > n:
        raise ValueError(f"k = {acc.shape[-1]} accessible robots exceeds N = {n}")
    if (acc < 0).any() or (acc >= n).any():
        bad = acc[(acc < 0) | (acc >= n)].unique().tolist()
        raise ValueError(f"accessible indices out of range 0..{n - 1}: {bad[:10]}")
    for row in acc.reshape(-1, acc.shape[-1]):
        if len(row.unique()) != len(row):
            raise ValueError(f"duplicate accessible indices: {sorted(set(row[row.bincount(minlength=n)[row] > 1].tolist()))}")
    return acc


def check_number(value, what: str, minimum: float = 0.0, strict: bool = True,
                 unit: str = "") -> float:
    """A finite real number above ``minimum`` (``>=`` when ``strict=False``); booleans,
    strings and complex numbers are refused with a message naming ``what``."""
    if isinstance(value, (bool, str, bytes, complex)) or (
            isinstance(value, torch.Tensor) and (value.numel() != 1 or value.dtype.is_complex
                                                 or value.dtype == torch.bool)):
        raise TypeError(f"{what} must be a real number{unit and ' of ' + unit}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a real number, got {value!r}") from None
    ok = v > minimum if strict else v >= minimum
    if not (ok and math.isfinite(v)):
        rel = ">" if strict else ">="
        raise ValueError(f"{what} must be a finite number {rel} {minimum:g}{unit and ' ' + unit}, got {v}")
    return v


#: Series longer than this many elements ((M+1) * k * fields) are refused up front.
MAX_SERIES_ELEMENTS = 1 << 31


def check_choice(value, choices, what: str, hint: str = "") -> str:
    """One of the strings ``choices``: a TypeError for a non-string, a ValueError naming them.
    ``what`` names the argument in the user's words; ``hint`` follows the list."""
    if not isinstance(value, str):
        raise TypeError(f"{what} must be one of {list(choices)}, got {value!r}")
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}; choose from {list(choices)}{hint}")
    return value


def _as_real(t, what: str, dtype, device) -> torch.Tensor:
    """A real tensor in ``dtype``; complex or boolean input is refused, not cast."""
    if isinstance(t, torch.Tensor):
        if t.is_complex():
            raise TypeError(f"{what} must be real, got a complex tensor")
        if t.dtype == torch.bool:
            raise TypeError(f"{what} must be real numbers, got a boolean tensor")
    else:
        import numpy as np

        a = np.asarray(t)
        if np.iscomplexobj(a):
            raise TypeError(f"{what} must be real, got complex values")
        if a.dtype.kind not in "biuf":
            raise TypeError(f"{what} must be real numbers, got {a.dtype}")
        if a.dtype.kind == "b":
            raise TypeError(f"{what} must be real numbers, got booleans")
    return torch.as_tensor(t, dtype=dtype, device=device)


def _check_finite(t: torch.Tensor, what: str):
    # A finite sum proves every entry finite (a NaN or an inf would propagate) and costs a tenth
    # of isfinite's pass over a large series; only a non-finite sum (or overflow) is examined.
    if t.numel() and bool(torch.isfinite(t.sum())):
        return
    if not torch.isfinite(t).all():
        bad = (~torch.isfinite(t)).sum().item()
        raise ValueError(f"{what} contains {bad} NaN or inf value(s)")


@dataclass(frozen=True)
class _Lead:
    """How a user tensor's leading dimensions map to the internal (G, B) layout."""

    shape: tuple  # the user's leading shape, restored on outputs

    def out(self, t: torch.Tensor, tail: int) -> torch.Tensor:
        return t.reshape(*self.shape, *t.shape[2:]) if tail else t.reshape(self.shape)


class Observer:
    """Measurement model ``y_m = C exp(-L t_m) x0 (+ noise)`` with ``t_m = m / rate`` (SPEC §2).

    Parameters
    ----------
    network : Network or list of Network
        One network, or a batch of topologies with the same number of robots.
    accessible : index list (k,), or (G, k) for one set per topology
        The robots that are read (``C``).
    T : float
        Observation horizon in seconds (> 0). ``M = round(T * rate)`` steps, M + 1 samples.
    rate : float
        Sampling rate in Hz (> 0).
    propagator : str
        ``"auto"``, ``"spectral"``, ``"eigh"``, ``"expm"``, ``"chebyshev"`` or ``"rk4"`` (see
        :mod:`torchfield.propagators`).
    dtype, device
        float64 on CPU by default; float32 works (use it for speed once verified).
    propagator_options
        Extra options of the propagator (``rk4``, ``chebyshev``: ``tol``).
    """

    def __init__(self, network, accessible, T: float = 50.0, rate: float = 10.0,
                 propagator: str = "auto", dtype=torch.float64, device=None, **propagator_options):
        networks = list(network) if isinstance(network, (list, tuple)) else [network]
        if not networks or not all(isinstance(n, Network) for n in networks):
            raise TypeError("network must be a Network or a non-empty list of Networks")
        n = networks[0].n
        if any(net.n != n for net in networks):
            raise ValueError(f"all topologies in a batch need the same N; got {[net.n for net in networks]}")
        for net in networks:
            if net.num_edges == 0:
                raise ValueError(f"network {net.name} has no edges: nothing propagates, no robot but "
                                 "the accessible ones can be reconstructed")
        T = check_number(T, "observation horizon T", unit="s")
        rate = check_number(rate, "sampling rate", unit="Hz")
        M = round(T * rate)
        if M < 1:
            raise ValueError(f"T * rate = {T * rate:g} gives fewer than two samples")
        acc_k = as_accessible(accessible, n).shape[-1]
        if (M + 1) * acc_k * len(networks) > MAX_SERIES_ELEMENTS:
            nbytes = (M + 1) * acc_k * len(networks) * (4 if dtype == torch.float32 else 8)
            raise ValueError(f"T * rate = {M} samples of k = {acc_k} robots make a series of "
                             f"{nbytes / 2**30:.1f} GiB per field; lower T or rate")
        from .memory import check_observer_memory

        check_observer_memory(networks, acc_k, M, propagator, dtype)  # before any table is built
        if dtype not in (torch.float32, torch.float64):
            raise TypeError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        acc = as_accessible(accessible, n)
        G = len(networks)
        if acc.dim() == 1:
            acc = acc.expand(G, -1)
        elif acc.shape[0] != G:
            raise ValueError(f"accessible has {acc.shape[0]} rows for {G} topologies")
        self.networks = networks
        self.batched = isinstance(network, (list, tuple))
        self.n, self.G, self.k = n, G, acc.shape[1]
        # The horizon actually sampled: t_M = M / rate (SPEC §2 rounds T * rate).
        self.T, self.rate, self.M = M / rate, rate, M
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.accessible = acc if self.batched else acc[0]
        self._request = (propagator, dict(propagator_options))  # for a twin in another dtype
        self.propagator_name = resolve_propagator(propagator, networks)
        if self.propagator_name in ("rk4", "chebyshev"):
            propagator_options.setdefault("T", self.T)
        self.propagator: Propagator = make_propagator(
            propagator, networks, acc, 1.0 / rate, dtype, self.device, **propagator_options)
        self.t = torch.arange(M + 1, dtype=dtype, device=self.device) / rate
        self.weights = trapezoid_weights(M, 1.0 / rate, dtype, self.device)
        self._forms: dict = {}  # forms of G + lam I (torchfield.normal), built on demand

    # ------------------------------------------------------------------ shapes
    @property
    def network(self) -> Network:
        return self.networks[0]

    def _fields(self, x, what="x0") -> tuple[torch.Tensor, _Lead]:
        x = _as_real(x, what, self.dtype, self.device)
        if x.shape[-1:] != (self.n,):
            raise ValueError(f"{what} must end in N={self.n}, got shape {tuple(x.shape)}")
        _check_finite(x, what)
        if not self.batched:
            if x.dim() > 2:
                raise ValueError(f"{what} must be (N,) or (B, N) for one network, got {tuple(x.shape)}")
            return x.reshape(1, -1, self.n), _Lead(tuple(x.shape[:-1]))
        if x.dim() == 1:
            x = x.expand(self.G, self.n)
        if x.dim() > 3 or x.shape[0] != self.G:
            raise ValueError(f"{what} must be (N,), (G, N) or (G, B, N) with G={self.G}, got {tuple(x.shape)}")
        return x.reshape(self.G, -1, self.n), _Lead(tuple(x.shape[:-1]))

    def _series(self, y) -> tuple[torch.Tensor, _Lead]:
        y = _as_real(y, "y", self.dtype, self.device)
        tail = (self.M + 1, self.k)
        if y.shape[-2:] != tail:
            raise ValueError(f"y must end in (M+1, k) = {tail} (T={self.T:g} s at {self.rate:g} Hz, "
                             f"k={self.k}), got shape {tuple(y.shape)}")
        _check_finite(y, "y")
        lead = tuple(y.shape[:-2])
        if y.numel() == 0:
            raise ValueError(f"y holds no series: its batch shape {lead} is empty (give at least one "
                             "field's (M+1, k) series)")
        if not self.batched:
            if len(lead) > 1:
                raise ValueError(f"y must be (M+1, k) or (B, M+1, k) for one network, got {tuple(y.shape)}")
            return y.reshape(1, -1, *tail), _Lead(lead)
        if len(lead) not in (1, 2) or lead[0] != self.G:
            raise ValueError(f"y must be (G, M+1, k) or (G, B, M+1, k) with G={self.G}, got {tuple(y.shape)}")
        return y.reshape(self.G, -1, *tail), _Lead(lead)

    def _prior(self, prior, y3: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """The prior as a (G, B, N) tensor: 0, a given field, or the consensus of the last sample."""
        if prior is None or (isinstance(prior, str) and prior == "zero"):
            return torch.zeros_like(like)
        if isinstance(prior, str):
            if prior != "consensus":
                raise ValueError(f"unknown prior {prior!r}; use None/'zero', 'consensus' or a tensor")
            # At t = T the swarm is near consensus: the accessible mean estimates the field's mean.
            return y3[:, :, -1, :].mean(-1, keepdim=True).expand_as(like).clone()
        p = _as_real(prior, "prior", self.dtype, self.device)
        _check_finite(p, "prior")
        if p.shape[-1:] != (self.n,):
            raise ValueError(f"prior must end in N={self.n}, got shape {tuple(p.shape)}")
        if p.dim() == 1:
            return p.expand_as(like).clone()
        if p.numel() != like.numel():
            raise ValueError(f"prior of shape {tuple(p.shape)} does not match the fields' batch")
        return p.reshape(like.shape).clone()

    # --------------------------------------------------------------- core sweeps
    def forward(self, x3: torch.Tensor) -> torch.Tensor:
        """(G, B, N) -> (G, B, M+1, k): the accessible time series ``C exp(-L t_m) x0``.

        By the propagator's :meth:`~torchfield.propagators.Propagator.time_reads` where it has
        one (the exact spectral propagators: every sample at once in a few GEMMs, the transpose
        of the route :meth:`data_rhs` takes), else the forward sweep in blocks of samples; the
        two agree to rounding. Plain torch ops either way: autograd differentiates through it."""
        P = self.propagator
        s = P.encode(x3)
        y = P.time_reads(s, self.M)
        if y is not None:
            return y
        c = P.block_size(x3.shape[1])
        out, m = [], 0
        bar = P.sweep_bar(self.M + 1, "forward")
        while m <= self.M:
            reads, s = P.forward_block(s, min(c, self.M + 1 - m))
            out.append(reads)
            m += reads.shape[2]
            bar.update(reads.shape[2])
        bar.close()
        return torch.cat(out, dim=2)

    def adjoint(self, r3: torch.Tensor) -> torch.Tensor:
        return self.propagator.decode(self.adjoint_state(r3))

    def adjoint_state(self, r3: torch.Tensor) -> torch.Tensor:
        """(G, B, M+1, k) -> (G, B, N): ``sum_m exp(-L t_m) C^T r_m`` (SPEC §3).

        By the propagator's closed-form time sums where it has them (the exact spectral
        propagators, as :meth:`data_rhs`), else the backward recursion ``p_m = exp(-L h) p_{m+1}
        + C^T r_m`` from m = M down to 0, a block of samples at a time (``p_start = Phi^c p_end +
        sum_j Phi^j C^T r_{start+j}``), holding one state per field plus at most one block. Pass
        weighted residuals ``w_m r_m`` for the gradient of J.
        """
        P = self.propagator
        s = P.weighted_time_sum(r3, self._unit_weights())
        if s is not None:
            return s
        c = P.block_size(r3.shape[1])
        p, end = None, self.M + 1
        bar = P.sweep_bar(self.M + 1, "adjoint")
        while end > 0:
            start = max(0, end - c)
            p = P.adjoint_block(p, r3[:, :, start:end])
            bar.update(end - start)
            end = start
        bar.close()
        return p  # in the propagator's state coordinates (modal for spectral propagators)

    def _unit_weights(self) -> torch.Tensor:
        w = self.__dict__.get("_ones")
        if w is None:
            w = self._ones = torch.ones_like(self.weights)
        return w

    def data_rhs(self, y3: torch.Tensor) -> torch.Tensor:
        """``sum_m w_m exp(-L t_m) C^T y_m`` (G, B, N) for series y (G, B, M+1, k) (SPEC §3).

        By the propagator's :meth:`~torchfield.propagators.Propagator.weighted_time_sum` where
        it has one (the exact spectral propagators: a few GEMMs, 10-100x faster than stepping
        for many fields), else one adjoint sweep; the two agree to rounding. The last series'
        result is kept (while that tensor is unchanged), as a solve and its certificate need
        it twice."""
        if y3.is_inference():  # no version counter to tell a changed tensor: no memo
            return self._data_rhs(y3)
        memo = self.__dict__.get("_rhs_memo")
        if memo is not None and memo[0] is y3 and memo[1] == y3._version:
            return memo[2]
        b = self._data_rhs(y3)
        self._rhs_memo = (y3, y3._version, b)
        return b

    def _data_rhs(self, y3):
        """:meth:`data_rhs` without the memo: the propagator's route, else the adjoint sweep."""
        P = self.propagator
        s = P.weighted_time_sum(y3, self.weights)
        return self.adjoint(self.weighted(y3)) if s is None else P.decode(s)

    def weighted(self, r3):
        return r3 * self.weights[:, None]

    def _objective(self, x3, y3, lam, prior3):
        """J (G, B) and the residuals (G, B, M+1, k) by plain torch ops (autograd can trace it)."""
        r = self.forward(x3) - y3
        J = 0.5 * (self.weighted(r) * r).sum((-2, -1))
        if lam:
            J = J + 0.5 * lam * ((x3 - prior3) ** 2).sum(-1)
        return J, r

    def _gradient(self, x3, y3, lam, prior3):
        J, r = self._objective(x3, y3, lam, prior3)
        g = self.adjoint(self.weighted(r))
        if lam:
            g = g + lam * (x3 - prior3)
        return J, g

    # ------------------------------------------------------ normal-equations form
    # J is quadratic: J(x) = c + 1/2 x.(G + lam I) x - x.b with b = sum_m w_m Phi^m C^T y_m +
    # lam prior. With G held as a matrix (torchfield.normal), a gradient costs one product
    # with G instead of a forward and an adjoint sweep.
    def normal_equations(self, lam: float = 0.0, form: str = "auto"):
        """``G + lam I`` in the form ``form`` (:func:`torchfield.normal.normal_equations`)."""
        from .normal import normal_equations

        return normal_equations(self, lam, form)

    def _operator_form(self, operator: str) -> str:
        """The form of G that ``operator`` (``"auto"``/``"sweep"``/``"gramian"``) means here."""
        if operator not in OPERATORS:
            raise ValueError(f"unknown operator {operator!r}; use 'auto', 'sweep' or 'gramian'")
        from .normal import resolve_form

        return resolve_form(self, {"gramian": "matrix"}.get(operator, operator))

    def _gramian_form(self, x3, y3, lam, prior3, ne):
        """(J, grad J) as ``G x0 + lam (x0 - prior) - b`` from one adjoint sweep over the data.

        J from the expanded quadratic loses digits by cancellation near the minimum (absolute
        error ~ eps * sum_m w_m |y_m|^2, which can exceed J itself); the gradient is as accurate
        as the sweep's to ~eps * |b|.
        """
        wy = self.weighted(y3)
        b = self.adjoint(wy)
        Gx = ne.gram(x3)
        J = 0.5 * (wy * y3).sum((-2, -1)) + ((0.5 * Gx - b) * x3).sum(-1)
        g = Gx - b
        if lam:
            d = x3 - prior3
            J, g = J + 0.5 * lam * (d * d).sum(-1), g + lam * d
        return J, g

    def quadratic(self, y3, lam, prior3, operator: str = "auto", anchor_every: int = ANCHOR_EVERY):
        """``(x3 -> (J, grad J), form)`` for an optimiser's repeated evaluations on fixed data.

        With G held as a matrix, every ``anchor_every``-th evaluation is exact (forward and
        adjoint sweeps on the residuals) and the ones between are its Taylor expansion, exact
        for a quadratic: ``g = g_a + A d``, ``J = J_a + (g_a + A d / 2).d`` with ``d = x - x_a``
        and ``A = G + lam I``, one product with G each. Re-anchoring keeps the rounding error at
        ~eps * (|J_a| + |A d|.|d|), i.e. near the residual form's even close to the minimum,
        where the expanded quadratic of :meth:`_gramian_form` loses J to cancellation. In
        float32 ``"auto"`` means sweeps: at eps ~ 1e-7 the expansions' rounding stalls
        L-BFGS's line search (measured: J 30x higher on the paper's case).
        """
        single = operator == "auto" and self.dtype == torch.float32
        used = "sweep" if single else self._operator_form(operator)
        exact = lambda x3: self._gradient(x3, y3, lam, prior3)
        if used == "sweep":
            return exact, used
        ne = self.normal_equations(lam, used)
        anchor = {"calls": 0}

        def value_and_grad(x3):
            if anchor["calls"] % anchor_every == 0:
                J, g = exact(x3)
                anchor.update(x=x3.clone(), J=J, g=g)
            else:
                d = x3 - anchor["x"]
                Ad = ne.matvec(d)
                g = anchor["g"] + Ad
                J = anchor["J"] + ((anchor["g"] + 0.5 * Ad) * d).sum(-1)
            anchor["calls"] += 1
            return J, g

        return value_and_grad, used

    # --------------------------------------------------------------- public API
    def observe(self, x0, noise: float = 0.0, generator: torch.Generator | None = None,
                adjoint: bool = False) -> torch.Tensor:
        """Time series of the accessible robots, (..., M+1, k) (SPEC §2).

        ``noise`` is the standard deviation sigma of i.i.d. Gaussian measurement noise
        (field units); ``generator`` seeds it. With ``adjoint=True`` the backward pass uses
        the hand-written adjoint sweep instead of autograd's stored graph (memory flat in M).
        """
        x3, lead = self._fields(x0)
        noise = check_number(noise, "noise (the standard deviation sigma)", strict=False)
        y = _AdjointObserve.apply(x3, self) if adjoint else self.forward(x3)
        if noise > 0:
            e = torch.randn(y.shape, generator=generator, dtype=self.dtype,
                            device=generator.device if generator is not None else self.device)
            y = y + noise * e.to(self.device)
        return lead.out(y, tail=2)

    def _pair(self, x0, y, lam, prior):
        """Validate and broadcast ``x0`` (..., N) against ``y`` (..., M+1, k) to (G, B, ...)."""
        lam = check_lam(lam)
        y = _as_real(y, "y", self.dtype, self.device)
        x0 = _as_real(x0, "x0", self.dtype, self.device)
        if x0.dim() == 0 or y.dim() < 2:
            raise ValueError(f"x0 must be (..., N) and y (..., M+1, k); got {tuple(x0.shape)}, {tuple(y.shape)}")
        xl, yl = x0.shape[:-1], y.shape[:-2]
        if self.batched and (len(xl) == 2 or len(yl) == 2):
            # The topology is the *first* batch dimension: align it, not the last one.
            xl = (1, 1) if len(xl) == 0 else (xl[0], 1) if len(xl) == 1 else xl
            yl = (yl[0], 1) if len(yl) == 1 else yl
            x0, y = x0.reshape(*xl, x0.shape[-1]), y.reshape(*yl, *y.shape[-2:])
        try:
            lead = torch.broadcast_shapes(xl, yl)
        except RuntimeError:
            raise ValueError(f"x0 batch shape {tuple(x0.shape[:-1])} does not match y batch shape "
                             f"{tuple(y.shape[:-2])}") from None
        x3, _ = self._fields(x0.expand(*lead, x0.shape[-1]))
        y3, ylead = self._series(y.expand(*lead, *y.shape[-2:]))
        return x3, y3, lam, self._prior(prior, y3, x3), ylead

    def objective(self, x0, y, lam: float = 0.0, prior=None, adjoint: bool = True) -> torch.Tensor:
        """``J(x0)`` of SPEC §3, one value per field (batch shape of ``y``).

        Differentiable in ``x0``: by default the backward pass is the hand-written adjoint
        (:class:`_AdjointObjective`), so J composes with other losses at the memory of one
        state; ``adjoint=False`` lets autograd trace the forward sweep instead.
        """
        x3, y3, lam, p3, lead = self._pair(x0, y, lam, prior)
        if adjoint:
            J = _AdjointObjective.apply(x3, y3, p3, lam, self)
        else:
            J, _ = self._objective(x3, y3, lam, p3)
        return lead.out(J, tail=0)

    def gradient(self, x0, y, lam: float = 0.0, prior=None, operator: str = "sweep") -> torch.Tensor:
        """``grad J(x0)`` (SPEC §3), shape of the fields' batch.

        ``operator="sweep"`` (default, SPEC §3): the hand-written discrete adjoint recursion on
        the residuals, one forward and one adjoint sweep, memory of one state per field plus
        one block of at most 64 samples.
        ``"gramian"``: the same gradient as ``G x0 + lam (x0 - prior) - b``, from one adjoint
        sweep over the data and one product with the sampled Gramian (formed once and cached,
        O(N^2) memory per topology; closed-form and cheap for the spectral propagators).
        ``"auto"``: the Gramian where it is closed-form and fits (spectral propagators, N up
        to ``torchfield.normal.MATRIX_MAX_N``, float64), else sweeps.
        """
        return self.objective_and_gradient(x0, y, lam, prior, operator)[1]

    def objective_and_gradient(self, x0, y, lam: float = 0.0, prior=None, operator: str = "sweep"):
        """``(J, grad J)``; ``operator`` as in :meth:`gradient`. With the Gramian, J comes from the
        expanded quadratic and loses digits by cancellation near the minimum (use the default
        ``"sweep"`` or :meth:`objective` for J there)."""
        x3, y3, lam, p3, lead = self._pair(x0, y, lam, prior)
        single = operator == "auto" and self.dtype == torch.float32  # J would lose its digits
        form = "sweep" if single else self._operator_form(operator)
        with torch.no_grad():
            if form == "sweep":
                J, g = self._gradient(x3, y3, lam, p3)
            else:
                J, g = self._gramian_form(x3, y3, lam, p3, self.normal_equations(lam, form))
        return lead.out(J, tail=0), lead.out(g, tail=1)

    def weight_gradient(self, x0, y, lam: float = 0.0):
        """``dJ/dw`` for every edge of ``net.edges`` in that order: (E,), (B, E), or with a
        leading G for a topology batch (docs/structure.md; :func:`torchfield.structure.weight_gradient`)."""
        from .structure import weight_gradient

        return weight_gradient(self, x0, y, lam)

    def gramian(self) -> torch.Tensor:
        """The sampled Gramian ``G = sum_m w_m exp(-L t_m) C^T C exp(-L t_m)`` (SPEC §3), a copy.

        (N, N), or (G, N, N) for a topology batch, in robot coordinates. Closed form for the
        spectral propagators; otherwise probed with forward+adjoint sweeps on unit vectors.
        Dense: for moderate N only.
        """
        Gm = self.normal_equations(0.0, "dense").blocks()[:, 0].clone()
        return Gm if self.batched else Gm[0]

    def astype(self, dtype) -> Observer:
        """The same observer in another dtype (``self`` when it already is): float64 twins
        compute the residuals of mixed-precision refinement."""
        if dtype == self.dtype:
            return self
        twins = self.__dict__.setdefault("_twins", {})
        if dtype not in twins:
            name, options = self._request
            net = self.networks if self.batched else self.networks[0]
            acc = self.propagator.acc.cpu() if self.batched else self.accessible
            twins[dtype] = Observer(net, acc, T=self.M / self.rate, rate=self.rate, propagator=name,
                                    dtype=dtype, device=self.device, **options)
        return twins[dtype]

    def select(self, g: int) -> Observer:
        """The observer of topology ``g`` alone (a single-network observer sharing tensors)."""
        g = range(self.G)[g]  # negative indices; IndexError when out of range
        new = object.__new__(Observer)
        new.__dict__.update(self.__dict__)
        new.networks = [self.networks[g]]
        new.batched, new.G = False, 1
        new.accessible = self.propagator.acc[g].cpu()
        new.propagator = self.propagator.select(g)
        new._forms = {}  # forms hold the batch's observer; rebuilt (cheaply) on demand
        new._twins = {}
        new._rhs_memo = None
        new.__dict__.pop("_lowrank", None)  # the batch's rank-r Gramian (torchfield.noise)
        return new

    def __repr__(self):
        nets = ", ".join(n.name for n in self.networks[:3]) + (", ..." if self.G > 3 else "")
        return (f"Observer([{nets}], k={self.k}, T={self.T:g} s, rate={self.rate:g} Hz, M={self.M}, "
                f"propagator={self.propagator_name}, dtype={self.dtype}, device={self.device})")


class _AdjointObjective(torch.autograd.Function):
    """J with a backward pass by the discrete adjoint: stores the residual series, not the states."""

    @staticmethod
    def forward(ctx, x3, y3, p3, lam, obs):
        with torch.no_grad():
            J, r = obs._objective(x3, y3, lam, p3)
        ctx.save_for_backward(x3, p3, r)
        ctx.lam, ctx.obs = lam, obs
        return J

    @staticmethod
    def backward(ctx, gJ):
        x3, p3, r = ctx.saved_tensors
        obs = ctx.obs
        wr = obs.weighted(r)
        gx = gy = gp = None
        if ctx.needs_input_grad[0]:
            gx = obs.adjoint(wr)
            if ctx.lam:
                gx = gx + ctx.lam * (x3 - p3)
            gx = gJ[..., None] * gx
        if ctx.needs_input_grad[1]:
            gy = -gJ[..., None, None] * wr  # dJ/dy_m = -w_m r_m
        if ctx.needs_input_grad[2]:
            gp = -gJ[..., None] * ctx.lam * (x3 - p3)
        return gx, gy, gp, None, None


class _AdjointObserve(torch.autograd.Function):
    """The forward map with its transpose (the adjoint sweep) as the backward pass."""

    @staticmethod
    def forward(ctx, x3, obs):
        ctx.obs = obs
        with torch.no_grad():
            return obs.forward(x3)

    @staticmethod
    def backward(ctx, gy):
        return ctx.obs.adjoint(gy), None
