"""The convex relaxation of sensor selection and the rigorous bound it gives (SPEC §8).

Joshi & Boyd ("Sensor selection via convex optimization", IEEE TSP 57, 2009) relax the choice
of ``k`` robots to weights ``z`` in the polytope

    P = { z : sum_i z_i = k, 0 <= z_i <= 1 }    (fixed robots z_i = 1, non-candidates z_i = 0,
                                                 and per region sum_{i in R} z_i = n_R)

The sampled Gramian is additive over robots, ``G(z) = sum_i z_i G_i`` with ``G_i`` robot i's
share (SPEC §8), so every k-set is a vertex of ``P`` and

    D:  max_z log det(G(z) + lam I)        (concave)
    A:  min_z tr (G(z) + lam I)^-1         (convex)
    E:  max_z lambda_min(G(z) + lam I)     (concave, not smooth)

bound the best k-set: the relaxed optimum is at least as good as any k-set.

**Why the bound is rigorous even when the solver stops early.** For a concave ``F`` and *any*
``z`` where it is finite, ``F(z') <= F(z) + grad F(z) . (z' - z)`` for every ``z'`` (the tangent
plane lies above), so

    max_{z' in P} F(z')  <=  F(z) - grad F(z) . z + max_{z' in P} grad F(z) . z'          (*)

and the last term is a linear programme over ``P`` solved exactly: the sum of the largest
entries of the gradient, per region (this is the Frank-Wolfe duality gap of the iterate). So
every iterate gives a valid upper bound, and the bound reported is the smallest seen; as the
iterates converge it tends to the relaxed optimum. For A-optimality (*) is applied to
``F = -tr(G(z) + lam I)^-1`` and gives a lower bound on the best trace of the inverse. For
E-optimality ``lambda_min`` is replaced by its smooth lower approximation
``F_beta = -(1/beta) log tr exp(-beta (G(z) + lam I))``, ``lambda_min - log(N)/beta <= F_beta
<= lambda_min``, so (*) on ``F_beta`` plus ``log(N)/beta`` bounds the best ``lambda_min``.
A budget constraint ``sum_i c_i z_i <= B`` enters the linear programme through its Lagrangian
dual, ``max_{z' in P, c.z' <= B} g.z' <= mu B + max_{z' in P} (g - mu c).z'`` for every
``mu >= 0`` (weak duality, so any ``mu`` is valid; the best is searched); a minimum-distance
constraint is dropped (the relaxed set only grows, the bound stays valid).

The gradients have closed forms in modal coordinates (``L = V diag(lambda) V^T``, ``K`` the
sampled time kernel, SPEC §4): ``G(z) = V ((V^T diag(z) V) o K) V^T`` and

    d/dz_i log det(A) = v_i^T (A^-1 o K) v_i,   d/dz_i tr A^-1 = -v_i^T (A^-2 o K) v_i

with ``v_i`` the i-th row of ``V`` and ``A = (V^T diag(z) V) o K + lam I`` (the modal Gramian,
same spectrum). Every product uses the *untruncated* K, so the bound is for the same exact
criterion as ``Placement.value``. One iteration costs a Cholesky factorisation and inverse of
the N x N matrix ``A`` (``~1.3 N^3`` flops; A-opt one more product, E-opt a dense ``eigh``) and
two products with V, which on chains and grids are fast transforms (``O(N^2 (l1 + l2))``).
The solver is spectral projected gradient (Barzilai-Borwein steps, Armijo backtracking along
the projected direction, exact projection onto each region's capped simplex by bisection).
With a smooth prior (``place_sensors(..., sigma=, prior_length= / prior_cov=)``, SPEC §8) ``lam I``
is the prior's modal precision ``Lam = sigma^2 h V^T C^-1 V`` throughout: the criteria stay
concave (convex for A) in ``z`` and the gradients are the same expressions.

Floating point: the bound is widened by a rounding allowance (``4 N eps ||A|| tr A^-1`` for
D, ``4 N eps ||A|| tr A^-2`` for A, ``4 N eps ||A||`` for E, plus ``64 eps`` times the terms of
(*)), the first-order effect of rounding ``G(z)`` in float64.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .priors import _reg, _reg_min

__all__ = ["Relaxation"]

_F64 = torch.float64
_EPS = float(torch.finfo(_F64).eps)


@dataclass
class Relaxation:
    """The relaxation of SPEC §8 and its bound (see :func:`~torchfield.placement.relaxation_bound`).

    Attributes
    ----------
    criterion : ``"dopt"``, ``"aopt"``, ``"eopt"`` or ``"trace"``.
    z : float64 tensor (N,), the last iterate in the polytope (weights in [0, 1], summing to k).
    relaxed : the relaxed criterion at ``z`` (log det / tr inverse in 1/s / lambda_min in s /
        trace in s), in the same form as ``Placement.value``.
    bound : rigorous bound on the best k-set: upper for dopt, eopt and trace, lower for aopt
        (same units); ``nan`` with ``reason`` where not computed.
    iterations, seconds : solver iterations and wall-clock time.
    converged : the bound is within ``tol`` (relative) of ``relaxed`` at the end.
    reason : why the bound is ``nan``, or a note on what it does not include (e.g. a
        minimum-distance constraint, dropped from the relaxation).
    """

    criterion: str
    z: torch.Tensor
    relaxed: float
    bound: float
    iterations: int = 0
    seconds: float = 0.0
    converged: bool = False
    reason: str = ""
    info: dict = field(default_factory=dict)


# ============================================================================ the polytope
class _Polytope:
    """``{z : lo <= z <= hi, sum_{i in block b} z_i = count_b}`` (+ optional ``cost . z <= budget``).

    ``lo``, ``hi`` are 0/1 (fixed robots lo = hi = 1; non-candidates lo = hi = 0); the blocks
    partition the robots (one block of all robots without regions).
    """

    def __init__(self, n: int, lo, hi, blocks, cost=None, budget=None):
        self.n = n
        self.lo = torch.as_tensor(lo, dtype=_F64)
        self.hi = torch.as_tensor(hi, dtype=_F64)
        self.blocks = [(torch.as_tensor(ix, dtype=torch.long), int(c)) for ix, c in blocks]
        self.cost = None if cost is None else torch.as_tensor(cost, dtype=_F64)
        self.budget = budget

    def start(self) -> torch.Tensor:
        z = self.lo.clone()
        for ix, c in self.blocks:
            free = ix[self.hi[ix] > self.lo[ix]]
            if free.numel():
                z[free] = (c - float(self.lo[ix].sum())) / free.numel()
        return z

    def project(self, y: torch.Tensor) -> torch.Tensor:
        """Euclidean projection onto the polytope without the budget (exact up to bisection)."""
        z = self.lo.clone()
        for ix, c in self.blocks:
            free = ix[self.hi[ix] > self.lo[ix]]
            if not free.numel():
                continue
            m = c - float(self.lo[ix].sum())
            yf = y[free]
            a, b = float(yf.min()) - 1.0, float(yf.max())  # sum(clip(y - tau)) decreasing in tau
            for _ in range(100):
                tau = 0.5 * (a + b)
                s = float((yf - tau).clamp(0.0, 1.0).sum())
                if s > m:
                    a = tau
                else:
                    b = tau
            zf = (yf - 0.5 * (a + b)).clamp(0.0, 1.0)
            # remove the bisection's residue on the entries strictly inside (0, 1)
            inner = (zf > 0) & (zf < 1)
            if inner.any():
                zf[inner] += (m - float(zf.sum())) / int(inner.sum())
                zf = zf.clamp(0.0, 1.0)
            z[free] = zf
        return z

    def _free_blocks(self):
        if not hasattr(self, "_fb"):
            self._fb = []
            for ix, c in self.blocks:
                free = ix[self.hi[ix] > self.lo[ix]]
                m = c - round(float(self.lo[ix].sum()))
                if m > 0:
                    self._fb.append((free, m))
        return self._fb

    def _lin_max_nobudget(self, g: torch.Tensor, with_cost: bool = False):
        """``max g . z`` over the polytope without the budget (and the cost of the maximiser)."""
        total = float((g * self.lo).sum())
        spent = float((self.cost * self.lo).sum()) if with_cost else 0.0
        for free, m in self._free_blocks():
            v, i = torch.topk(g[free], m)
            total += float(v.sum())
            if with_cost:
                spent += float(self.cost[free[i]].sum())
        return (total, spent) if with_cost else total

    def lin_max(self, g: torch.Tensor) -> float:
        """An upper bound on ``max g . z`` over the polytope (exact without a budget)."""
        if self.cost is None:
            return self._lin_max_nobudget(g)
        # weak duality: d(mu) = mu B + max_P (g - mu c) . z >= the budgeted maximum for every
        # mu >= 0. d is convex, piecewise linear, with slope B - c . z(mu): bisect on its sign
        best, spent = self._lin_max_nobudget(g, with_cost=True)
        if spent <= self.budget:
            return best  # the unbudgeted maximiser meets the budget: exact
        cpos = self.cost[self.cost > 0]
        if not cpos.numel():
            return best
        lo_mu, hi_mu = 0.0, 2.0 * float(g.abs().max()) / float(cpos.min()) + 1.0
        for _ in range(60):
            mu = 0.5 * (lo_mu + hi_mu)
            val, spent = self._lin_max_nobudget(g - mu * self.cost, with_cost=True)
            best = min(best, mu * self.budget + val)
            if spent > self.budget:
                lo_mu = mu
            else:
                hi_mu = mu
        return best


# ============================================================================ objectives
def _objective(model, criterion: str, lam, beta: float | None = None):
    """``obj(z, grad)`` -> F (to maximise) or (F, g, slack); ``slack`` the rounding allowance.
    ``lam``: a float (``lam I``) or a smooth prior's modal ``Lam`` (:mod:`.priors`, SPEC §8)."""
    n = model.n
    reg = _reg(lam, n)

    def chol(A):
        R, info = torch.linalg.cholesky_ex(A)
        if int(info) != 0:
            raise FloatingPointError("G(z) + lam I is not positive definite to rounding; "
                                     "increase lam")
        return R

    def obj(z, grad=True):
        A = model.gram_z(z) + reg
        if criterion == "dopt":
            R = chol(A)
            F = 2.0 * float(R.diagonal().log().sum())
            if not grad:
                return F
            X = torch.cholesky_inverse(R)
            g = model.grad_diag(X)
            slack = 4 * n * _EPS * float(torch.linalg.matrix_norm(A, 2)) * float(X.diagonal().sum())
            return F, g, slack
        if criterion == "aopt":
            R = chol(A)
            X = torch.cholesky_inverse(R)
            F = -float(X.diagonal().sum())
            if not grad:
                return F
            X2 = X @ X
            g = model.grad_diag(0.5 * (X2 + X2.T))
            slack = 4 * n * _EPS * float(torch.linalg.matrix_norm(A, 2)) * float(X2.diagonal().sum())
            return F, g, slack
        # eopt, smoothed: F_beta = mu_min - (1/beta) log sum exp(-beta (mu - mu_min))
        mu, U = torch.linalg.eigh(A)
        s = -beta * (mu - mu[0])
        F = float(mu[0]) - float(torch.logsumexp(s, 0)) / beta
        if not grad:
            return F
        w = torch.softmax(s, 0)
        X = (U * w) @ U.T
        g = model.grad_diag(0.5 * (X + X.T))
        slack = 4 * n * _EPS * float(mu[-1].abs())
        return F, g, slack

    return obj


def _spg(obj, poly: _Polytope, z0, max_iter: int, tol: float, deadline: float, offset: float = 0.0):
    """Spectral projected gradient ascent on ``obj`` over ``poly``; the bound (*) at every iterate.

    Returns (z, F(z), bound, iterations, converged)."""
    z = poly.project(z0)
    F, g, slack = obj(z)

    def bound_at(F, g, z, slack):
        lin = poly.lin_max(g)
        gz = float(g @ z)
        return F - gz + lin + offset + slack + 64 * _EPS * (abs(F) + abs(gz) + abs(lin))

    best = bound_at(F, g, z, slack)
    gmax = float(g.abs().max())
    t = 1.0 / gmax if gmax > 0 else 1.0
    it, converged = 0, False
    while True:
        if best - F <= tol * max(1.0, abs(F)):
            converged = True
            break
        if it >= max_iter or time.perf_counter() > deadline:
            break
        it += 1
        d = poly.project(z + t * g) - z
        gd = float(g @ d)
        if not gd > 0:
            break  # stationary to rounding: the projected direction no longer ascends
        step, Fn = 1.0, None
        while step > 1e-12:
            Fn = obj(z + step * d, grad=False)
            if Fn >= F + 1e-4 * step * gd:
                break
            step *= 0.5
        else:
            break
        zn = z + step * d
        Fn, gn, slack = obj(zn)
        s, y = zn - z, gn - g
        sy, ss = float(s @ y), float(s @ s)
        t = ss / -sy if sy < 0 else 4.0 * t
        t = min(max(t, 1e-30), 1e30)
        z, F, g = zn, Fn, gn
        best = min(best, bound_at(F, g, z, slack))
    return z, F, best, it, converged


def _relax(model, criterion: str, lam, poly: _Polytope, max_iter: int = 200,
           tol: float = 1e-6, time_limit: float = 300.0) -> Relaxation:
    """Solve the relaxation on a placement model (modal V, K, fast products)."""
    t0 = time.perf_counter()
    deadline = t0 + time_limit
    z0 = poly.start()
    if criterion in ("dopt", "aopt"):
        z, F, best, it, conv = _spg(_objective(model, criterion, lam), poly, z0, max_iter, tol,
                                    deadline)
        relaxed, bound = (F, best) if criterion == "dopt" else (-F, -best)
    elif criterion == "eopt":
        n = model.n
        # beta from the start's lambda_min, then refined from the solution: log(N)/beta is
        # the smoothing's share of the bound, aimed at 1 % of lambda_min
        z, it, best, relaxed, conv = z0, 0, math.inf, math.nan, False
        for _ in range(3):
            lmin = float(torch.linalg.eigvalsh(model.gram_z(z) + _reg(lam, n))[0])
            scale = max(lmin, _reg_min(lam), 1e-300)
            beta = 100.0 * math.log(max(n, 2)) / scale
            z, F, b, i, conv = _spg(_objective(model, "eopt", lam, beta), poly, z,
                                    max(max_iter // 3, min(max_iter, 1)), tol, deadline,
                                    offset=math.log(n) / beta)
            it += i
            best = min(best, b)
            if time.perf_counter() > deadline:
                break
        relaxed = float(torch.linalg.eigvalsh(model.gram_z(z) + _reg(lam, n))[0])
        bound = best
        conv = bound - relaxed <= max(tol, 0.02) * max(abs(relaxed), 1e-300)
    else:
        raise ValueError(f"no relaxation for criterion {criterion!r}")
    return Relaxation(criterion=criterion, z=z, relaxed=relaxed, bound=bound, iterations=it,
                      seconds=time.perf_counter() - t0, converged=bool(conv))


def _poly_from(n: int, k: int, cand, fixed, regions=None, cost=None, budget=None) -> _Polytope:
    """The polytope of a placement problem: candidates, fixed, regions (exact counts), budget."""
    lo = np.zeros(n)
    hi = np.zeros(n)
    hi[list(cand)] = 1.0
    lo[list(fixed)] = 1.0
    if regions:
        blocks, used = [], np.zeros(n, dtype=bool)
        for members, count in regions:
            blocks.append((list(members), count))
            used[list(members)] = True
        rest = np.flatnonzero(~used).tolist()
        blocks.append((rest, k - sum(c for _, c in regions)))
    else:
        blocks = [(list(range(n)), k)]
    return _Polytope(n, lo, hi, blocks, cost, budget)
