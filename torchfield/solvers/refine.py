"""Mixed-precision refinement of a float32 solve: float32 products and factorisations, float64
residuals and corrections."""

from __future__ import annotations

import torch

from ..errors import DivergenceError
from ..normal import normal_equations
from .cg import _default_tol, _pcg

#: float32 CG refinement: each float64 outer step is preconditioned by at most this many
#: float32 CG iterations, to this relative residual.
REFINE_INNER_ITER = 200
#: Float64 steps a refined matrix-free solve is estimated to take (measured: 3 to 8) when its
#: work is checked before it starts (torchfield.propagators.check_solve_work).
REFINE_OUTER_ESTIMATE = 5
REFINE_INNER_TOL = 1e-6


def _refined(method, obs, obs64, y3, lam, p3, x3, ne, options, y64, p64):
    """float32 solve, float64 residuals: flexible PCG in float64 preconditioned by the
    float32 solver (a Cholesky solve, or a few float32 CG iterations)."""
    form = ne.form
    ne64 = normal_equations(obs64, lam, form, ne.prior)
    b64 = ne64.rhs(y64, p64)
    scale = lambda r: r.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(torch.float64).tiny)
    if method == "direct" or (method == "auto" and ne.has_matrix):
        if not ne.has_matrix:
            ne = normal_equations(obs, lam, "matrix", ne.prior)
            ne64 = normal_equations(obs64, lam, ne.form, ne.prior)
            b64 = ne64.rhs(y64, p64)
        # The float32 Cholesky of an ill-conditioned G + lam I may fail: shift it by the least
        # multiple of eps32 ||G|| that factors (remembered per lam: a failed factorisation costs
        # as much as a good one). Any SPD preconditioner keeps the float64 PCG exact.
        shifts = ne._cache.setdefault("float32_shift", {})
        key = (lam, ne.prior)
        shift = shifts.get(key, 0.0)
        unit = torch.finfo(torch.float32).eps * (float(ne.norm_bound().max()) +
                                                 (0.0 if ne.prior is None else ne.prior.norm))
        for _ in range(8):
            inner_ne = ne.shift(lam + shift)
            try:
                inner_ne.solve(torch.zeros_like(x3[:, :1]))
                shifts[key] = shift
                break
            except DivergenceError:
                shift = 4 * shift if shift else unit
        else:
            raise DivergenceError("float32 Cholesky of G + lam I failed even when shifted; use float64")

        def precond(r):
            s = scale(r)
            return inner_ne.solve((r / s).float()).double() * s

        route = f"direct/{ne.form}+refine"
        inner_iters = 0
    else:
        inner_max = REFINE_INNER_ITER

        def precond(r):
            s = scale(r)
            z, *_ = _pcg(ne.matvec, (r / s).float(), torch.zeros_like(r, dtype=torch.float32),
                         tol=REFINE_INNER_TOL, max_iter=inner_max, sync_every=inner_max + 1,
                         progress=False)
            return z.double() * s

        route = f"cg/{form}+refine"
        inner_iters = inner_max
    tol = options.get("tol") or _default_tol(torch.float64)
    max_iter = options.get("max_iter") or max(200, obs.n)
    x64, iters, _, stalled, _ = _pcg(ne64.matvec, b64, x3.double(), precond=precond, tol=tol,
                                     max_iter=max_iter, stall=options.get("stall", 50),
                                     log_every=options.get("log_every", 0), what="refinement",
                                     progress=options.get("progress"))
    return x64, iters, {"refine": True, "route": route, "inner_iterations": inner_iters,
                        "stalled": int(stalled.sum()), "form": ne.form}, ne64
