"""One network's placement (SPEC §8): its model and regulariser, the relaxation, the selection
by the chosen method, the swap refinement, the certificate and the :class:`Placement`."""

from __future__ import annotations

import math
import time

import torch

from ..observability import gramian_diagonal
from ._common import _F64, _plane
from .baselines import _baseline
from .bayes import _bayes_value, _make_prior
from .greedy import (
    _admissible_greedy,
    _greedy_eopt,
    _greedy_incremental,
    _greedy_lowrank,
    _greedy_trace,
)
from .models import _FactorModel, _Model, _RobotGrams
from .problem import _AUTO_BOUND_N, _Problem
from .relaxation import _poly_from, _relax
from .result import Placement
from .swap import _swap_search


def _place_one(prob: _Problem, g: int, modal, gen, t0: float) -> tuple[Placement, float]:
    """The placement on network ``g`` of ``prob``; ``modal`` its ``(lam, V, K)`` (None for the
    per-robot model and for ``trace``), ``gen`` the generator of ``method="random"``, ``t0`` the
    time its work began. Returns the :class:`Placement` and the time it was finished."""
    nt, cons, criterion = prob.nets[g], prob.cons_all[g], prob.criterion
    model, reg = _model_for(prob, nt, modal)
    poly = _poly_from(prob.n, prob.k, prob.cand, prob.fixed, cons.regions, cons.cost, cons.budget)
    rel, tb = None, 0.0
    if prob.need_model and (prob.want_bound or prob.method == "relaxation"):
        tb0 = time.perf_counter()
        rel = _relax(model, criterion, reg, poly, **prob.bopts)
        tb = time.perf_counter() - tb0
    order, history, evaluations = _select(prob, nt, model, reg, rel, cons, gen)
    swaps = passes = 0
    starts = []
    if prob.do_swap and criterion != "trace":
        order, value, swaps, passes, starts = _swap_search(
            model, order, prob.cand, prob.fixed, prob.k, criterion, reg, prob.max_passes, cons,
            prob.constrained, prob.restarts, prob.seed, rel)
    elif criterion == "trace":
        value = float(gramian_diagonal(nt, prob.T)[torch.as_tensor(order)].sum())
    else:
        value = float(model.values(torch.as_tensor([order]), criterion, reg)[0])
    bval, bound_reason = _certificate(prob, nt, poly, rel, cons)
    s2, n = prob.s2, prob.n
    value_b = _bayes_value(value, criterion, s2, n)
    bval_b = _bayes_value(bval, criterion, s2, n) if math.isfinite(bval) else bval
    gap = abs(bval_b - value_b) if math.isfinite(bval_b) else math.nan
    hist = torch.as_tensor(history, dtype=_F64)
    if s2 is not None and criterion != "trace":
        hist = torch.as_tensor([_bayes_value(v, criterion, s2, n) for v in history], dtype=_F64)
    info = _info(prob, cons, reg, rel, tb, starts, bound_reason)
    acc = torch.sort(torch.as_tensor(order, dtype=torch.long)).values
    t1 = time.perf_counter()
    return Placement(
        accessible=acc, value=value_b, criterion=criterion, method=prob.method,
        refine="swap" if prob.do_swap else None, order=torch.as_tensor(order, dtype=torch.long),
        history=hist, seconds=t1 - t0, swaps=swaps, passes=passes, evaluations=evaluations,
        rank=model.r if model else 0, truncation=model.truncation if model else 0.0,
        lam=prob.lam if prob.prior is None else math.nan, T=prob.T, rate=prob.rate,
        network=nt.name, bound=bval_b, gap=gap, info=info), t1


def _model_for(prob: _Problem, nt, modal):
    """``(model, reg)``: the sampled-Gramian model of network ``nt`` (None for ``trace``) and the
    regulariser, ``lam`` or a smooth prior's ``Lam = s2 C^-1`` in the model's coordinates."""
    model = None
    if prob.need_model and prob.per_robot:
        model = _FactorModel(_RobotGrams(nt, prob.M, prob.h, prob.reception, prob.scale, prob.times),
                             prob.rank_rtol)
    elif prob.need_model:
        lam_g, V_g, K_g = modal
        model = _Model(lam_g, V_g, K_g, prob.rank_rtol, nt, prob.M, prob.h, prob.scale)
    basis = (torch.eye(prob.n, dtype=_F64) if prob.per_robot
             else (modal[1] if prob.need_model else None))
    reg = prob.lam if prob.prior is None else _make_prior(prob.prior, prob.s2, _plane(nt), basis)
    return model, reg


def _select(prob: _Problem, nt, model, reg, rel, cons, gen):
    """The set chosen by ``prob.method`` before any swap: (order, history, evaluations). A
    baseline that breaks a constraint keeps its robots in its order while admissible."""
    k, cand, fixed, criterion, method = prob.k, prob.cand, prob.fixed, prob.criterion, prob.method
    free = prob.free
    history, evaluations = [], 0
    if method == "greedy" and criterion == "trace":
        order, history, evaluations = _greedy_trace(gramian_diagonal(nt, prob.T), k, fixed, free,
                                                    cons, prob.constrained)
    elif method == "greedy" and criterion == "eopt":
        order, history, evaluations = _greedy_eopt(model, k, reg, cand, fixed, cons)
    elif method == "greedy" and not prob.lazy and not prob.refresh and model.incremental:
        order, history, evaluations = _greedy_incremental(model, k, reg, criterion, cand, fixed,
                                                          cons)
    elif method == "greedy":
        order, history, evaluations = _greedy_lowrank(model, k, reg, criterion, cand, fixed,
                                                      prob.lazy, prob.refresh, cons)
    elif method == "relaxation":
        zf = rel.z[torch.as_tensor(free, dtype=torch.long)] if free else torch.zeros(0)
        by_z = [free[q] for q in torch.argsort(-zf, stable=True).tolist()]
        order = (_admissible_greedy(cons, fixed, by_z) if prob.constrained
                 else list(fixed) + by_z[: k - len(fixed)])
    else:
        order = _baseline(method, nt, k, cand, fixed, free, gen)
    if prob.constrained and not cons.satisfied(order):
        order = _admissible_greedy(cons, fixed, list(order) + free)
    return order, history, evaluations


def _certificate(prob: _Problem, nt, poly, rel, cons) -> tuple[float, str]:
    """``(bound, reason)``: the relaxation's bound (for ``trace`` the linear programme over the
    polytope), or ``nan`` and why it was not computed; the reason also warns where the bound
    drops ``min_distance``."""
    criterion, bound_reason = prob.criterion, ""
    if criterion == "trace":
        d = gramian_diagonal(nt, prob.T)
        bval = poly.lin_max(d) * (1 + 1e-12) if prob.want_bound else math.nan
        bound_reason = "" if prob.want_bound else "not requested (bound=False)"
    elif rel is not None and prob.want_bound:
        bval = rel.bound
    else:
        bval = math.nan
        bound_reason = ("not requested (bound=False)" if prob.bound is False else
                        f"not computed by default above N = {_AUTO_BOUND_N[criterion]} "
                        f"(each relaxation iteration costs ~{1.3 * prob.n**3 / 1e9:.0f} GFLOP); "
                        "pass bound=True")
    if prob.want_bound and cons.conflict is not None:
        bound_reason = ("the bound relaxes min_distance (dropped from the relaxation), so it "
                        "may be loose")
    return bval, bound_reason


def _info(prob: _Problem, cons, reg, rel, tb: float, starts: list, bound_reason: str) -> dict:
    """``Placement.info`` (its keys are documented there)."""
    criterion, s2, n = prob.criterion, prob.s2, prob.n
    info = {"starts": [_bayes_value(v, criterion, s2, n) for v in starts]} if starts else {}
    if rel is not None:
        info["relaxation"] = rel
        info["relaxed"] = _bayes_value(rel.relaxed, criterion, s2, n)
        info["bound_seconds"] = tb
        info["bound_iterations"] = rel.iterations
        info["bound_converged"] = rel.converged
    if bound_reason:
        info["bound_reason"] = bound_reason
    if s2 is not None:
        info["bayesian"] = ({"sigma": float(prob.sigma), "prior_std": float(prob.prior_std or 1.0),
                             "s2": s2, "prior": "white"} if prob.prior is None
                            else {"sigma": float(prob.sigma), "s2": s2, "prior_std": None,
                                  **reg.info})
    if prob.constrained:
        info["constraints"] = cons.names()
    if prob.need_model:
        info["model"] = "per-robot" if prob.per_robot else "modal"
    if prob.loss is not None:
        info["loss"] = float(prob.loss)
    return info
