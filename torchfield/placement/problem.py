"""The placement problem, checked (SPEC §8): every argument of
:func:`~torchfield.placement.place_sensors` validated (errors name the argument), the memory
estimated, the constraints checked for feasibility on every network, and the choices that follow
(refinement, certificate, restarts), all before anything is built."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..memory import check_placement_memory
from ..networks import Network
from ..sampling import check_times
from ..schedule import Schedule
from ..validate import check_k, index_list
from ._common import METHODS, _check_criterion, _check_lam, _plane, _samples
from .bayes import _check_bayes
from .constraints import Constraints
from .models import check_reception
from .priors import _positive as _check_positive

#: ``bound="auto"`` computes the relaxation bound up to these N (dopt/aopt, eopt).
_AUTO_BOUND_N = {"dopt": 1000, "aopt": 1000, "eopt": 400}
#: ``restarts="auto"``: this many random restarts of the swap search up to :data:`_AUTO_RESTART_N`.
_AUTO_RESTARTS, _AUTO_RESTART_N = 10, 64


def _check_networks(net) -> tuple[list, bool]:
    if isinstance(net, (Network, Schedule)):
        return [net], False
    if isinstance(net, (list, tuple)):
        if not net:
            raise ValueError("network is an empty list: give at least one network")
        bad = [type(x).__name__ for x in net if not isinstance(x, Network)]
        if bad:
            raise TypeError(f"network must be a torchfield Network, a Schedule (tf.switching) or a "
                            f"list of Networks, got {bad[0]} in the list")
        if len({x.n for x in net}) > 1:
            raise ValueError(f"a topology batch needs networks of the same N, got "
                             f"{sorted({x.n for x in net})}")
        return list(net), True
    raise TypeError(f"network must be a torchfield Network, a Schedule (tf.switching) or a list of "
                    f"Networks, got {type(net).__name__}")


def _check_swarm(nets: list, criterion: str, mask, loss, M: int, times=None):
    """``(scale, reception, per_robot, times)`` of a lossy or switching swarm (SPEC §9, §13):
    ``scale = 1 - loss`` (i.i.d. loss: the expected Gramian), ``reception`` the checked (M+1, N)
    mask or None, ``per_robot`` whether each robot needs its own Gramian (a schedule, a mask or
    per-robot sample times), ``times`` the checked N series of sample times or None."""
    scale = 1.0
    if loss is not None:
        if isinstance(loss, bool) or not isinstance(loss, (int, float, np.integer, np.floating)):
            raise TypeError(f"loss must be a number in [0, 1), got {loss!r}")
        if not 0.0 <= float(loss) < 1.0:
            raise ValueError(f"loss must be in [0, 1) (the fraction of samples lost), got {loss}")
        scale = 1.0 - float(loss)
    schedule = nets[0].switching
    if times is not None and mask is not None:
        raise ValueError("times= (each robot's own sample times, SPEC §13) replaces the grid: "
                         "not with mask= (leave a sample not received out of its robot's times)")
    reception = None if mask is None else check_reception(mask, M, nets[0].n)
    if times is not None:
        times = check_times(times, nets[0].n)
        if not any(len(t) for t in times):
            raise ValueError("times holds no sample time for any robot: nothing would be read")
    per_robot = schedule or reception is not None or times is not None
    if criterion == "trace" and (per_robot or loss is not None):
        raise ValueError("criterion 'trace' is the continuous Gramian of one fixed network with "
                         "every sample; with a schedule, a mask, per-robot times or loss use "
                         "'dopt', 'aopt' or 'eopt' (the sampled Gramian of the samples received, SPEC §9)")
    if per_robot and len(nets) > 1:
        raise ValueError("mask= and times= apply to one network or schedule, not to a topology "
                         "batch: place on each network in turn")
    return scale, reception, per_robot, times



@dataclass
class _Problem:
    """A checked placement problem: the networks (``batched`` for a topology batch), the sampling
    (``M``, ``h``), the regulariser (``lam``, or with noise ``s2 = sigma^2 h`` and a smooth
    ``prior``), the swarm model (``scale``, ``reception``, ``per_robot``), the sets
    (``cand`` sorted, ``fixed``), the search options and one :class:`Constraints` per network."""

    nets: list
    batched: bool
    n: int
    k: int
    criterion: str
    method: str
    T: float
    rate: float
    M: int
    h: float
    lam: float | None
    s2: float | None
    prior: dict | None
    scale: float
    reception: torch.Tensor | None
    per_robot: bool
    cand: list
    fixed: list
    seed: int | None
    lazy: bool
    max_passes: int
    restarts: int
    rank_rtol: float
    refresh: int
    bound: object
    bopts: dict
    cons_all: list
    do_swap: bool
    want_bound: bool
    sigma: float | None
    prior_std: float | None
    loss: float | None
    times: list | None = None

    @property
    def constrained(self) -> bool:
        return self.cons_all[0].active

    @property
    def need_model(self) -> bool:
        """Every criterion but ``trace`` needs the sampled-Gramian model."""
        return self.criterion != "trace"

    @property
    def free(self) -> list[int]:
        """The candidates that are not fixed, in label order."""
        return [c for c in self.cand if c not in set(self.fixed)]


def _check_problem(net, k, criterion, T, rate, lam, method, refine, candidates, fixed, seed, lazy,
                   max_passes, restarts, rank_rtol, refresh, bound, bound_options, sigma,
                   prior_std, prior_length, prior_cov, cost, budget, min_distance, distance,
                   regions, mask, loss, times=None) -> _Problem:
    """The arguments of :func:`~torchfield.placement.place_sensors`, checked in the order of its
    documentation. Raises before building V, K or any
    per-robot factor (:class:`~torchfield.placement.InfeasibleConstraintError` for constraints no
    k-set meets, :class:`~torchfield.memory.MemoryLimitError` for a model that cannot fit)."""
    nets, batched = _check_networks(net)
    n = nets[0].n
    criterion = _check_criterion(criterion)
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {list(METHODS)}")
    if method == "relaxation" and criterion == "trace":
        raise ValueError("method='relaxation' needs a sampled-Gramian criterion ('dopt', 'aopt', "
                         "'eopt'); 'trace' is modular and its greedy top-k is already optimal")
    if refine not in (None, "swap", "auto"):
        raise ValueError(f"unknown refine {refine!r}; choose from 'swap', None or 'auto'")
    T, rate = _check_positive(T, "horizon T (s)"), _check_positive(rate, "sample rate (Hz)")
    lam, s2, prior = _check_bayes(sigma, prior_std, lam, criterion, 1.0 / rate, prior_length,
                                  prior_cov, n)
    if prior is None:
        lam = _check_lam(lam, criterion)
    k = check_k(k, n)
    M, h = _samples(T, rate)
    scale, reception, per_robot, times = _check_swarm(nets, criterion, mask, loss, M, times)
    if times is not None:  # the horizon is the last sample time; T is not used
        T = max(float(t[-1]) for t in times if len(t))
    # before the candidate list and V, K (or the per-robot factors)
    samples = (M + 1 if times is None else max(len(t) for t in times)) if per_robot else None
    check_placement_memory(nets, criterion, candidates, samples=samples)
    cand, fixed = _check_sets(n, k, candidates, fixed)
    restarts, bopts = _check_search_options(n, max_passes, rank_rtol, restarts, refresh, bound,
                                            bound_options)
    # constraints: validated and checked for feasibility on every network before any search
    cons_all = [Constraints(_plane(nt), k, cand, fixed, cost=cost, budget=budget, min_distance=min_distance,
                            distance=distance, regions=regions) for nt in nets]
    constrained = cons_all[0].active
    if lazy is None:
        lazy = False
    if lazy and constrained:
        raise ValueError("lazy=True is not available with constraints (cost/budget, min_distance, "
                         "regions); use the default greedy")
    do_swap = (refine == "swap" or (refine == "auto" and method in ("greedy", "relaxation"))) and (
        criterion != "trace" or constrained)
    want_bound = bound is True or (bound == "auto" and (criterion == "trace"
                                                        or n <= _AUTO_BOUND_N[criterion]))
    return _Problem(nets, batched, n, k, criterion, method, T, rate, M, h, lam, s2, prior, scale,
                    reception, per_robot, cand, fixed, seed, lazy, max_passes, restarts, rank_rtol,
                    refresh, bound, bopts, cons_all, do_swap, want_bound, sigma, prior_std, loss,
                    times=times)


def _check_sets(n: int, k: int, candidates, fixed) -> tuple[list[int], list[int]]:
    """``(cand, fixed)``: the candidates (all robots by default), sorted, and the fixed robots,
    which must be candidates and at most k."""
    cand = list(range(n)) if candidates is None else index_list(candidates, n, "candidates")
    if not cand:
        raise ValueError("candidates is empty: give at least k robots")
    if k > len(cand):
        raise ValueError(f"k={k} exceeds the number of candidates ({len(cand)})")
    fixed = [] if fixed is None else index_list(fixed, n, "fixed")
    if len(fixed) > k:
        raise ValueError(f"fixed has {len(fixed)} robots, more than k={k}")
    missing = sorted(set(fixed) - set(cand))
    if missing:
        raise ValueError(f"fixed robots {missing[:10]} are not among the candidates")
    return sorted(cand), fixed


def _check_search_options(n: int, max_passes, rank_rtol, restarts, refresh, bound,
                          bound_options) -> tuple[int, dict]:
    """Checks the options of the search; returns the number of restarts (``"auto"`` resolved)
    and the relaxation solver's options."""
    if isinstance(max_passes, bool) or not isinstance(max_passes, int) or max_passes < 0:
        raise ValueError(f"max_passes must be an integer >= 0, got {max_passes!r}")
    if not (isinstance(rank_rtol, float) and 0 <= rank_rtol < 1e-6):
        raise ValueError(f"rank_rtol must be a float in [0, 1e-6), got {rank_rtol!r}")
    if restarts == "auto":
        restarts = _AUTO_RESTARTS if n <= _AUTO_RESTART_N else 0
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ValueError(f"restarts must be an integer >= 0 or 'auto', got {restarts!r}")
    if isinstance(refresh, bool) or not isinstance(refresh, int) or refresh < 0:
        raise ValueError(f"refresh must be an integer >= 0, got {refresh!r}")
    if bound not in (True, False, "auto"):
        raise ValueError(f"bound must be True, False or 'auto', got {bound!r}")
    bopts = {"max_iter": 200, "tol": 1e-6, "time_limit": 300.0 if bound is True else 60.0}
    if bound_options:
        unknown = sorted(set(bound_options) - set(bopts))
        if unknown:
            raise ValueError(f"unknown bound_options {unknown}; choose from {sorted(bopts)}")
        bopts.update(bound_options)
    return restarts, bopts
