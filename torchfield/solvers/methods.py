"""The solvers by name (:data:`SOLVERS`): ``auto``, ``cg``, ``direct``, ``lbfgs``, ``adam``."""

from __future__ import annotations

import torch

from ..normal import normal_equations
from ..observer import Observer
from .cg import _cg
from .optim import _adam, _lbfgs

__all__ = ["SOLVERS"]


def _direct(obs: Observer, y3, lam, p3, x3, ne):
    if not ne.has_matrix:
        ne = normal_equations(obs, lam, "matrix", ne.prior)
    b = ne.rhs(y3, p3)
    x = ne.solve(b)
    if ne.factor_cached():
        # One step of iterative refinement in working precision: cheap with the factor kept
        # (O(N^2)), and it removes most of the factorisation's backward error.
        x = x + ne.solve(b - ne.matvec(x))
    zeros = torch.zeros(x.shape[:2], dtype=torch.long, device=x.device)
    return x, zeros, [], {"form": ne.form}


def _auto(obs: Observer, y3, lam, p3, x3, ne, **options):
    if ne.has_matrix:
        return _direct(obs, y3, lam, p3, x3, ne)
    return _cg(obs, y3, lam, p3, x3, ne, **options)


SOLVERS = {"auto": _auto, "cg": _cg, "direct": _direct, "lbfgs": _lbfgs, "adam": _adam}
