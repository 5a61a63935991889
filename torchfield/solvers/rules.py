"""``reconstruct`` with lam chosen per field by a rule (SPEC §7): the choice, then one solve per
field at its own lam through the rule's spectral form, certified."""

from __future__ import annotations

import time

import torch

from ..noise import choose_lam, lowrank_gram
from .certificate import _certify
from .cg import _pcg_certified
from .problem import _prior_label
from .result import Reconstruction


def _reconstruct_with_rule(obs, y, y3, rule, sigma, p3, lead, mask, method, t0, max_error_bound,
                           prior, y3_wide=None):
    """Choose lam per field by ``rule`` (SPEC §7) and solve each field at its own lam (with
    ``y3_wide``, the float64 data as given, where ``y3`` holds them rounded to float32)."""

    if method not in ("auto", "direct"):
        raise ValueError(f"lam={rule!r} chooses lam from G's spectrum: use method 'auto' or 'direct'")
    choice = choose_lam(obs, y, rule=rule, sigma=sigma, prior=prior)
    out_dtype = obs.dtype
    if obs.dtype != torch.float64:  # one eigendecomposition serves every lam: in float64
        obs, y3, p3 = obs.astype(torch.float64), y3.double() if y3_wide is None else y3_wide, p3.double()
    lam_f = choice.lam.reshape(obs.topologies, -1).to(torch.float64).to(y3.device)  # (G, B)
    lowrank = choice.info.get("route") == "lowrank"
    iters = torch.zeros_like(lam_f, dtype=torch.long)
    with torch.no_grad():
        if lowrank:  # CG on G, preconditioned by the rank-r Gramian the rule used

            lr = lowrank_gram(obs)
            ne = lr.ne
            x, iters, residual, bound = _pcg_certified(
                obs, ne, y3, lam_f, p3, p3, lambda r: lr.apply_inverse(r, lam_f))
        else:
            ne = obs.normal_equations(0.0, "matrix")
            b0 = ne.rhs(y3)  # data part; + lam prior per field below
            rhs = b0 + lam_f[..., None].to(b0.dtype) * p3
            if choice.info.get("route") == "exact":  # the rule's eigendecomposition, cached
                g, _ = ne.eigh()
                x = ne.unproject(ne.project(rhs) / (g[:, None, :] + lam_f[..., None].to(g.dtype)))
            else:  # band, kernel-SVD: no eigendecomposition; a Cholesky per distinct lam
                x = torch.zeros_like(rhs)
                for lam in torch.unique(lam_f).tolist():
                    x = torch.where((lam_f == lam)[..., None], ne.shift(lam).solve(rhs), x)
        if mask.any():
            x = torch.where(mask.to(x.device)[:, None, :], p3, x)
        residual, bound, _, _ = _certify(obs, ne, y3, lam_f, p3, x)
        J, gr = obs._gradient(x, y3, 0.0, p3)
        J = J + 0.5 * lam_f.to(J.dtype) * ((x - p3) ** 2).sum(-1)
        if out_dtype != x.dtype:  # the float64 solution rounded to the observer's dtype
            xr = x.to(out_dtype)
            bound = bound + (xr.double() - x).norm(dim=-1) / x.norm(dim=-1).clamp_min(1e-300)
            x, J, gr = xr, J.to(out_dtype), gr.to(out_dtype)
    converged = bound <= max_error_bound
    res = Reconstruction.from_fields(
        lead, x=x, method=method, objective=J,
        grad_norm=(gr + lam_f[..., None].to(gr.dtype) * (x - p3)).norm(dim=-1),
        residual=residual, error_bound=bound, iterations=iters, converged=converged,
        history=J[None], seconds=time.perf_counter() - t0, lam=lam_f, lam_rule=rule,
        unobservable=(mask if obs.batched else mask[0]).to(x.device) if mask.any() else None,
        route=f"cg+lowrank/{ne.form}" if lowrank else f"direct/{ne.form}",
        propagator=obs.propagator_name, form=ne.form, operator="gramian", rule=rule,
        sigma=None if choice.sigma is None else choice.sigma, prior=_prior_label(prior),
        prior_cov=False)
    return res  # reconstruct warns once the result is back in the data's units
