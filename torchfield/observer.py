"""The measurement model, the objective and its hand-written discrete adjoint (SPEC §2, §3).

An :class:`Observer` holds the Laplacian(s), the accessible robots, the sampling
(``T`` and ``rate``: the grid ``t_m = m / rate``; or each robot's own sample times, SPEC §13),
dtype, device and a propagator. It maps initial fields to the accessible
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
One network: ``x0`` is (N,) or (B, N) and ``y`` is (M+1, k) or (B, M+1, k). With per-robot
sample times (``times=``), the M+1 rows of ``y`` are the union of every robot's times
(``obs.times``, :func:`~torchfield.sampling.union_grid`) and ``y`` holds NaN where a robot has no
sample at that time.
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
from .linkgrad import weight_gradient
from .memory import check_observer_memory
from .networks import Network
from .normal import normal_equations
from .normal.samples import sample_rows
from .objective import ANCHOR_EVERY, OPERATORS
from .observer_times import _grid_of_times
from .plan import Plan
from .propagators import (
    Propagator,
    make_propagator,
    reported_name,
    resolve_propagator,
    sweep_reads,
    sweep_sums,
)
from .sampling import Sampling, as_mask, sample_count
from .schedule import Schedule, SchedulePropagator

__all__ = ["ANCHOR_EVERY", "OPERATORS", "Observer", "as_accessible", "check_number"]


class ObserverCache:
    """What the library keeps on an observer between calls, one named slot each (a dict its
    owner fills): ``forms``, the forms of G + lam I (:mod:`torchfield.normal`); ``lowrank``, the
    low-rank and kernel-SVD Gramians (:mod:`torchfield.noise`); ``link_eigh`` and ``link_plans``,
    the link-weight gradient's float64 eigenbasis and divided-difference tables
    (:mod:`torchfield.linkgrad`). A twin (:meth:`Observer.masked`, :meth:`~Observer.select`,
    :meth:`~Observer.astype`) starts with empty sample-dependent slots and shares the slots
    that depend on the networks alone."""

    __slots__ = ("forms", "link_eigh", "link_plans", "lowrank")

    def __init__(self, link_eigh: dict | None = None, link_plans: dict | None = None):
        self.forms: dict = {}
        self.lowrank: dict = {}
        self.link_eigh: dict = {} if link_eigh is None else link_eigh
        self.link_plans: dict = {} if link_plans is None else link_plans

    def twin(self) -> ObserverCache:
        return ObserverCache(self.link_eigh, self.link_plans)


class Observer:
    """Measurement model ``y_m = C exp(-L t_m) x0 (+ noise)`` with ``t_m = m / rate`` (SPEC §2),
    or at each robot's own sample times (SPEC §13).

    Parameters
    ----------
    network : Network, list of Network, or Schedule
        One network, a batch of topologies with the same number of robots, or a schedule of
        switching networks (:func:`~torchfield.schedule.switching`, SPEC §9; not batched).
    accessible : index list (k,), or (G, k) for one set per topology
        The robots that are read (``C``).
    T : float
        Observation horizon in seconds (> 0; default 50). ``M = round(T * rate)`` steps, M + 1
        samples. Not with ``times`` (there T is the last sample time).
    rate : float
        Sampling rate in Hz (> 0; default 10). Not with ``times`` (there ``obs.rate`` is
        ``1/h``, h the mean interval between a robot's consecutive samples).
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
    times : list of k 1-D arrays, or one 1-D array, optional
        Per-robot sample times (SPEC §13): ``times[a]`` accessible robot a's sorted sample times
        in seconds (>= 0, strictly increasing; empty: no sample), or one array of times shared by
        every robot (any spacing). The series ``y`` then lives on the union of all times,
        ``obs.times`` (M+1,), with NaN where a robot has no sample (as
        :func:`~torchfield.sampling.union_grid` lays it out); a NaN where a robot *has* a sample
        is refused (leave a sample not received out of its times), and values where it has none
        are ignored. The least-squares weights are each robot's trapezoid weights on its own
        times (not SPEC §9's mask, where a lost sample's neighbours keep the grid's weights).
        Times on a uniform grid ``m h`` from 0, the same for every robot, give exactly the grid
        observer of ``T = M h``, ``rate = 1/h``. Propagators: ``eigh``, ``spectral`` (closed-form
        sums at any times) and ``expm`` (one ``matrix_exp`` per distinct interval); not rk4,
        chebyshev, or a schedule.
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

    def __init__(self, network, accessible, T: float | None = None, rate: float | None = None,
                 propagator: str = "auto", dtype=torch.float64, device=None, mask=None,
                 times=None, **propagator_options):
        per_robot = None
        if times is not None:
            T, rate, per_robot = _grid_of_times(network, accessible, times, T, rate, mask)
        T = 50.0 if T is None else T
        rate = 10.0 if rate is None else rate

        networks = list(network) if isinstance(network, (list, tuple)) else [network]
        if not networks or not all(isinstance(n, (Network, Schedule)) for n in networks):
            raise TypeError("network must be a Network, a Schedule (tf.switching) or a non-empty "
                            "list of Networks")
        schedule = networks[0] if networks[0].switching else None
        if any(n.switching for n in networks) and len(networks) > 1:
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
        acc_k = as_accessible(accessible, n).shape[-1]
        sampling = None
        if per_robot is not None:  # per-robot times (SPEC §13): the union grid sets M
            sampling = Sampling(0, 1.0 / rate, acc_k, dtype, torch.device(device or "cpu"),
                                times=per_robot)
            M = sampling.M
        else:
            M = sample_count(T, rate)
            if M < 1:
                raise ValueError(f"T * rate = {T * rate:g} gives fewer than two samples")
        if (M + 1) * acc_k * len(networks) > MAX_SERIES_ELEMENTS:
            nbytes = (M + 1) * acc_k * len(networks) * (4 if dtype == torch.float32 else 8)
            raise ValueError(f"T * rate = {M} samples of k = {acc_k} robots make a series of "
                             f"{nbytes / 2**30:.1f} GiB per field; lower T or rate")
        distinct = list({id(x): x for x in schedule.networks}.values()) if schedule else networks
        try:
            concrete = resolve_propagator(propagator, distinct)
        except (ValueError, TypeError):  # an unknown name: the constructor says so in its own words
            concrete = None
        check_observer_memory(distinct, acc_k, M, concrete, dtype)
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
        self.n, self.topologies, self.k = n, G, acc.shape[1]
        # The horizon actually sampled: t_M = M / rate (SPEC §2 rounds T * rate).
        self.T, self.rate, self.M = (M / rate if sampling is None else float(sampling.t[-1])), rate, M
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.accessible = acc if self.batched else acc[0]
        self._request = (propagator, dict(propagator_options))  # for a twin in another dtype
        self.sampling = sampling or Sampling(M, 1.0 / rate, self.k, dtype, self.device, mask, G)
        if sampling is not None:
            self.sampling.h = 1.0 / rate  # the nominal step, as validated
            name = resolve_propagator(propagator, networks)
            if name in ("rk4", "chebyshev"):
                raise ValueError(f"the {name!r} propagator steps a fixed interval h = 1/rate; per-robot "
                                 "or irregular sample times need 'eigh', 'spectral' or 'expm' "
                                 "(propagator='auto' picks the fastest of them)")
        if schedule is not None:
            self.propagator: Propagator = SchedulePropagator(
                schedule, acc, 1.0 / rate, M, dtype, self.device, propagator,
                times=None if sampling is None else sampling.t, **propagator_options)
            self.propagator_entry = self.propagator.name
        else:
            self.propagator_entry = resolve_propagator(propagator, networks)
            if self.propagator_entry in ("rk4", "chebyshev"):
                propagator_options.setdefault("T", self.T)
            self.propagator = make_propagator(
                propagator, networks, acc, 1.0 / rate, dtype, self.device, **propagator_options)
            if sampling is not None:  # its sweeps step the union grid: M steps, not T * rate
                self.propagator.sample_steps = M
        # the registry's entry decides routes (the plan); users read the name they asked for
        self.propagator_name = reported_name(self.propagator_entry)
        self.t = (torch.arange(M + 1, dtype=dtype, device=self.device) / rate if sampling is None
                  else sampling.t)
        # the times the sweeps pass to the propagator: None on the grid t_m = m h
        self._at = None if sampling is None else self.t
        self.weights = self.sampling.weights
        self.cache = ObserverCache()

    # ------------------------------------------------------------------ shapes
    @property
    def network(self) -> Network:
        return self.networks[0]

    @property
    def times(self) -> torch.Tensor:
        """The sample times ``t_m`` (M+1,) in seconds: the grid ``m / rate``, or with per-robot
        times their union (SPEC §13), the rows of ``y``."""
        return self.t

    @property
    def robot_times(self) -> list | None:
        """Each accessible robot's own sample times (k float64 numpy vectors), or None on a grid."""
        return self.sampling.robot_times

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
        two agree to rounding. Plain torch ops either way: autograd differentiates through it.
        With per-robot times only the samples held are read (0 elsewhere, where their weight is
        0): on a modal propagator by one product with their modal rows (:meth:`_sample_rows`)."""
        P = self.propagator
        rows = self._sample_rows()
        if rows is not None:  # per-robot times: the samples held (0 where none)
            G, B = x3.shape[:2]
            out = torch.zeros(G, B, (self.M + 1) * self.k, dtype=x3.dtype, device=x3.device)
            out = out.index_add(2, self.sampling.held_index(x3.device), rows[0].reads(P.encode(x3)))
            return out.reshape(G, B, self.M + 1, self.k)
        y = sweep_reads(P, P.encode(x3), self.M, self._at)
        # per-robot times: the samples held only, as the rows route gives them
        return y if self._at is None else self.sampling.keep(y)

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
        rows = self._sample_rows()
        if rows is not None:  # per-robot times: the samples held
            return rows[0].sums(self.sampling.held_values(r3))
        return sweep_sums(self.propagator, r3, self._unit_weights(), self._at)

    #: Per-robot times on a modal propagator keep the modal rows of every sample held, (G, n_s, N),
    #: up to this many elements (128 MiB in float64); beyond, the union grid's time sums.
    SAMPLE_ROWS_ELEMENTS = 1 << 24

    def _sample_rows(self):
        """``(R, m, a, w)`` for per-robot times on a modal propagator (SPEC §13): the modal rows
        ``R`` (:mod:`torchfield.normal.samples`: ``(C V)_a o exp(-lambda t_m)`` for each sample
        held, robot by robot, robot a at union time m; its Gramian by distinct pair sums where
        that is cheaper) and the weights ``w = W_ma``; None on a grid, for other
        propagators, or where dense rows would not fit in :data:`SAMPLE_ROWS_ELEMENTS` (a
        two-dimensional lattice keeps two small factors instead). The reads, the adjoint, the
        data term and the modal Gramian then cost ~n_s N per field (n_s samples), not the union
        grid's (M+1) k N: each robot's samples, not every robot at every union time."""
        if self._at is None:
            return None
        rows = self.__dict__.get("_rows")
        if rows is None:
            P = self.propagator
            rows = self._rows = False
            if P.modal:
                held = self.sampling.held()  # robot by robot: each robot's run for the Gramian
                with torch.inference_mode(False), torch.no_grad():
                    m, a = (torch.from_numpy(x).to(self.device) for x in held[:2])
                    w = torch.from_numpy(held[2]).to(self.dtype).to(self.device)
                    R = sample_rows(self, m, a, w, self.SAMPLE_ROWS_ELEMENTS, held)
                if R is not None:
                    rows = self._rows = (R, m, a, w)
        return rows or None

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
        rows = self._sample_rows()
        if rows is not None:
            R, w = rows[0], rows[3]  # the samples held only: whatever y holds elsewhere is ignored
            return P.decode(R.sums(self.sampling.held_values(y3) * w))
        if self._at is not None:  # per-robot weights W_ma (SPEC §13): on the series
            return P.decode(sweep_sums(P, self.sampling.weigh(self.sampling.keep(y3)),
                                       self._unit_weights(), self._at))
        return P.decode(sweep_sums(P, self.sampling.keep(y3), self.weights))

    def weighted(self, r3):
        """``W_ma r_ma`` (G, B, M+1, k): the trapezoid weight of each received sample, 0 where
        it was lost (:class:`~torchfield.sampling.Sampling`)."""
        return self.sampling.weigh(r3)

    # The objective, its gradient and the optimisers' quadratic model: torchfield.objective.
    def _objective(self, x3, y3, lam, prior3):
        """``(J, W r)`` of SPEC §3 in residual form (no cancellation near the minimum). With
        per-robot times on the samples' modal rows, J sums over the n_s samples held, not the
        (M+1) k union grid, and ``W r`` is (G, B, n_s) in :meth:`_sample_rows`' order."""
        rows = self._sample_rows()
        if rows is None:
            return objective_mod.residual_objective(self, x3, y3, lam, prior3)
        R, w = rows[0], rows[3]
        r = R.reads(self.propagator.encode(x3)) - self.sampling.held_values(y3)
        wr = r * w
        J = 0.5 * (wr * r).sum(-1)
        if lam:
            J = J + 0.5 * lam * ((x3 - prior3) ** 2).sum(-1)
        return J, wr

    def _gradient(self, x3, y3, lam, prior3):
        return objective_mod.sweep_gradient(self, x3, y3, lam, prior3)

    # ------------------------------------------------------ normal-equations form
    # J is quadratic: J(x) = c + 1/2 x.(G + lam I) x - x.b with b = sum_m w_m Phi^m C^T y_m +
    # lam prior. With G held as a matrix (torchfield.normal), a gradient costs one product
    # with G instead of a forward and an adjoint sweep.
    def normal_equations(self, lam: float = 0.0, form: str = "auto"):
        """``G + lam I`` in the form ``form`` (:func:`torchfield.normal.normal_equations`)."""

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
        """Time series of the accessible robots, (..., M+1, k) (SPEC §2); with per-robot sample
        times, on the union of the times with NaN where a robot has no sample (SPEC §13).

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
        if self.sampling.irregular:  # the union grid's layout: NaN where a robot has no sample
            y = torch.where(self.sampling.mask[0, 0], y, torch.full((), torch.nan, dtype=y.dtype,
                                                                    device=y.device))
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

    @property
    def plan(self) -> Plan:
        """The routes this observer's computations take: propagator, form of G, lam route,
        closed-form time sums (:class:`~torchfield.plan.Plan`, decided once)."""
        plan = self.__dict__.get("_plan")
        if plan is None:
            plan = self.__dict__["_plan"] = Plan.of(self)
        return plan

    def _twin(self, mask=None, **changes) -> Observer:
        """A copy sharing the propagator, with ``mask`` as its received samples and every
        cache that depends on the samples or the batch cleared."""
        new = object.__new__(Observer)
        new.__dict__.update(self.__dict__)
        for name in ("_rhs_memo", "_masked", "_unmasked", "_rows", "_plan"):
            new.__dict__.pop(name, None)
        new.__dict__.update(changes, cache=self.cache.twin(), _twins={})
        if self.sampling.irregular:  # the samples are the times: shared
            new.sampling = self.sampling
        else:
            new.sampling = Sampling(self.M, 1.0 / self.rate, self.k, self.dtype, self.device, mask,
                                    new.topologies)
        return new

    def masked(self, mask) -> Observer:
        """The same observer with only the samples ``mask`` (True = received) counted (SPEC §9).

        ``mask`` is (M+1, k), (B, M+1, k) per field, or (G, B, M+1, k); it replaces any mask
        this observer had. The propagator is shared; forms of G are rebuilt for the new
        samples (recent masks are remembered). Not with per-robot times, whose samples are
        the times given (leave a sample not received out of them)."""
        if self.sampling.irregular:
            raise ValueError("this observer has per-robot sample times: they say which samples "
                             "exist, a mask cannot drop more; build the observer with the times of "
                             "the samples received (SPEC §13)")
        m = as_mask(mask, self.M, self.k, self.topologies)
        key = (tuple(m.shape), hash(m.numpy().tobytes()))
        twins = self.__dict__.setdefault("_masked", {})
        if key not in twins or not torch.equal(twins[key].mask.cpu(), m):
            if len(twins) >= 4:
                twins.pop(next(iter(twins)))
            # shares the full-sampling forms: the preconditioner of its CG
            twins[key] = self._twin(m, _unmasked=self.unmasked())
        return twins[key]

    def unmasked(self) -> Observer:
        """The same observer with every sample received (``self`` when none is lost). With
        per-robot times: the grid observer of the nominal step ``h`` (1/rate) over the same
        horizon, every robot read at every step (the Gramian CG's preconditioner approximates)."""
        if self.mask is None:
            return self
        if "_unmasked" not in self.__dict__:
            if self.sampling.irregular:
                name, options = self._request
                net = self.networks if self.batched else self.networks[0]
                acc = self.propagator.acc.cpu() if self.batched else self.accessible
                M = max(1, sample_count(self.T, self.rate))
                self._unmasked = Observer(net, acc, T=M / self.rate, rate=self.rate, propagator=name,
                                          dtype=self.dtype, device=self.device, **options)
            else:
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
            if self.sampling.irregular:
                twins[dtype] = Observer(net, acc, propagator=name, dtype=dtype, device=self.device,
                                        times=self.sampling.robot_times, **options)
            else:
                twins[dtype] = Observer(net, acc, T=self.M / self.rate, rate=self.rate,
                                        propagator=name, dtype=dtype, device=self.device,
                                        mask=self.mask, **options)
        return twins[dtype]

    def select(self, g: int) -> Observer:
        """The observer of topology ``g`` alone (a single-network observer sharing tensors)."""
        g = range(self.topologies)[g]  # negative indices; IndexError when out of range
        m = self.mask
        return self._twin(None if m is None else m[g:g + 1] if m.shape[0] > 1 else m,
                          networks=[self.networks[g]], batched=False, topologies=1,
                          accessible=self.propagator.acc[g].cpu(), propagator=self.propagator.select(g))

    def __repr__(self):
        nets = ", ".join(n.name for n in self.networks[:3]) + (", ..." if self.topologies > 3 else "")
        if self.sampling.irregular:
            return (f"Observer([{nets}], k={self.k}, per-robot times to T={self.T:g} s "
                    f"({self.sampling.received()} samples, mean interval {1 / self.rate:g} s), "
                    f"M+1={self.M + 1} union times, propagator={self.propagator_name}, "
                    f"dtype={self.dtype}, device={self.device})")
        return (f"Observer([{nets}], k={self.k}, T={self.T:g} s, rate={self.rate:g} Hz, M={self.M}, "
                f"propagator={self.propagator_name}, dtype={self.dtype}, device={self.device})")
