"""Conjugate gradients on the normal equations ``(G + lam I) x = b`` (SPEC §3): the batched
(flexible) preconditioned CG every CG route shares, the ``cg`` method, and the preconditioner of
an observer with lost samples."""

from __future__ import annotations

import logging

import torch

from ..errors import DivergenceError
from ..observer import Observer
from ..progress import _Null as _NullBar
from ..progress import progress_bar
from .certificate import _certify
from .checks import _check

log = logging.getLogger("torchfield")


def _dot(a, b):
    return (a * b).sum(-1)


def _pcg(A, b, x, precond=None, tol=1e-14, max_iter=1000, stall=1000, log_every=0,
         sync_every=8, const=None, what="cg", progress=None):
    """Batched (flexible) preconditioned CG on ``A x = b`` for (G, B, N) fields.

    Fields stop on their own (relative residual ``tol``) and are frozen; the host reads the
    masks once every ``sync_every`` iterations only (no device sync per iteration). With a
    preconditioner the Polak-Ribiere beta keeps CG convergent when it varies (an inner solve).
    Returns x, iterations, reached (residual test met), stalled, history (J if ``const``).
    """
    r = b - A(x)
    z = precond(r) if precond else r
    d = z.clone()
    rz = _dot(r, z)
    bnorm = b.norm(dim=-1).clamp_min(torch.finfo(b.dtype).tiny)
    rn = r.norm(dim=-1)
    active = rn > tol * bnorm
    iters = torch.zeros(rz.shape, dtype=torch.long, device=b.device)
    best, best_it = rn.clone(), torch.zeros_like(iters)
    stalled = torch.zeros_like(active)
    bad = torch.zeros_like(active)
    history = [] if const is None else [const - 0.5 * _dot(x, b + r)]
    bar = progress_bar(max_iter, what, progress)
    it = 0
    while it < max_iter:
        if it % sync_every == 0:
            if bad.any():
                bar.close()
                raise DivergenceError(
                    f"{what} met a direction of non-positive curvature by iteration {it}: G + lam I "
                    "is singular to working precision; use lam > 0")
            if not active.any():
                break
            if it and not isinstance(bar, _NullBar):  # a host read, at the sync points only
                bar.update(sync_every)
                bar.set_postfix_str(f"{int(active.sum())} active, residual {float((rn / bnorm).max()):.1e}")
        it += 1
        Ad = A(d)
        dAd = _dot(d, Ad)
        bad |= active & ~(dAd > 0)
        step = active & (dAd > 0)
        alpha = torch.where(step, rz / torch.where(step, dAd, 1.0), 0.0)
        x = x + alpha[..., None] * d
        r = r - alpha[..., None] * Ad
        z_new = precond(r) if precond else r
        rz_new = _dot(r, z_new)
        num = _dot(r, z_new - z) if precond else rz_new
        beta = torch.where(step, num / torch.where(step, rz, 1.0), 0.0)
        d = torch.where(active[..., None], z_new + beta[..., None] * d, d)
        rz = torch.where(active, rz_new, rz)
        z = z_new
        iters += active.long()
        if const is not None:
            history.append(const - 0.5 * _dot(x, b + r))
        rn = r.norm(dim=-1)
        improved = rn < best
        best = torch.where(improved, rn, best)
        best_it = torch.where(improved, it, best_it)
        newly_stalled = active & (it - best_it >= stall)
        stalled |= newly_stalled
        active = active & (rn > tol * bnorm) & ~newly_stalled
        if log_every and it % log_every == 0:
            log.info("%s iteration %d: %d/%d fields active, max rel. residual %.3e", what, it,
                     int(active.sum()), active.numel(), float((rn / bnorm).max()))
    bar.close()
    if not torch.isfinite(x).all():
        raise DivergenceError(f"{what} iterate became NaN/inf; check the data's scale and lam")
    return x, iters, ~active & ~stalled, stalled, history


def _pcg_certified(obs: Observer, ne, y3, lam_f, p3, x3, precond, max_iter: int = 200):
    """PCG on ``(G + lam I) x = b`` with one lam per field (G, B), then :func:`_certify`.
    Returns (x, iterations, residual, error_bound)."""
    lam_x = lam_f[..., None].to(obs.dtype)
    rhs = ne.rhs(y3) + lam_x * p3
    x, iters, _, _, _ = _pcg(lambda v: ne.gram(v) + lam_x * v, rhs, x3, precond=precond,
                             tol=_default_tol(obs.dtype), max_iter=max_iter, stall=20)
    residual, bound, _, _ = _certify(obs, ne, y3, lam_f, p3, x)
    return x, iters, residual, bound


def _default_tol(dtype):
    # 50 eps: 1e-14 in float64 reaches x* to ~1e-9 on the paper's case (cond ~1.6e7).
    return 50 * torch.finfo(dtype).eps


def _full_sampling_preconditioner(obs: Observer, lam: float):
    """``r -> (f G_full + lam I)^-1 r`` for an observer with lost samples, or None.

    ``G_full`` is the Gramian with every sample received and ``f`` the received fraction:
    under scattered loss ``G ~ f G_full``, so CG on the masked ``G + lam I`` preconditioned by
    the closed-form solve of the full one (the rows or modal form) needs a few iterations
    where plain CG needs hundreds. Any SPD preconditioner leaves CG's answer exact. None
    when nothing is lost, lam = 0, or the full Gramian has no closed-form solve here."""
    if obs.mask is None or not lam > 0:  # lam = 0: G_full may be singular
        return None
    full = obs.unmasked()
    if full.plan.form("auto") not in ("rows", "modal"):
        return None
    f = obs.sampling.received_fraction()
    ne = full.normal_equations(lam / f, "auto")
    return lambda r: ne.solve(r) / f


def _cg(obs: Observer, y3, lam, p3, x3, ne, tol=None, max_iter=None, operator="auto", stall=1000,
        log_every=0, sync_every=8, progress=None):
    tol = _default_tol(obs.dtype) if tol is None else tol
    max_iter = max_iter or max(1000, 4 * obs.n)
    b = ne.rhs(y3, p3)
    _check(b, "CG right-hand side", 0)
    const = 0.5 * (obs.weighted(y3) * y3).sum((-2, -1)) + 0.5 * lam * _dot(p3, p3)
    if ne.prior is not None:
        const = const + 0.5 * _dot(p3, ne.prior.apply(p3))
    precond = _full_sampling_preconditioner(obs, lam) if ne.form == "sweep" else None
    x, iters, _, stalled, history = _pcg(ne.matvec, b, x3, precond=precond, tol=tol,
                                         max_iter=max_iter, stall=stall, log_every=log_every,
                                         sync_every=sync_every, const=const, progress=progress)
    if stalled.any():
        log.warning("cg: %d/%d fields stalled at their rounding floor above tol=%.1e",
                    int(stalled.sum()), stalled.numel(), tol)
    return x, iters, history, {"stalled": int(stalled.sum())}
