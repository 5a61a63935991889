"""The ``lbfgs`` and ``adam`` methods: J minimised by ``torch.optim`` (SPEC §3)."""

from __future__ import annotations

import logging

import torch

from ..observer import Observer
from ..progress import progress_bar
from .checks import _check, _check_growth

log = logging.getLogger("torchfield")


def _lbfgs_one(obs: Observer, x0, y, lam, prior, tol, max_iter, history_size, operator):
    """torch.optim.LBFGS on one problem (shapes (1, 1, ...)): (x, iterations, J history, form)."""
    x = x0.clone().requires_grad_(True)
    value_and_grad, used = obs.quadratic(y, lam, prior, operator)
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
    return x.detach(), opt.state[x].get("n_iter", 0), torch.stack(hist), used


def _lbfgs(obs: Observer, y3, lam, p3, x3, ne, tol=1e-10, max_iter=1000, history_size=20,
           operator="auto", log_every=0):
    G, B, _ = x3.shape
    out = x3.clone()
    iters = torch.zeros(G, B, dtype=torch.long, device=x3.device)
    histories, used = {}, set()
    for g in range(G):
        og = obs.select(g) if obs.batched else obs
        for b in range(B):
            sl = (slice(g, g + 1), slice(b, b + 1))
            m = og.mask
            ob = og.masked(m[:, b:b + 1] if m.shape[1] > 1 else m) if og.sampling.per_field else og
            x, iters[g, b], histories[g, b], op = _lbfgs_one(
                ob, x3[sl], y3[sl], lam, p3[sl], tol, max_iter, history_size, operator)
            used.add(op)
            out[g, b] = x[0, 0]
            if log_every:
                log.info("lbfgs problem (%d, %d): %d iterations, J=%.6g", g, b, iters[g, b],
                         histories[g, b][-1])
    length = max(len(h) for h in histories.values())
    history = [torch.stack([torch.stack([histories[g, b][min(i, len(histories[g, b]) - 1)]
                                         for b in range(B)]) for g in range(G)])
               for i in range(length)]
    return out, iters, history, {"per_problem": True, "operator": "/".join(sorted(used))}


def _adam(obs: Observer, y3, lam, p3, x3, ne, tol=1e-8, max_iter=5000, lr=None, operator="auto",
          log_every=0, sync_every=8, progress=None):
    x = x3.clone().requires_grad_(True)
    value_and_grad, used = obs.quadratic(y3, lam, p3, operator)
    if lr is None:  # a step of ~1 % of the field's scale
        lr = 1e-2 * max(float(y3.abs().max()), 1e-12)
    opt = torch.optim.Adam([x], lr=lr)
    J, g = value_and_grad(x.detach())
    _check(J, "Adam objective", 0)
    g0 = g.norm(dim=-1).clamp_min(torch.finfo(g.dtype).tiny)
    active = g.norm(dim=-1) > tol * g0
    iters = torch.zeros(active.shape, dtype=torch.long, device=x.device)
    history = [J]
    bar = progress_bar(max_iter, "adam", progress)
    it = 0
    while it < max_iter:
        if it % sync_every == 0:  # host reads once every sync_every steps
            _check(J, "Adam objective", it)
            _check(g, "Adam gradient", it)
            _check_growth(J, history[0], "Adam objective", it)
            if not active.any():
                break
            if it:
                bar.update(sync_every)
        it += 1
        x.grad = g
        before = x.detach().clone()
        opt.step()
        with torch.no_grad():
            x.copy_(torch.where(active[..., None], x, before))  # frozen fields stay put
        J, g = value_and_grad(x.detach())
        iters += active.long()
        history.append(J)
        active = active & (g.norm(dim=-1) > tol * g0)
        if log_every and it % log_every == 0:
            log.info("adam iteration %d: %d fields active, max J %.6g", it, int(active.sum()), float(J.max()))
    bar.close()
    _check(J, "Adam objective", it)
    return x.detach(), iters, history, {"lr": lr, "operator": used}
