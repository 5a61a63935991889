"""The entry point :func:`choose_lam` (SPEC §7): the route, the spectral data and the rule's
selection, for the fields of a batch together or, with per-field masks, one by one."""

from __future__ import annotations

import math

import torch

from ..layout import received
from ..normal.band import BandSpectrum
from ..observer import Observer, check_number
from .checks import NEEDS_SIGMA, RULES, _check_lams, _check_unmet
from .choice import LamChoice
from .data import _data, spectral_data
from .fields import each_field, field_by_field
from .grid import PER_DECADE
from .lowrank import _choose_lowrank
from .routes import LOWRANK_TOL, _matrix_form, _route
from .select import select_lam
from .spectral import _F64

__all__ = ["choose_lam"]


def choose_lam(obs: Observer, y, rule: str = "gcv", sigma=None, lams=None, prior=None,
               tau: float = 1.0, unmet: str = "gcv", route: str = "auto",
               lowrank_tol: float = LOWRANK_TOL) -> LamChoice:
    """Choose the Tikhonov weight ``lam`` for every field of ``y`` by a rule of SPEC §7.

    Parameters
    ----------
    obs : Observer; its sampled Gramian must fit as a matrix (any form but the sweeps).
    y : (..., M+1, k) measured series (field units), shapes as in :mod:`torchfield.observer`.
        Every field gets its own lam. Fields that share the observer's samples share one
        Gramian (one eigendecomposition serves them all); with per-field masks (a (B, M+1, k)
        mask, or NaNs that differ from field to field) each field is chosen alone on its own
        Gramian, its lam exactly that of ``choose_lam(field_observer(obs, g, b), y[g, b], ...)``
        (:func:`field_observer`; one decomposition per field). ``lams`` is then the union of the
        fields' default grids (one lattice), a field's curves NaN off its own, ``index`` into
        that union and ``dof`` per field, (*batch, n).
    rule : ``"gcv"`` (default), ``"discrepancy"`` (needs ``sigma``), ``"lcurve"`` or
        ``"evidence"`` (``sigma`` known, or profiled out when None).
    sigma : noise standard deviation per sample (field units, > 0): a number, or a tensor
        broadcastable to the batch shape of ``y`` (one per field).
    lams : optional 1-D candidate values (> 0, units of G: s). Given: the rule's exact choice on
        them. None: the default grid (:func:`default_lams`), then refinement off the grid.
    prior : None/"zero", "consensus" or a field, as in :func:`torchfield.reconstruct`.
    tau : the discrepancy principle's safety factor ``tau_d`` (> 0, default 1).
    unmet : what the discrepancy principle does for a field whose residual stays above
        ``tau^2 sigma^2 k sum_m w_m`` at every candidate (even the least-squares residual can:
        it sits only ~N, in units of sigma^2 h, below that target while rho fluctuates by
        ~(2 n_d)^(1/2) across noise draws):

        - ``"gcv"`` (default): such a field gets the GCV rule's lam, computed from the same
          spectral data and refined the same way (equal to ``choose_lam(..., rule="gcv")``);
        - ``"smallest"``: the smallest candidate, the least-squares end of the grid (the
          estimate is then dominated by noise);
        - ``"error"``: raise ValueError.

        A RuntimeWarning names the fields and the fallback; ``info["unmet"]`` marks them.
        Ignored by the other rules (validated all the same).
    route : ``"auto"`` (default), ``"exact"``, ``"band"``, ``"kernel-svd"`` (alias ``"svd"``)
        or ``"lowrank"`` (:func:`resolve_route` with ``rules_only``; ``info["route"]`` says
        which was taken and ``info["route_reason"]`` why). The band route is exact like the
        exact one, without G's eigenvectors: one Householder reduction of G to band form (4/3
        N^3 flops, no O(N^3) back-transformation), G's eigenvalues from the band and two band
        solves per candidate lam (:mod:`torchfield.normal.band`). The kernel-SVD and low-rank routes evaluate every curve
        on a Gramian ``G_r`` with a rigorous bound ``||G - G_r||_2 <= gap`` (kernel-SVD: the
        first J time terms of the kernel form, ``G_J = B_J^T B_J``, :mod:`torchfield.normal.svd`;
        low rank: block Lanczos, :mod:`torchfield.normal.lowrank`) and trust only candidates
        ``lam >= gap / lowrank_tol``, where every curve is that of a Gramian within a relative
        ``lowrank_tol`` of G at that lam. J (the rank) grows until no field's choice sits at
        that floor, or all time terms (the basis cap) are used (an AccuracyWarning then).
        ``info`` gains ``rank``, ``gap``, ``lam_floor``, ``at_floor`` (kernel-SVD also
        ``time_terms``, ``time_terms_max``, ``product_error``).
    lowrank_tol : the tolerance of the kernel-SVD and low-rank routes (> 0, default
        :data:`LOWRANK_TOL`).

    Returns
    -------
    LamChoice with ``lam`` of the batch shape of ``y`` (float64).

    Cost: one eigendecomposition of G (cached on the observer; the band route: one reduction
    per call, and two band solves per field and candidate lam), one
    adjoint sweep over the data (and a forward sweep of a non-zero prior), then O(N) per field
    and candidate lam; the
    discrepancy principle with unmet fields and ``unmet="gcv"`` runs the GCV selection on the
    same spectral data once more (no further sweep).

    Raises
    ------
    TypeError
        If an argument has the wrong type (e.g. ``rule`` not a string).
    ValueError
        On bad input: an unknown rule, route or ``unmet``, a missing or non-positive ``sigma``
        where the rule needs it, non-positive ``lams``, or ``unmet="error"`` with a field the
        discrepancy principle cannot satisfy.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> net, g = tf.grid(4), torch.Generator().manual_seed(0)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> y = obs.observe(tf.gaussian_field(net.positions), noise=0.01, generator=g)
    >>> choice = tf.choose_lam(obs, y, rule="gcv")
    >>> choice.rule, choice.lam.shape, bool(1e-6 < choice.lam < 1e-3)
    ('gcv', torch.Size([]), True)
    """
    if not isinstance(rule, str):
        raise TypeError(f"rule must be a string, one of {list(RULES)}, got {rule!r}")
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r} for choosing lam; choose from {list(RULES)}")
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    if sigma is None and rule in NEEDS_SIGMA:
        raise ValueError(f"the {rule} rule needs the noise level: pass sigma (the noise standard "
                         "deviation per sample, field units)")
    tau = check_number(tau, "tau (the discrepancy safety factor)")
    _check_unmet(unmet)
    grid = None if lams is None else _check_lams(lams)

    # The curves in float64 whatever the observer's dtype: in float32 the residual's
    # cancellation and G's rounded small eigenvalues would pick lam near 1e-10.
    obs, y = received(obs, y)  # NaN samples: lost (SPEC §9)
    lowrank_tol = check_number(lowrank_tol, "lowrank_tol (the low-rank route's tolerance)")
    if obs.sampling.per_field:  # one Gramian per field: each field alone, as its own call would
        return _choose_per_field(obs, y, rule, sigma, grid, prior, tau, unmet, route, lowrank_tol)
    obs = obs.astype(torch.float64)
    route, why = _route(obs, route, rules_only=True)
    if route == "exact":
        ne, g, beta, r0sq, _, lead = spectral_data(obs, y, prior, "exact")
        choice = select_lam(obs, ne.form, g, beta, r0sq, lead, rule, sigma, grid, tau, unmet=unmet)
        choice.info.update(route="exact", route_reason=why)
        return choice
    if route == "band":
        ne = _matrix_form(obs, eigh=False)  # for its coordinates: G is built for the reduction
        b, r0sq, _, lead = _data(obs, y, prior, obs.normal_equations(0.0, "sweep"))
        data = BandSpectrum(ne, b)
        choice = select_lam(obs, ne.form, data.g.clamp_min(0.0), None, r0sq, lead, rule, sigma,
                            grid, tau, unmet=unmet, data=data)
        choice.info.update(route="band", route_reason=why, band_width=data.width)
        return choice
    choice = _choose_lowrank(obs, y, prior, rule, sigma, grid, tau, unmet, lowrank_tol, route)
    choice.info["route_reason"] = why
    return choice


def _choose_per_field(obs, y, rule, sigma, grid, prior, tau, unmet, route, tol) -> LamChoice:
    """:func:`choose_lam` on an observer with per-field masks: every field is chosen alone, on
    its own observer (:func:`field_observer`: its own Gramian, spectrum and default grid), and
    gets exactly the lam of ``choose_lam(field_observer(obs, g, b), y[g, b], ...)``. ``lams`` is
    the union of the fields' grids (one lattice), each field's curves NaN off its own; ``dof``
    is per field, (*batch, n)."""
    y3, p3, sig, lead = field_by_field(obs, y, prior, sigma)
    G, B = y3.shape[:2]
    choices = each_field(obs, G, B, lambda o, g, b: choose_lam(
        o, y3[g, b], rule=rule, sigma=None if sig is None else float(sig[g, b]), lams=grid,
        prior=p3[g, b], tau=tau, unmet=unmet, route=route, lowrank_tol=tol), caller="choose_lam")
    if grid is not None:
        lams, offsets = grid.to(choices[0].lams), [0] * len(choices)
    else:  # one lattice: a field's grid is a run of it
        j = [round(math.log10(float(c.lams[0])) * PER_DECADE) for c in choices]
        j_end = [jj + c.lams.numel() for jj, c in zip(j, choices)]
        lo, hi = min(j), max(j_end)
        lams = torch.pow(10.0, torch.arange(lo, hi, dtype=_F64) / PER_DECADE).to(choices[0].lams.device)
        offsets = [jj - lo for jj in j]

    def curves(name):  # (G, B, n): each field's curve at its place on the union grid
        out = torch.full((G * B, lams.numel()), math.nan, dtype=_F64, device=lams.device)
        for i, (c, o) in enumerate(zip(choices, offsets)):
            v = getattr(c, name)
            v = v.reshape(-1, v.shape[-1])[0]
            out[i, o:o + v.numel()] = v.to(out)
        return lead.out(out.reshape(G, B, -1), tail=1)

    def scalars(get, dtype=None):
        t = torch.stack([torch.as_tensor(get(c)).reshape(()) for c in choices])
        return lead.out(t.reshape(G, B).to(dtype or t.dtype), tail=0)

    info = dict(choices[0].info)
    info.update(n_d=scalars(lambda c: c.info["n_d"]), masks="per-field",
                per_field=[c.info for c in choices])
    routes = sorted({c.info.get("route") for c in choices})
    info["route"] = routes[0] if len(routes) == 1 else "/".join(routes)
    if rule == "discrepancy":
        info.update(unsatisfied=sum(int(c.info["unsatisfied"]) for c in choices),
                    unmet=scalars(lambda c: c.info["unmet"]))
    if "at_floor" in info:
        info["at_floor"] = scalars(lambda c: c.info.get("at_floor", False), torch.bool)
    return LamChoice(
        lam=scalars(lambda c: c.lam, _F64), lams=lams, curve=curves("curve"),
        index=scalars(lambda c: c.index) + lead.out(torch.tensor(offsets).reshape(G, B), tail=0).to(
            choices[0].index.device),
        rule=rule, sigma=None if choices[0].sigma is None else scalars(lambda c: c.sigma, _F64),
        refined=grid is None, rho=curves("rho"), eta=curves("eta"), dof=curves("dof"), info=info)
