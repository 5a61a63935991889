"""Choosing which robots to read: sensor placement on the sampled Gramian (SPEC §8).

:func:`place_sensors` picks ``k`` accessible robots that optimise one of four criteria
(SPEC §8) and returns a :class:`Placement`; :func:`placement_criterion` evaluates a criterion
exactly on given sets.

Criteria (``lam`` is the Tikhonov weight of SPEC §3; ``G_S`` the *sampled* Gramian of SPEC §3,
trapezoid weights on ``t_m = m / rate``, ``m = 0..M``, ``M = round(T * rate)``):

``dopt``   maximise ``log det(G_S + lam I)``;
``aopt``   minimise ``tr (G_S + lam I)^-1`` (the posterior's total variance, SPEC §7, up to
           ``sigma^2 h``);
``eopt``   maximise ``lambda_min(G_S + lam I)``;
``trace``  maximise ``tr W_O(S)``, the *continuous* Gramian of SPEC §4 (the paper's degree of
           observability); modular, so the top-k of
           :func:`~torchfield.observability.gramian_diagonal` is optimal (``O(N log N)`` on
           chains and grids).

Certificates (``bound=``): every result carries ``bound`` and ``gap = |bound - value|`` from the
convex relaxation of :mod:`torchfield.placement.relaxation` (Joshi & Boyd 2009), rigorous
whenever its solver stops; ``method="relaxation"`` rounds the relaxed weights to the k largest.
Constraints (``cost``/``budget``, ``min_distance``, ``regions``) are validated and checked for
feasibility before any search (:mod:`torchfield.placement.constraints`); the greedy adds only
robots after which they can still be met, and the swaps keep them. ``sigma``/``prior_std``
place by the Bayesian criteria of SPEC §7 (``lam = sigma^2 h / prior_std^2``); with
``prior_length`` (a squared-exponential prior on the positions) or ``prior_cov`` the white prior
becomes a prior covariance ``C`` and ``lam I`` the matrix ``Lam = sigma^2 h C^-1`` everywhere
(SPEC §8, smooth priors; :mod:`torchfield.placement.priors`): the greedy starts from
``Y = C / (sigma^2 h)`` and every candidate's gain matrices are formed once (``O(N^3 r)``).
``restarts="auto"`` (default) runs 10 random restarts of the swap search for N <= 64.

The steps live in their own modules: :mod:`.problem` (the checks of the arguments),
:mod:`.greedy`, :mod:`.swap`, :mod:`.baselines`, :mod:`.relaxation` (the certificate),
:mod:`.search` (one network's search and its result), :mod:`.bayes` (the Bayesian criteria).
"""

from __future__ import annotations

import functools
import time

import torch

from ..memory import check_placement_memory
from ..networks import Network
from ..observability import gramian_diagonal
from ..schedule import Schedule
from ..timekernel import sampled_kernel
from ..validate import index_list, renamed_keyword
from ._common import (
    _F64,
    CRITERIA,
    METHODS,
    _check_criterion,
    _check_lam,
    _plane,
    _samples,
)
from .bayes import _bayes_value, _check_bayes, _make_prior
from .models import _modal_bases, _RobotGrams, criterion_values, modal_set_grams
from .priors import _positive as _check_positive
from .problem import _check_problem, _check_swarm
from .relaxation import Relaxation
from .result import Placement
from .search import _place_one

__all__ = ["CRITERIA", "METHODS", "Placement", "place_sensors", "placement_criterion",
           "relaxation_bound"]

#: Problems up to this many robots run on one intra-op thread: their products are tiny, and on
#: a loaded machine thread hand-offs cost more than they save (measured 15x on grid(4x4)).
_ONE_THREAD_N = 256


def _one_thread_for_small(fn):
    @functools.wraps(fn)
    def wrapper(network, *args, **kwargs):
        first = network[0] if isinstance(network, (list, tuple)) and network else network
        small = isinstance(getattr(first, "n", None), int) and first.n <= _ONE_THREAD_N
        before = torch.get_num_threads()
        if not small or before == 1:
            return fn(network, *args, **kwargs)
        torch.set_num_threads(1)
        try:
            return fn(network, *args, **kwargs)
        finally:
            torch.set_num_threads(before)

    return wrapper



@renamed_keyword("net", "network")
@_one_thread_for_small
def placement_criterion(network: Network, accessible, criterion: str = "dopt", T: float = 50.0,
                        rate: float = 10.0, lam: float | None = None, sigma: float | None = None,
                        prior_std: float | None = None, prior_length: float | None = None,
                        prior_cov=None, mask=None, loss: float | None = None,
                        times=None) -> torch.Tensor:
    """The criterion of SPEC §8 on one set (k,) or a batch of sets (B, k) of accessible robots.

    Exact and dense (float64, the untruncated time kernel): ``log det(G_S + lam I)``,
    ``tr (G_S + lam I)^-1`` (1/s), ``lambda_min(G_S + lam I)`` (s) with the sampled Gramian of
    SPEC §3, or ``tr W_O(S)`` (s), the continuous Gramian of SPEC §4. ``lam`` defaults to 1e-6.
    With ``sigma`` (noise std per sample, field units) the Bayesian forms of SPEC §7 with prior
    std ``prior_std``: ``log det(G_S / s2 + I / prior_std^2)``, the total posterior variance
    ``tr (G_S / s2 + I / prior_std^2)^-1`` (field units squared), ``lambda_min`` of it;
    ``s2 = sigma^2 / rate``. With ``prior_length`` or ``prior_cov`` the prior covariance ``C``
    replaces ``prior_std^2 I`` (SPEC §8, smooth priors): ``log det(G_S / s2 + C^-1)``,
    ``tr (G_S / s2 + C^-1)^-1`` (the expected squared error of the posterior mean), and
    ``lambda_min(G_S / s2 + C^-1)``. Returns a 0-d tensor for one set, (B,) for a batch.
    ``O(B N^3)`` time, ``~4 N^2`` float64 memory, checked before anything is built
    (:class:`~torchfield.memory.MemoryLimitError` with the byte estimate).

    Parameters
    ----------
    network : Network or Schedule
        The communication network, or links that switch (:func:`~torchfield.switching`).
    accessible : index list (k,) or (B, k)
        One set of accessible robots, or a batch of sets of the same size.
    criterion : str
        ``"dopt"`` (default), ``"aopt"``, ``"eopt"`` or ``"trace"``.
    T, rate : float
        Horizon (s) and sample rate (Hz).
    lam : float, optional
        Tikhonov weight (default 1e-6); not with ``sigma``.
    sigma : float, optional
        Noise standard deviation per sample (field units): the Bayesian forms.
    prior_std : float, optional
        Prior standard deviation of the field (field units, default 1); needs ``sigma``.
    prior_length : float, optional
        With ``sigma``: the squared-exponential prior of correlation length ``prior_length``
        (position units) and standard deviation ``prior_std``
        (:func:`~torchfield.placement.prior_covariance`).
    prior_cov : (N, N) array, optional
        With ``sigma``: the prior covariance itself (symmetric positive definite, field units
        squared); not with ``prior_std`` or ``prior_length``.
    mask : (M+1, N) bool, optional
        The samples each robot's link would deliver (True = received, SPEC §9): a set's
        Gramian sums its robots' received samples only.
    loss : float, optional
        Fraction of samples lost i.i.d.: the criterion of the expected Gramian
        ``(1 - loss) G_S`` (SPEC §9).
    times : list of N 1-D arrays, optional
        Each robot's own sample times in seconds (SPEC §13), in place of the grid ``T``,
        ``rate``: a set's Gramian sums its robots' samples with their own trapezoid weights
        (on one network or a schedule; not with ``mask``).

    Returns
    -------
    Tensor
        float64, 0-d for one set, (B,) for a batch.

    Raises
    ------
    TypeError
        If an argument has the wrong type (e.g. ``network`` not a :class:`~torchfield.Network`).
    ValueError
        On bad input (criterion, robots, lam, T, rate, sigma, the prior; ``lam`` and ``sigma``
        together; a prior without ``sigma``).
    MemoryLimitError
        If the dense model would not fit in memory.

    Examples
    --------
    >>> import torchfield as tf
    >>> crit = tf.placement_criterion(tf.chain(10), [[0, 9], [3, 6]], T=5.0)
    >>> crit.shape, [round(v, 1) for v in crit.tolist()]
    (torch.Size([2]), [-54.6, -54.2])
    """
    if not isinstance(network, (Network, Schedule)):
        raise TypeError(f"network must be a torchfield Network or a Schedule (tf.switching), got "
                        f"{type(network).__name__}")
    criterion = _check_criterion(criterion)
    T, rate = _check_positive(T, "horizon T (s)"), _check_positive(rate, "sample rate (Hz)")
    lam, s2, prior = _check_bayes(sigma, prior_std, lam, criterion, 1.0 / rate, prior_length,
                                  prior_cov, network.n)
    if prior is None:
        lam = _check_lam(lam, criterion)
    M, h = _samples(T, rate)
    scale, reception, per_robot, times = _check_swarm([network], criterion, mask, loss, M, times)
    samples = (M + 1 if times is None else max(len(t) for t in times)) if per_robot else None
    check_placement_memory([network], criterion, candidates=(), samples=samples)  # before V and K
    t = torch.as_tensor(accessible)
    single = t.dim() == 1
    sets = t.reshape(1, -1) if single else t
    if sets.dim() != 2 or sets.shape[1] < 1:
        raise ValueError(f"accessible must be (k,) or (B, k) robot indices, got shape {tuple(t.shape)}")
    for row in sets:
        index_list(row, network.n, "accessible")
    sets = sets.long()
    if criterion == "trace":
        out = gramian_diagonal(network, T)[sets].sum(-1)
    else:
        if per_robot:  # every robot's exact Gramian from its own series
            set_grams, basis = _RobotGrams(network, M, h, reception, scale, times).set_grams, None
        else:
            lamv, V = _modal_bases([network])
            basis = V[0]
            set_grams = functools.partial(modal_set_grams, basis,
                                          sampled_kernel(lamv[0], lamv[0], M, h) * scale)
        if prior is not None:
            lam = _make_prior(prior, s2, _plane(network),
                              torch.eye(network.n, dtype=_F64) if basis is None else basis)
        out = _bayes_value(criterion_values(set_grams, sets, network.n, criterion, lam), criterion,
                           s2, network.n)
    return out[0] if single else out



@renamed_keyword("net", "network")
@_one_thread_for_small
def place_sensors(network, k: int, criterion: str = "dopt", T: float = 50.0, rate: float = 10.0,
                  lam: float | None = None, method: str = "greedy", refine: str | None = "auto",
                  candidates=None, fixed=None, seed: int | None = None, lazy: bool | None = None,
                  max_passes: int = 50, restarts="auto", rank_rtol: float = 1e-15,
                  refresh: int = 0, bound="auto", bound_options: dict | None = None,
                  sigma: float | None = None, prior_std: float | None = None,
                  prior_length: float | None = None, prior_cov=None, cost=None, budget=None,
                  min_distance=None, distance: str = "euclidean", regions=None, mask=None,
                  loss: float | None = None, times=None):
    """Choose ``k`` accessible robots that optimise ``criterion`` (SPEC §8), with a certificate.

    Parameters
    ----------
    network : Network, a list of networks with the same N (a topology batch: one result each;
        their eigendecompositions and time kernels are computed together), or a
        :class:`~torchfield.schedule.Schedule` (switching links, SPEC §9).
    k : number of robots to read, ``1 <= k <= len(candidates)`` (``fixed`` counts in k).
    criterion : ``"dopt"`` (default), ``"aopt"``, ``"eopt"`` (sampled Gramian G of SPEC §3) or
        ``"trace"`` (continuous W_O of SPEC §4). See the module docstring.
    T, rate : horizon (s) and sample rate (Hz): samples ``t_m = m / rate``, ``m = 0..round(T rate)``.
    lam : Tikhonov weight (>= 0, finite; > 0 for dopt and aopt); default 1e-6, or with ``sigma``
        the Bayesian ``sigma^2 h / prior_std^2`` (then ``lam`` must not be given).
    method : ``"greedy"`` (default), ``"relaxation"`` (the relaxed weights rounded to the k
        largest, Joshi & Boyd 2009), or a baseline ``"first"``, ``"random"``, ``"spread"``.
    refine : ``"swap"`` (exchange passes to a local optimum), ``None``, or ``"auto"`` (default):
        swap after the greedy and the relaxation, nothing after a baseline. ``trace`` is never
        refined without constraints (top-k is already optimal).
    candidates : robots that may be chosen (default: all); ``fixed``: robots that are always
        read (must be candidates; counted in k).
    seed : seed of ``method="random"`` and of the restarts (default: drawn / 0).
    lazy : lazy greedy (a priority queue of stale gains) instead of the default, which keeps
        every gain current by rank-r updates. Exact for dopt (submodular); for aopt a heuristic.
        Not used by eopt and trace, nor with constraints.
    max_passes : most exchange passes of the swap refinement.
    restarts : with swap refinement, also run it from this many random (feasible) sets, seeded
        by ``seed``, and keep the best local optimum (``info["starts"]``: the value each start
        reached, the first search's first). ``"auto"`` (default): 10 for N <= 64, else 0.
    rank_rtol : eigenvalues of the time kernel K below ``rank_rtol * max`` are dropped.
    refresh : recompute ``(G_S + lam I)^-1`` exactly every ``refresh`` greedy steps (0: never;
        the Woodbury updates are kept symmetric, and ``value`` is exact regardless).
    bound : compute the certificate (``Placement.bound``, ``.gap``) from the convex relaxation:
        ``True``, ``False``, or ``"auto"`` (default: for N <= 1000 for dopt/aopt, N <= 400 for
        eopt; ``trace`` always). ``bound_options``: ``max_iter`` (200), ``tol`` (1e-6),
        ``time_limit`` (300 s with ``bound=True``, 60 s with ``"auto"``) of the relaxation
        solver; the bound is rigorous however it stops.
    sigma, prior_std : noise standard deviation per sample and prior standard deviation of the
        field (both in field units; ``prior_std`` default 1, and only with ``sigma``): place by
        the Bayesian criteria of SPEC §7 on the posterior precision
        ``G_S / (sigma^2 h) + I / prior_std^2`` (``h = 1/rate``): ``value`` and ``bound`` are
        then ``log det`` of it (dopt), the total posterior variance (aopt, field units squared)
        or its smallest eigenvalue (eopt). Reconstruct with ``lam = sigma^2 h / prior_std^2``.
    prior_length : with ``sigma``, a smooth prior instead of the white one (SPEC §8, smooth
        priors): the squared-exponential covariance ``C`` of correlation length
        ``prior_length`` (the units of ``network.positions``, the unit square) and standard
        deviation ``prior_std`` (:func:`~torchfield.placement.prior_covariance`); the posterior
        precision is ``G_S / (sigma^2 h) + C^-1``. With ``criterion="aopt"`` the value is the
        expected squared error ``E ||x_hat - x0||^2`` of the posterior mean ``x_hat`` with that
        prior, which is the reconstruction to use (docs/placement.md). ``lam`` is then ``nan``.
    prior_cov : with ``sigma``, the prior covariance ``C`` itself, (N, N) symmetric positive
        definite in field units squared (shared by a topology batch); not with ``prior_std``
        or ``prior_length``.
    cost, budget : cost per robot (N,), >= 0, and the most the chosen set may cost (fixed
        included; without ``cost`` each robot costs 1).
    min_distance, distance : every two chosen robots at least this far apart, Euclidean in the
        unit square (``distance="euclidean"``) or in graph hops (``"hops"``).
    regions : ``[(robots, count), ...]``, disjoint; exactly ``count`` chosen in each.
    mask : (M+1, N) bool, the samples each robot's link would deliver (True = received; e.g. a
        battery that dies at ``t_j``): robot i's Gramian sums only its received samples
        (SPEC §9). With a schedule or a mask every robot's Gramian comes from its own series
        (:mod:`torchfield.placement.models`, ``O(N^4)``: N up to a few hundred).
    loss : fraction of samples lost at random, i.i.d. (SPEC §9): placement on the expected
        Gramian ``E[G_S] = (1 - loss) G_S`` (with ``mask``, of the received samples). For D
        (A) this maximises an upper (minimises a lower) bound on the expected criterion
        (Jensen: ``log det`` concave, ``tr (.)^-1`` convex in G).
    times : list of N 1-D arrays, each robot's own sample times in seconds (SPEC §13), in place
        of the grid: robot i's Gramian sums its own samples with its own trapezoid weights
        (the per-robot model, as ``mask``; on one network or a schedule, not with ``mask``).
        ``T`` is then unused; ``rate`` still gives the ``h``
        of ``s2 = sigma^2 h`` in the Bayesian criteria.

    With a schedule, ``min_distance`` and ``prior_length`` use the positions at t = 0 and
    ``distance="hops"`` the union graph's hops.

    Returns
    -------
    :class:`Placement` (a list of them for a list of networks).

    Raises
    ------
    TypeError / ValueError naming the argument for bad input (k, candidates, fixed,
    criterion, method, refine, lam, T, rate, sigma, prior_std, prior_length, prior_cov, the
    constraints);
    :class:`~torchfield.placement.InfeasibleConstraintError` (a ValueError) when no k-set meets
    a constraint, before any search; :class:`~torchfield.memory.MemoryLimitError` when the
    dense model cannot fit.

    Examples
    --------
    >>> import torchfield as tf
    >>> p = tf.place_sensors(tf.chain(10), 2, T=5.0)
    >>> p.accessible.tolist(), p.k, round(p.value, 2), bool(p.gap >= 0)
    ([3, 6], 2, -54.2, True)
    """
    prob = _check_problem(network, k, criterion, T, rate, lam, method, refine, candidates, fixed, seed,
                          lazy, max_passes, restarts, rank_rtol, refresh, bound, bound_options,
                          sigma, prior_std, prior_length, prior_cov, cost, budget, min_distance,
                          distance, regions, mask, loss, times)
    t0 = time.perf_counter()
    modal = None
    if prob.need_model and not prob.per_robot:
        lamv, V = _modal_bases(prob.nets)
        modal = (lamv, V, sampled_kernel(lamv, lamv, prob.M, prob.h))  # K: (G, N, N)
    gen = None
    if method == "random":
        gen = torch.Generator()
        gen.manual_seed(int(seed) if seed is not None else int(torch.randint(0, 2**62, (1,))))
    results = []
    for g in range(len(prob.nets)):
        p, t0 = _place_one(prob, g, None if modal is None else tuple(m[g] for m in modal), gen, t0)
        results.append(p)
    return results if prob.batched else results[0]


@renamed_keyword("net", "network")
def relaxation_bound(network, k: int, criterion: str = "dopt", T: float = 50.0, rate: float = 10.0,
                     lam: float = 1e-6, candidates=None, fixed=None, max_iter: int = 200,
                     tol: float = 1e-6, time_limit: float = 300.0) -> Relaxation:
    """Bound on the best k-set of robots for ``criterion`` from the convex relaxation (SPEC §8).

    Parameters
    ----------
    network : a torchfield Network (N robots).
    k : number of robots read (``fixed`` included).
    criterion : ``"dopt"`` (upper bound on the best ``log det(G_S + lam I)``), ``"aopt"``
        (lower bound on the best ``tr (G_S + lam I)^-1``, 1/s), ``"eopt"`` (upper bound on the
        best ``lambda_min(G_S + lam I)``, s).
    T, rate, lam : horizon (s), sample rate (Hz), Tikhonov weight (SPEC §3).
    candidates, fixed : as in :func:`~torchfield.placement.place_sensors`.
    max_iter, tol, time_limit : solver limits (iterations, relative gap between bound and
        relaxed value, seconds). The bound is rigorous whenever the solver stops.

    Returns
    -------
    :class:`Relaxation` (``z`` the relaxed weights (N,), ``bound``, ``relaxed``).
    """
    p = place_sensors(network, k, criterion=criterion, T=T, rate=rate, lam=lam, method="relaxation",
                      refine=None, candidates=candidates, fixed=fixed, bound=True,
                      bound_options={"max_iter": max_iter, "tol": tol, "time_limit": time_limit})
    return p.info["relaxation"]
