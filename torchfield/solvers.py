"""Reconstruction of the initial field: minimise J of SPEC §3 for every field of a batch.

One public entry point, :func:`reconstruct`, with the solvers in a registry
(:data:`SOLVERS`):

``cg``      (default) conjugate gradient on the normal equations
            ``(G + lam I) x = sum_m w_m exp(-L t_m) C^T y_m + lam prior``. With
            ``operator="sweep"`` it is matrix-free: each Hessian-vector product is one forward
            and one adjoint sweep (any N, any propagator). ``operator="gramian"`` multiplies by
            the sampled Gramian formed once in closed form (spectral propagators, moderate N),
            which is far cheaper per product for many fields; ``"auto"`` (default) picks it up
            to :data:`GRAMIAN_MAX_N` robots. Batched: every field has its own step sizes and
            its own stopping test (relative residual ``tol``); converged fields are frozen
            while the rest go on.
``direct``  the exact minimiser ``x*`` by a Cholesky factorisation of ``G + lam I`` (dense,
            moderate N): the yardstick for the iterative methods.
``lbfgs``   ``torch.optim.LBFGS`` with a strong-Wolfe line search, run **per problem**:
            torch's L-BFGS flattens a batch into one vector with one shared line search
            (pytorch #49993), which would couple independent fields.
``adam``    ``torch.optim.Adam`` on the whole batch (its updates are elementwise, so fields
            stay independent); each field stops on its own gradient test and is frozen.

``lbfgs`` and ``adam`` take the same ``operator`` as ``cg``: with the Gramian, every 25th
evaluation of (J, grad J) is exact by a forward and an adjoint sweep and the ones between are
its Taylor expansion, one product with G each (``Observer._quadratic``); with ``"sweep"``
every evaluation is a forward and an adjoint sweep. In float32 ``"auto"`` means sweeps.

J is a badly conditioned quadratic (condition number ~1e8 on the paper's grid case at
lam = 1e-6): CG reaches ``x*`` to ~1e-8 in a few hundred products, while L-BFGS and Adam
stall percent-level away from it; use them to compose J with other losses, not for accuracy.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import torch

from .observer import GRAMIAN_MAX_N, Observer

__all__ = ["GRAMIAN_MAX_N", "SOLVERS", "DivergenceError", "Reconstruction", "reconstruct"]

log = logging.getLogger("torchfield")


class DivergenceError(FloatingPointError):
    """An optimiser produced NaN/inf or a growing objective."""


@dataclass
class Reconstruction:
    """The result of :func:`reconstruct`; tensors carry the batch shape of ``y`` (``lead``).

    Attributes
    ----------
    x0 : (*lead, N)      the reconstructed initial field.
    objective : (*lead,) final J.
    grad_norm : (*lead,) final ``||grad J||`` (recomputed exactly by one adjoint sweep).
    iterations : (*lead,) iterations per field (CG/L-BFGS/Adam steps; 0 for direct).
    converged : (*lead,) bool, the field met its stopping test.
    history : (iterations + 1, *lead) J after each iteration (fields that stopped early
        repeat their final value).
    seconds : wall-clock time of the solve.
    """

    x0: torch.Tensor
    method: str
    objective: torch.Tensor
    grad_norm: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    history: torch.Tensor
    seconds: float
    lam: float
    info: dict = field(default_factory=dict)

    def relative_error(self, x_true) -> torch.Tensor:
        """``||x0 - x_true|| / ||x_true||`` per field."""
        x_true = torch.as_tensor(x_true, dtype=self.x0.dtype, device=self.x0.device)
        return (self.x0 - x_true).norm(dim=-1) / x_true.norm(dim=-1)

    def __repr__(self):
        return (f"Reconstruction(method={self.method}, shape={tuple(self.x0.shape)}, "
                f"iterations≤{int(self.iterations.max())}, converged={int(self.converged.sum())}/"
                f"{self.converged.numel()}, grad_norm≤{float(self.grad_norm.max()):.3g}, "
                f"seconds={self.seconds:.3g})")


def _dot(a, b):
    return (a * b).sum(-1)


def _check_growth(J, J0, what, it, factor=1e3):
    """An objective far above its starting value means the optimiser is diverging."""
    if (J > factor * J0.clamp_min(torch.finfo(J0.dtype).tiny)).any():
        raise DivergenceError(f"{what} grew from {float(J0.max()):.3g} to {float(J.max()):.3g} by "
                              f"iteration {it}; lower the learning rate")


def _check(x, what, it):
    if not torch.isfinite(x).all():
        raise DivergenceError(f"{what} became NaN/inf at iteration {it}; check the data's scale, "
                              "lam, and (for adam) the learning rate")


def _cg(obs: Observer, y3, lam, p3, x3, tol=None, max_iter=None, operator="auto", stall=1000,
        log_every=0):
    # 50 eps: 1e-14 in float64 reaches x* to ~1e-9 on the paper's case (cond ~1.6e7). Larger or
    # worse-conditioned problems hit their rounding floor above it: a field whose residual has
    # not reached a new minimum for `stall` iterations stops there (converged=False, "stalled").
    tol = 50 * torch.finfo(obs.dtype).eps if tol is None else tol
    max_iter = max_iter or max(1000, 4 * obs.n)
    A, used = obs._hessian(lam, operator)
    b = obs._rhs(y3, lam, p3)
    _check(b, "CG right-hand side", 0)
    const = 0.5 * (obs._weighted(y3) * y3).sum((-2, -1)) + 0.5 * lam * _dot(p3, p3)
    r = b - A(x3)
    d = r.clone()
    rr = _dot(r, r)
    bnorm = b.norm(dim=-1).clamp_min(torch.finfo(b.dtype).tiny)
    active = r.norm(dim=-1) > tol * bnorm
    iters = torch.zeros(rr.shape, dtype=torch.long, device=b.device)
    best, best_it = rr.clone(), torch.zeros_like(iters)
    stalled = torch.zeros_like(active)
    history = [const - 0.5 * _dot(x3, b + r)]
    it = 0
    while active.any() and it < max_iter:
        it += 1
        Ad = A(d)
        dAd = _dot(d, Ad)
        if (dAd[active] <= 0).any():
            raise DivergenceError(f"CG met a direction of non-positive curvature at iteration {it}: "
                                  "G + lam I is singular to working precision; use lam > 0")
        alpha = torch.where(active, rr / torch.where(active, dAd, 1.0), 0.0)
        x3 = x3 + alpha[..., None] * d
        r = r - alpha[..., None] * Ad
        rr_new = _dot(r, r)
        beta = torch.where(active, rr_new / torch.where(active, rr, 1.0), 0.0)
        d = torch.where(active[..., None], r + beta[..., None] * d, d)
        rr = torch.where(active, rr_new, rr)
        iters += active.long()
        _check(x3, "CG iterate", it)
        history.append(const - 0.5 * _dot(x3, b + r))
        improved = rr < best
        best = torch.where(improved, rr, best)
        best_it = torch.where(improved, it, best_it)
        newly_stalled = active & (it - best_it >= stall)
        stalled |= newly_stalled
        active = active & (rr.sqrt() > tol * bnorm) & ~newly_stalled
        if log_every and it % log_every == 0:
            log.info("cg iteration %d: %d/%d fields active, max rel. residual %.3e", it,
                     int(active.sum()), active.numel(), float((rr.sqrt() / bnorm).max()))
    converged = ~active & ~stalled
    if stalled.any():
        log.warning("cg: %d/%d fields stalled at their rounding floor above tol=%.1e (max rel. "
                    "residual %.2e)", int(stalled.sum()), stalled.numel(), tol,
                    float((best.sqrt() / bnorm).max()))
    return x3, iters, converged, history, {"operator": used, "stalled": int(stalled.sum())}


def _direct(obs: Observer, y3, lam, p3, x3):
    A = obs._gramian3() + lam * torch.eye(obs.n, dtype=obs.dtype, device=obs.device)
    chol, info = torch.linalg.cholesky_ex(A)
    if (info != 0).any():
        raise DivergenceError("G + lam I is not positive definite to working precision "
                              f"(lam={lam:g}); use a larger lam or float64")
    b = obs._rhs(y3, lam, p3)
    x = torch.cholesky_solve(b.transpose(1, 2), chol).transpose(1, 2)
    zeros = torch.zeros(x.shape[:2], dtype=torch.long, device=x.device)
    return x, zeros, torch.ones_like(zeros, dtype=torch.bool), [], {}


def _lbfgs_one(obs: Observer, x0, y, lam, prior, tol, max_iter, history_size, operator):
    """torch.optim.LBFGS on one problem (shapes (1, 1, ...)): (x, iterations, converged, J history,
    the operator used)."""
    x = x0.clone().requires_grad_(True)
    value_and_grad, used = obs._quadratic(y, lam, prior, operator)
    _, g0 = value_and_grad(x0)
    gtol = tol * float(g0.abs().max())
    opt = torch.optim.LBFGS([x], lr=1.0, max_iter=max_iter, max_eval=2 * max_iter,
                            tolerance_grad=gtol, tolerance_change=0.0,
                            history_size=history_size, line_search_fn="strong_wolfe")
    hist = []

    def closure():
        J, grad = value_and_grad(x.detach())
        _check(grad, "L-BFGS gradient", len(hist))
        if hist:
            _check_growth(J.reshape(()), hist[0], "L-BFGS objective", len(hist))
        x.grad = grad
        hist.append(J.reshape(()))
        return J.sum()

    opt.step(closure)
    _, gf = value_and_grad(x.detach())
    return (x.detach(), opt.state[x].get("n_iter", 0), float(gf.abs().max()) <= gtol,
            torch.stack(hist), used)


def _lbfgs(obs: Observer, y3, lam, p3, x3, tol=1e-10, max_iter=1000, history_size=20,
           operator="auto", log_every=0):
    G, B, _ = x3.shape
    out = x3.clone()
    iters = torch.zeros(G, B, dtype=torch.long)
    conv = torch.zeros(G, B, dtype=torch.bool)
    histories, used = {}, set()
    for g in range(G):
        og = obs.select(g) if obs.batched else obs
        for b in range(B):
            sl = (slice(g, g + 1), slice(b, b + 1))
            x, iters[g, b], conv[g, b], histories[g, b], op = _lbfgs_one(
                og, x3[sl], y3[sl], lam, p3[sl], tol, max_iter, history_size, operator)
            used.add(op)
            out[g, b] = x[0, 0]
            if log_every:
                log.info("lbfgs problem (%d, %d): %d iterations, J=%.6g", g, b, iters[g, b],
                         histories[g, b][-1])
    length = max(len(h) for h in histories.values())
    history = [torch.stack([torch.stack([histories[g, b][min(i, len(histories[g, b]) - 1)]
                                         for b in range(B)]) for g in range(G)])
               for i in range(length)]
    return out, iters, conv, history, {"per_problem": True, "operator": "/".join(sorted(used))}


def _adam(obs: Observer, y3, lam, p3, x3, tol=1e-8, max_iter=5000, lr=None, operator="auto",
          log_every=0):
    x = x3.clone().requires_grad_(True)
    value_and_grad, used = obs._quadratic(y3, lam, p3, operator)
    if lr is None:  # a step of ~1 % of the field's scale
        lr = 1e-2 * max(float(y3.abs().max()), 1e-12)
    opt = torch.optim.Adam([x], lr=lr)
    J, g = value_and_grad(x.detach())
    _check(J, "Adam objective", 0)
    g0 = g.norm(dim=-1).clamp_min(torch.finfo(g.dtype).tiny)
    active = g.norm(dim=-1) > tol * g0
    iters = torch.zeros(active.shape, dtype=torch.long, device=x.device)
    history = [J]
    it = 0
    while active.any() and it < max_iter:
        it += 1
        x.grad = g
        before = x.detach().clone()
        opt.step()
        with torch.no_grad():
            x.copy_(torch.where(active[..., None], x, before))  # frozen fields stay put
        J, g = value_and_grad(x.detach())
        _check(J, "Adam objective", it)
        _check(g, "Adam gradient", it)
        _check_growth(J, history[0], "Adam objective", it)
        iters += active.long()
        history.append(J)
        active = active & (g.norm(dim=-1) > tol * g0)
        if log_every and it % log_every == 0:
            log.info("adam iteration %d: %d fields active, max J %.6g", it, int(active.sum()), float(J.max()))
    return x.detach(), iters, ~active, history, {"lr": lr, "operator": used}


SOLVERS = {"cg": _cg, "direct": _direct, "lbfgs": _lbfgs, "adam": _adam}


def reconstruct(obs: Observer, y, lam: float = 1e-6, method: str = "cg", prior=None,
                x_init=None, **options) -> Reconstruction:
    """Reconstruct the initial field from the accessible robots' series ``y`` (SPEC §3).

    Parameters
    ----------
    obs : Observer
    y : (..., M+1, k) tensor, the measured series (see :mod:`torchfield.observer` for shapes).
    lam : Tikhonov weight (>= 0).
    method : ``"cg"`` (default), ``"direct"``, ``"lbfgs"`` or ``"adam"``.
    prior : ``None``/``"zero"`` (the paper), ``"consensus"`` (the mean of the accessible robots
        at t = T, for fields far from 0 such as salinity), or a field broadcastable to x0.
    x_init : starting point (default: the prior).
    options : solver options: ``tol``, ``max_iter``, ``log_every``; ``cg``, ``lbfgs`` and
        ``adam``: ``operator`` (``"auto"``, ``"sweep"``, ``"gramian"``); ``cg``: ``stall``;
        ``lbfgs``: ``history_size``; ``adam``: ``lr``.

    Returns
    -------
    Reconstruction, with ``x0`` of shape (..., N) and per-field diagnostics.

    Raises
    ------
    DivergenceError on NaN/inf or loss of positive definiteness.
    """
    if method not in SOLVERS:
        raise ValueError(f"unknown method {method!r}; choose from {sorted(SOLVERS)}")
    import inspect

    accepted = set(inspect.signature(SOLVERS[method]).parameters) - {"obs", "y3", "lam", "p3", "x3"}
    unknown = set(options) - accepted
    if unknown:
        raise TypeError(f"method {method!r} takes no option(s) {sorted(unknown)}; it accepts "
                        f"{sorted(accepted) or 'none'}")
    start = x_init if x_init is not None else torch.zeros(obs.n)
    x3, y3, lam, p3, lead = obs._pair(start, y, lam, prior)
    if x_init is None:
        x3 = p3.clone()
    t0 = time.perf_counter()
    with torch.no_grad():
        x, iters, conv, history, extra = SOLVERS[method](obs, y3, lam, p3, x3, **options)
    with torch.no_grad():
        J, g = obs._gradient(x, y3, lam, p3)
    final = int(iters.max()) if iters.numel() else 0
    _check(x, f"{method} result", final)
    _check(J, f"{method} objective", final)
    seconds = time.perf_counter() - t0
    hist = torch.stack([*history, J]) if history else J[None]
    return Reconstruction(
        x0=lead.out(x, tail=1),
        method=method,
        objective=lead.out(J, tail=0),
        grad_norm=lead.out(g.norm(dim=-1), tail=0),
        iterations=lead.out(iters, tail=0),
        converged=lead.out(conv, tail=0),
        history=hist.reshape(hist.shape[0], *lead.shape),
        seconds=seconds,
        lam=lam,
        info={"propagator": obs.propagator_name, "options": options, **extra,
              "prior": prior if isinstance(prior, (str, type(None))) else "tensor"},
    )
