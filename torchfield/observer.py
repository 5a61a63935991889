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

import torch

from . import layout
from . import objective as objective_mod
from .layout import (  # noqa: F401  (re-exported: the observer's validators, used across the library)
    MAX_SERIES_ELEMENTS,
    _as_real,
    _check_finite,
    _Lead,
    as_accessible,
    check_choice,
    check_number,
)
from .networks import Network
from .objective import ANCHOR_EVERY, OPERATORS
from .propagators import Propagator, make_propagator, resolve_propagator, sweep_reads, sweep_sums
from .sampling import Sampling, as_mask

__all__ = ["ANCHOR_EVERY", "OPERATORS", "Observer", "as_accessible", "check_number"]


class Observer:
    """Measurement model ``y_m = C exp(-L t_m) x0 (+ noise)`` with ``t_m = m / rate`` (SPEC §2).

    Parameters
    ----------
    network : Network, list of Network, or Schedule
        One network, a batch of topologies with the same number of robots, or a schedule of
        switching networks (:func:`~torchfield.schedule.switching`, SPEC §9; not batched).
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
    mask : bool tensor, optional
        The samples that arrived (True), SPEC §9: (M+1, k) for every field, (B, M+1, k) per
        field, or (G, B, M+1, k) per topology; lost samples are left out of every sum. A NaN
        in a series passed to :meth:`objective`, :meth:`gradient` or
        :func:`~torchfield.reconstruct` marks a lost sample too (:meth:`masked`).
    propagator_options
        Extra options of the propagator (``rk4``, ``chebyshev``: ``tol``).

    Raises
    ------
    TypeError
        If ``network`` is not a Network (or a list of them), or ``dtype`` is not float32/float64.
    ValueError
        On networks of different sizes, a network without edges, bad ``accessible`` robots,
        a non-positive ``T`` or ``rate``, fewer than two samples, or a series too large.
    MemoryLimitError
        If the propagator's tables would not fit in memory.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.grid(4)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> obs.n, obs.k, obs.M, obs.propagator_name
    (16, 4, 50, 'eigh')
    >>> obs.observe(tf.gaussian_field(net.positions)).shape
    torch.Size([51, 4])
    """

    def __init__(self, network, accessible, T: float = 50.0, rate: float = 10.0,
                 propagator: str = "auto", dtype=torch.float64, device=None, mask=None,
                 **propagator_options):
        from .schedule import Schedule

        networks = list(network) if isinstance(network, (list, tuple)) else [network]
        if not networks or not all(isinstance(n, (Network, Schedule)) for n in networks):
            raise TypeError("network must be a Network, a Schedule (tf.switching) or a non-empty "
                            "list of Networks")
        schedule = networks[0] if isinstance(networks[0], Schedule) else None
        if any(isinstance(n, Schedule) for n in networks) and len(networks) > 1:
            raise ValueError("a schedule cannot be batched with other topologies: use one "
                             "Observer per schedule")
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

        distinct = list({id(x): x for x in schedule.networks}.values()) if schedule else networks
        check_observer_memory(distinct if schedule else networks, acc_k, M, propagator, dtype)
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
        self.sampling = Sampling(M, 1.0 / rate, self.k, dtype, self.device, mask, G)
        if schedule is not None:
            from .schedule import SchedulePropagator

            self.propagator: Propagator = SchedulePropagator(
                schedule, acc, 1.0 / rate, M, dtype, self.device, propagator, **propagator_options)
            self.propagator_name = self.propagator.name
        else:
            self.propagator_name = resolve_propagator(propagator, networks)
            if self.propagator_name in ("rk4", "chebyshev"):
                propagator_options.setdefault("T", self.T)
            self.propagator = make_propagator(
                propagator, networks, acc, 1.0 / rate, dtype, self.device, **propagator_options)
        self.t = torch.arange(M + 1, dtype=dtype, device=self.device) / rate
        self.weights = self.sampling.weights
        self._forms: dict = {}  # forms of G + lam I (torchfield.normal), built on demand

    # ------------------------------------------------------------------ shapes
    @property
    def network(self) -> Network:
        return self.networks[0]

    # Validation and layout of inputs (torchfield.layout): user shapes <-> (G, B, ...).
    _fields = layout.fields
    _series = layout.series
    _prior = layout.prior_fields
    _pair = layout.pair

    # --------------------------------------------------------------- core sweeps
    def forward(self, x3: torch.Tensor) -> torch.Tensor:
        """(G, B, N) -> (G, B, M+1, k): the accessible time series ``C exp(-L t_m) x0``.

        By the propagator's :meth:`~torchfield.propagators.Propagator.time_reads` where it has
        one (the exact spectral propagators: every sample at once in a few GEMMs, the transpose
        of the route :meth:`data_rhs` takes), else the forward sweep in blocks of samples; the
        two agree to rounding. Plain torch ops either way: autograd differentiates through it."""
        P = self.propagator
        return sweep_reads(P, P.encode(x3), self.M)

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
        # in the propagator's state coordinates (modal for spectral propagators)
        return sweep_sums(self.propagator, r3, self._unit_weights())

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
        return P.decode(sweep_sums(P, self.sampling.keep(y3), self.weights))

    def weighted(self, r3):
        """``W_ma r_ma`` (G, B, M+1, k): the trapezoid weight of each received sample, 0 where
        it was lost (:class:`~torchfield.sampling.Sampling`)."""
        return self.sampling.weigh(r3)

    # The objective, its gradient and the optimisers' quadratic model: torchfield.objective.
    def _objective(self, x3, y3, lam, prior3):
        return objective_mod.residual_objective(self, x3, y3, lam, prior3)

    def _gradient(self, x3, y3, lam, prior3):
        return objective_mod.sweep_gradient(self, x3, y3, lam, prior3)

    # ------------------------------------------------------ normal-equations form
    # J is quadratic: J(x) = c + 1/2 x.(G + lam I) x - x.b with b = sum_m w_m Phi^m C^T y_m +
    # lam prior. With G held as a matrix (torchfield.normal), a gradient costs one product
    # with G instead of a forward and an adjoint sweep.
    def normal_equations(self, lam: float = 0.0, form: str = "auto"):
        """``G + lam I`` in the form ``form`` (:func:`torchfield.normal.normal_equations`)."""
        from .normal import normal_equations

        return normal_equations(self, lam, form)

    def _operator_form(self, operator: str) -> str:
        return objective_mod.operator_form(self, operator)

    def quadratic(self, y3, lam, prior3, operator: str = "auto", anchor_every: int = ANCHOR_EVERY):
        """``(x3 -> (J, grad J), form)`` for an optimiser's repeated evaluations on fixed data
        (:func:`torchfield.objective.quadratic`)."""
        return objective_mod.quadratic(self, y3, lam, prior3, operator, anchor_every)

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
        y = objective_mod.AdjointObserve.apply(x3, self) if adjoint else self.forward(x3)
        if noise > 0:
            e = torch.randn(y.shape, generator=generator, dtype=self.dtype,
                            device=generator.device if generator is not None else self.device)
            y = y + noise * e.to(self.device)
        return lead.out(y, tail=2)

    def objective(self, x0, y, lam: float = 0.0, prior=None, adjoint: bool = True) -> torch.Tensor:
        """``J(x0)`` of SPEC §3, one value per field (batch shape of ``y``).

        Differentiable in ``x0``: by default the backward pass is the hand-written adjoint
        (:class:`torchfield.objective.AdjointObjective`), so J composes with other losses at the memory of one
        state; ``adjoint=False`` lets autograd trace the forward sweep instead.
        """
        return objective_mod.objective(self, x0, y, lam, prior, adjoint)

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
        return objective_mod.objective_and_gradient(self, x0, y, lam, prior, operator)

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

    @property
    def mask(self) -> torch.Tensor | None:
        """The received-samples mask (Gm, Bm, M+1, k) bool, or None when every sample arrived."""
        return self.sampling.mask

    def _twin(self, mask=None, **changes) -> Observer:
        """A copy sharing the propagator, with ``mask`` as its received samples and every
        cache that depends on the samples or the batch cleared."""
        new = object.__new__(Observer)
        new.__dict__.update(self.__dict__)
        for name in ("_rhs_memo", "_lowrank", "_masked", "_unmasked"):
            new.__dict__.pop(name, None)
        new.__dict__.update(changes, _forms={}, _twins={})
        new.sampling = Sampling(self.M, 1.0 / self.rate, self.k, self.dtype, self.device, mask, new.G)
        return new

    def masked(self, mask) -> Observer:
        """The same observer with only the samples ``mask`` (True = received) counted (SPEC §9).

        ``mask`` is (M+1, k), (B, M+1, k) per field, or (G, B, M+1, k); it replaces any mask
        this observer had. The propagator is shared; forms of G are rebuilt for the new
        samples (recent masks are remembered)."""
        m = as_mask(mask, self.M, self.k, self.G)
        key = (tuple(m.shape), hash(m.numpy().tobytes()))
        twins = self.__dict__.setdefault("_masked", {})
        if key not in twins or not torch.equal(twins[key].mask.cpu(), m):
            if len(twins) >= 4:
                twins.pop(next(iter(twins)))
            # shares the full-sampling forms: the preconditioner of its CG
            twins[key] = self._twin(m, _unmasked=self.unmasked())
        return twins[key]

    def unmasked(self) -> Observer:
        """The same observer with every sample received (``self`` when none is lost)."""
        if self.mask is None:
            return self
        if "_unmasked" not in self.__dict__:
            self._unmasked = self._twin()
        return self._unmasked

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
                                    dtype=dtype, device=self.device, mask=self.mask, **options)
        return twins[dtype]

    def select(self, g: int) -> Observer:
        """The observer of topology ``g`` alone (a single-network observer sharing tensors)."""
        g = range(self.G)[g]  # negative indices; IndexError when out of range
        m = self.mask
        return self._twin(None if m is None else m[g:g + 1] if m.shape[0] > 1 else m,
                          networks=[self.networks[g]], batched=False, G=1,
                          accessible=self.propagator.acc[g].cpu(), propagator=self.propagator.select(g))

    def __repr__(self):
        nets = ", ".join(n.name for n in self.networks[:3]) + (", ..." if self.G > 3 else "")
        return (f"Observer([{nets}], k={self.k}, T={self.T:g} s, rate={self.rate:g} Hz, M={self.M}, "
                f"propagator={self.propagator_name}, dtype={self.dtype}, device={self.device})")
