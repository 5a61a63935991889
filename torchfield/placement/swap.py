"""The exchange (swap) refinement of placement, from the greedy's set and from random restarts.

``refine="swap"``: exchange passes. For each chosen robot in turn, the best replacement among
the unchosen candidates is found; a swap is made when it improves the criterion (checked by
an exact dense evaluation), and passes repeat until a whole pass makes no swap. The result
is a local optimum under single exchanges.

With restarts, the search also runs from random (feasible) sets and keeps the best local
optimum, stopping early when the relaxation's bound proves the current set optimal.
"""

from __future__ import annotations

import math

import torch

from ._common import _F64, CRITERIA
from .greedy import _eopt_scores
from .models import _Model
from .priors import _reg


def _swap_values(model: _Model, S: list[int], i: int, others: list[int], criterion: str,
                 lam: float) -> torch.Tensor:
    """Criterion of ``S - {i} + {j}`` for every ``j`` in ``others`` (float64, (len(others),))."""
    n = model.n
    rest = [s for s in S if s != i]
    base = (model.gram(rest) if rest else torch.zeros(n, n, dtype=_F64)) + _reg(lam, n)
    if criterion == "eopt":
        return _eopt_scores(model, base, others)
    R, info = torch.linalg.cholesky_ex(base)
    if int(info) != 0:
        raise FloatingPointError("G_S + lam I is not positive definite to rounding; increase lam")
    Y = torch.cholesky_inverse(R)
    g, _ = model.gains(Y, others, criterion)
    if criterion == "dopt":
        return 2.0 * R.diagonal().log().sum() + g
    return Y.diagonal().sum() - g


def _swap_refine(model: _Model, S: list[int], cand: list[int], fixed: list[int], criterion: str,
                 lam: float, max_passes: int, cons=None):
    """Exchange passes until no single swap improves. Returns (S, value, swaps, passes)."""
    maximise = CRITERIA[criterion]
    S = list(S)
    value = float(model.values(torch.as_tensor([S]), criterion, lam)[0])
    fixed_set = set(fixed)
    swaps = passes = 0
    while passes < max_passes:
        passes += 1
        changed = False
        for pos in range(len(S)):
            i = S[pos]
            if i in fixed_set:
                continue
            inside = set(S)
            others = [c for c in cand if c not in inside]
            if not others:
                return S, value, swaps, passes
            if cons is not None and cons.active:
                ok = cons.swap_mask(S, i, others)
                others = [c for c, o in zip(others, ok.tolist()) if o]
                if not others:
                    continue
            vals = _swap_values(model, S, i, others, criterion, lam)
            b = int(torch.argmax(vals) if maximise else torch.argmin(vals))
            tol = 1e-12 * max(1.0, abs(value))
            if (float(vals[b]) - value if maximise else value - float(vals[b])) <= tol:
                continue
            trial = S[:pos] + [others[b]] + S[pos + 1:]
            exact = float(model.values(torch.as_tensor([trial]), criterion, lam)[0])
            if (exact - value if maximise else value - exact) > tol:
                S, value = trial, exact
                swaps += 1
                changed = True
        if not changed:
            break
    return S, value, swaps, passes



def _certified(bound: float, value: float, criterion: str) -> bool:
    """The bound shows ``value`` optimal (to 1e-9 relative)."""
    if not math.isfinite(bound):
        return False
    return abs(bound - value) <= 1e-9 * max(1.0, abs(value))


def _swap_search(model: _Model, order: list[int], cand: list[int], fixed: list[int], k: int,
                 criterion: str, lam, max_passes: int, cons, constrained: bool, restarts: int,
                 seed: int | None, rel):
    """Exchange passes from ``order``, then from ``restarts`` random (feasible) sets seeded by
    ``seed`` (0 by default), keeping the best local optimum; stops early when the relaxation
    ``rel`` proves the current set optimal. Returns (order, value, swaps, passes, starts) with
    ``starts`` the value each search reached (the first search's first)."""
    order, value, swaps, passes = _swap_refine(model, order, cand, fixed, criterion, lam,
                                               max_passes, cons)
    starts = [value]
    if not restarts:
        return order, value, swaps, passes, starts
    free = [c for c in cand if c not in set(fixed)]
    rgen = torch.Generator().manual_seed(0 if seed is None else int(seed))
    better = max if CRITERIA[criterion] else min
    for _ in range(restarts):
        if rel is not None and _certified(rel.bound, value, criterion):
            break  # the bound proves the current set optimal
        perm = torch.randperm(len(free), generator=rgen).tolist()
        start = (cons.complete(list(fixed), [free[p] for p in perm]) if constrained
                 else list(fixed) + [free[p] for p in perm[: k - len(fixed)]])
        if start is None:
            continue
        o2, v2, s2_, p2 = _swap_refine(model, start, cand, fixed, criterion, lam, max_passes, cons)
        starts.append(v2)
        swaps, passes = swaps + s2_, passes + p2
        if better(v2, value) == v2 and v2 != value:
            order, value = o2, v2
    return order, value, swaps, passes, starts
