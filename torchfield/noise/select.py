"""The selection stage of :func:`~torchfield.noise.choose_lam` (:func:`select_lam`): a rule's
curve on the candidate grid from the spectral data, its choice per field, and the refinement of
that choice off the grid (SPEC §7)."""

from __future__ import annotations

import math
import warnings

import torch

from ..errors import ModelWarning
from .checks import _check_sigma, _check_unmet
from .choice import LamChoice
from .grid import REFINE_STEPS, _bisect, _golden, _own_range, default_lams
from .spectral import _EXTRA, _F64, _POWERS, _score, _Spectral

__all__ = ["select_lam"]


def select_lam(obs, form, g, beta, r0sq, lead, rule, sigma, grid, tau, unmet="gcv",
               lam_floor=None, data=None) -> LamChoice:
    """The selection stage of :func:`choose_lam`, from :func:`spectral_data`'s output
    (``grid`` a validated 1-D float64 tensor or None, ``unmet`` as in :func:`choose_lam`).
    ``lam_floor`` (G,) or None: candidates below it are not trusted (the low-rank route) and
    never chosen; their curve values are NaN. ``info["at_floor"]`` marks the fields whose
    choice is the smallest trusted candidate while smaller ones exist (the optimum may lie
    below). ``data`` (with ``beta`` None): the data sums from a
    :class:`~torchfield.normal.band.BandSpectrum`. O(N) per field and candidate lam."""
    _check_unmet(unmet)
    G, B = r0sq.shape
    dev = g.device  # everything below on the observer's device
    sig = None if sigma is None else _check_sigma(sigma, lead.shape, G, B).to(dev)
    grid = None if grid is None else grid.to(dev)
    sp, s2, target = _rule_spectrum(obs, form, g, beta, r0sq, rule, sig, tau, data)

    refine = grid is None
    lams_t = default_lams(g) if grid is None else grid
    S = sp.grid_sums(lams_t, tuple(sorted({1, 2, *_POWERS[rule]})))
    lam_g = lams_t.expand(G, B, -1)
    rho = sp.rho(lam_g, S)
    eta = S[2].clamp_min(0.0).sqrt()
    info = {"n_d": sp.n_d, "h": sp.h, "form": form}
    n = lams_t.numel()
    first, last, own, trusted = _candidates(g, lams_t, lam_g, lam_floor, refine)
    fallback = None  # the GCV choice for the fields the discrepancy principle leaves unmet

    # Candidates a field may take: its topology's own range, and (low rank) the trusted ones.
    allowed = own if trusted is None else (trusted if own is None else own & trusted)
    if rule == "discrepancy":
        curve, best, none = _discrepancy_choice(rho, target, lam_g, lams_t, allowed, lead, tau,
                                                unmet, info)
        if info["unsatisfied"] and unmet == "gcv":
            # The whole batch through the GCV branch, so that a fallback field gets exactly the
            # lam choose_lam(rule="gcv") gives it (same sums, same refinement).
            fallback = select_lam(obs, form, g, beta, r0sq, lead, "gcv", None, grid, tau,
                                  lam_floor=lam_floor, data=data)
            best = torch.where(none, fallback.index.reshape(G, B), best)
        if info["unsatisfied"]:
            _warn_unmet(info["unsatisfied"], none.numel(), unmet)
    else:
        score = _score(sp, rule, lam_g, S, s2, target)
        if allowed is not None:
            score = torch.where(allowed, score, torch.full_like(score, math.inf))
        best = score.argmin(-1)
        curve = {"gcv": score, "lcurve": -score, "evidence": -score}[rule]
    lam = torch.gather(lam_g, -1, best[..., None])[..., 0]

    if refine and n > 1:
        # The refinement bracket stays inside the topology's own range, as in a single call.
        lo_i = torch.zeros_like(best) if first is None else first[:, None].expand_as(best)
        hi_i = torch.full_like(best, n - 1) if last is None else last[:, None].expand_as(best)
        if rule == "discrepancy":
            lam = _refined_root(sp, lams_t.log(), lam, best, hi_i, ~none, target)
        else:
            lam = _refined_optimum(sp, rule, lams_t.log(), lam, best, lo_i, hi_i, score, s2,
                                   target, lam_floor)

    if fallback is not None:
        lam = torch.where(none, fallback.lam.reshape(G, B).to(lam), lam)
    if rule != "discrepancy" and trusted is None and n > 1:
        _warn_if_at_low_end(rule, best, first, grid, lams_t)
    if trusted is not None:
        at = _at_floor(rule, trusted, lam_g, best, none if rule == "discrepancy" else None)
        info.update(lam_floor=lam_floor, at_floor=lead.out(at, tail=0))
        curve = torch.where(trusted, curve, torch.full_like(curve, math.nan))
    if own is not None:  # outside a topology's own range: not a candidate, no curve value
        curve = torch.where(own, curve, torch.full_like(curve, math.nan))

    if rule == "evidence" and sig is None:
        q = sp.misfit(lam[..., None], sp.field_sums(lam[..., None], (1,), ()))[..., 0]
        sig_out = (q / sp.n_d / sp.h).sqrt()
    else:
        sig_out = sig
    dof = S["t"][:, 0]
    return LamChoice(
        lam=lead.out(lam.contiguous(), tail=0), lams=lams_t, curve=lead.out(curve, tail=1),
        index=lead.out(best, tail=0), rule=rule,
        sigma=None if sig_out is None else lead.out(sig_out.contiguous(), tail=0),
        refined=refine, rho=lead.out(rho, tail=1), eta=lead.out(eta, tail=1), dof=dof, info=info)


def _rule_spectrum(obs, form, g, beta, r0sq, rule, sig, tau, data):
    """``(sp, s2, target)``: the spectral data as a :class:`_Spectral`, ``s^2 = sigma^2 h``
    (G, B, 1) or None, and the discrepancy principle's bound on ``rho`` (G, B, 1) or None;
    refuses data the rule cannot read."""
    h = 1.0 / obs.rate
    n_d = obs.sampling.received()  # the received samples (SPEC §9): (M + 1) k when none is lost
    wsum = float(obs.weights.to(_F64).sum())
    sp = _Spectral(g[:, None, :], None if beta is None else beta * beta, r0sq, n_d, h, wsum,
                   obs.k, form, data)
    s2 = None if sig is None else (sig * sig * h)[..., None]  # (G, B, 1)
    target = None
    if rule == "discrepancy":
        target = (tau * tau * sig * sig * obs.sampling.weight_total())[..., None]
    if rule in ("lcurve",) or (rule == "evidence" and sig is None):
        empty = r0sq <= 0
        if empty.any():
            raise ValueError(f"the {rule} rule needs data that the prior does not explain exactly: "
                             f"{int(empty.sum())} field(s) have y equal to the prior's prediction")
    return sp, s2, target


def _candidates(g, lams_t, lam_g, lam_floor, refine):
    """``(first, last, own, trusted)``: per topology the first and last index of its own range
    of the default grid (a batch of several topologies; else None), as a (G, B, n) mask
    ``own``, and the candidates ``trusted`` above ``lam_floor`` (or None)."""
    G, B, n = lam_g.shape
    dev = lam_g.device
    first = last = None  # per topology, the first and last candidate it is offered
    own = None
    if refine and G > 1:
        first, last = _own_range(g, lams_t)
        idx = torch.arange(n, device=dev)
        own = ((idx >= first[:, None]) & (idx <= last[:, None]))[:, None, :].expand(G, B, -1)
    trusted = None
    if lam_floor is not None:
        floor = lam_floor.to(dev, _F64)[:, None, None]
        trusted = (lam_g >= floor).expand(G, B, -1)
        if not trusted.any(-1).all():
            raise ValueError(f"no candidate lam is resolved by the low-rank Gramian (the smallest "
                             f"it resolves is {float(lam_floor.max()):.3g}): give larger lams")
    return first, last, own, trusted


def _discrepancy_choice(rho, target, lam_g, lams_t, allowed, lead, tau, unmet, info):
    """The discrepancy principle on the grid: ``(curve, best, none)``, ``best`` the largest
    allowed candidate that meets the bound, the smallest allowed where none does (``none``);
    ``info`` gains ``tau``, ``unsatisfied``, ``unmet``, ``fallback``. Raises for
    ``unmet="error"`` where some field is unmet."""
    curve = rho / target
    ok = curve <= 1
    if allowed is not None:
        ok = ok & allowed
    # The largest candidate (by value) that satisfies the bound; the smallest where none does
    # (for unmet="gcv" replaced below by the GCV choice).
    vals = torch.where(ok, lam_g, torch.full_like(lam_g, -math.inf))
    best = vals.argmax(-1)
    none = ~ok.any(-1)
    low = lams_t.argmin().expand_as(best) if allowed is None else torch.where(
        allowed, lam_g, torch.full_like(lam_g, math.inf)).argmin(-1)  # smallest allowed
    best = torch.where(none, low, best)
    n_unmet = int(none.sum())
    info.update(tau=tau, unsatisfied=n_unmet, unmet=lead.out(none.clone(), tail=0),
                fallback=unmet)
    if n_unmet and unmet == "error":
        raise ValueError(f"discrepancy principle: for {n_unmet}/{none.numel()} field(s) no "
                         "candidate lam brings the residual down to tau^2 sigma^2 k sum(w) "
                         "(sigma may be too small for these data); pass unmet='gcv' or "
                         "'smallest' to give them a lam anyway")
    return curve, best, none


def _warn_unmet(n_unmet: int, total: int, unmet: str) -> None:
    what = ("the GCV choice" if unmet == "gcv" else
            "the smallest candidate (a least-squares, noise-dominated estimate)")
    warnings.warn(f"discrepancy principle: for {n_unmet}/{total} field(s) no "
                  f"candidate lam brings the residual down to tau^2 sigma^2 k sum(w) (sigma "
                  f"may be too small); they get {what} (unmet={unmet!r})", RuntimeWarning,
                  stacklevel=3)


def _refined_root(sp: _Spectral, ll, lam, best, hi_i, met, target):
    """The discrepancy principle's lam off the grid: the root of ``rho - target`` between the
    largest satisfying candidate and its upper neighbour, for the fields that met the bound
    there (``met``) below the top of their range; ``ll`` the log of the grid."""
    inside = met & (best < hi_i)
    lo, hi = ll[best], ll[torch.minimum(best + 1, hi_i)]

    def f(s):
        lm = s.exp()[..., None]
        return (sp.rho(lm, sp.field_sums(lm, (1, 2), ())) - target)[..., 0]

    root = _bisect(f, lo, hi, 40)  # halving: 2^-40 of 0.2 decades
    return torch.where(inside, root.exp(), lam)


def _refined_optimum(sp: _Spectral, rule, ll, lam, best, lo_i, hi_i, score, s2, target, lam_floor):
    """The rule's optimum off the grid: golden section on ``log lam`` between the grid
    neighbours of the choice (above ``lam_floor`` where given: the low-rank curves are trusted
    only there), kept where it beats the grid's best."""
    powers, extra = _POWERS[rule], _EXTRA[rule]
    lo, hi = ll[torch.maximum(best - 1, lo_i)], ll[torch.minimum(best + 1, hi_i)]
    if lam_floor is not None:  # refine only where the low-rank curves are trusted
        lo = torch.maximum(lo, lam_floor.to(lo.device, _F64).log()[:, None])

    def f(s):
        lm = s.exp()[..., None]
        return _score(sp, rule, lm, sp.field_sums(lm, powers, extra), s2, target)[..., 0]

    s_best, f_best = _golden(f, lo, hi, REFINE_STEPS)
    grid_best = torch.gather(score, -1, best[..., None])[..., 0]
    better = f_best < grid_best
    return torch.where(better, s_best.exp(), lam)


def _warn_if_at_low_end(rule, best, first, grid, lams_t) -> None:
    """A ModelWarning for the fields whose choice is the smallest candidate: no optimum inside
    the grid."""
    first_i = torch.zeros_like(best) if first is None else first[:, None].expand_as(best)
    if grid is not None:
        first_i = lams_t.argmin().expand_as(best)
    low_end = best == first_i
    if bool(low_end.any()):
        warnings.warn(f"choose_lam: for {int(low_end.sum())}/{low_end.numel()} field(s) the {rule} "
                      f"choice is the smallest candidate lam ({float(lams_t[first_i[low_end][0]]):.3g}):"
                      " the rule found no optimum inside its grid, and the estimate is likely "
                      "noise-dominated. Typical causes: a prior far from the data (try "
                      "prior='consensus'), nearly noiseless data (give a fixed lam), or a grid "
                      "that does not reach low enough (pass lams)", ModelWarning, stacklevel=4)


def _at_floor(rule, trusted, lam_g, best, none):
    """The fields whose choice may lie below the smallest trusted candidate (G, B) bool."""
    smallest = torch.where(trusted, lam_g, torch.full_like(lam_g, math.inf)).amin(-1)
    chosen = torch.gather(lam_g, -1, best[..., None])[..., 0]
    cut = (~trusted).any(-1)  # some candidates lie below the floor
    if rule == "discrepancy":
        # Met: the root lies above the largest satisfying candidate, inside the trusted
        # range. Unmet with candidates below the floor: the bound may be met there.
        return cut & none
    return cut & (chosen <= smallest)
