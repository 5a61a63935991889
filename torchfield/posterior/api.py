""":func:`posterior` (SPEC §7) and its steps: the route and G's spectral data by it, lam (given
or chosen by a rule), sigma (given or by the evidence rule), the mean (CG-refined and certified
on the kernel-SVD and low-rank routes), the variances of the noise model and their error bound.
The formulas are those of :mod:`torchfield.posterior`."""

from __future__ import annotations

import warnings

import torch

from ..errors import AccuracyWarning
from ..layout import received
from ..noise import (
    LOWRANK_TOL,
    RULES,
    LamChoice,
    _check_sigma,
    _data,
    _gram,
    _project,
    _route,
    choose_lam,
    spectral_data,
)
from ..normal import MATRIX_MAX_N, normal_equations
from ..normal.lowrank import LowRankBasis, std_factor
from ..observer import Observer, check_number
from ..solvers import _pcg_certified
from .checks import _check_arguments, _check_lam_arg, _check_samples, _prior_precision
from .iid import _downdate_diagonal, _end_sample_rows, _iid_std_error, _iid_variances
from .result import Posterior

#: Above this many distinct (lam, sigma) pairs, variances come from the squared eigenvectors
#: (one O(N^3) product) instead of one ``inverse_diagonal`` per pair.
_FEW = 4

_F64 = torch.float64


def posterior(obs: Observer, y, lam=None, sigma=None, prior=None, lams=None, noise: str = "weighted",
              unmet: str = "gcv", route: str = "auto", lowrank_tol: float = LOWRANK_TOL,
              prior_cov=None) -> Posterior:
    """The posterior of the initial field given the series ``y`` (SPEC §7).

    Parameters
    ----------
    obs : Observer (any N: the exact route where G fits as a matrix, kernel-SVD or low rank beyond).
    y : (..., M+1, k) measured series (field units).
    lam : the Tikhonov weight (> 0, a number or one per field, units of G: s), or a rule of
        :func:`torchfield.noise.choose_lam` (``"gcv"``, ``"discrepancy"``, ``"lcurve"``,
        ``"evidence"``), or a :class:`~torchfield.noise.LamChoice` already made for ``y``.
        The prior standard deviation is ``(sigma^2 h / lam)^(1/2)``. Not with ``prior_cov``.
    sigma : the noise standard deviation per sample (> 0, field units): a number or one per field
        (one number with ``prior_cov``); or None / ``"evidence"``: chosen per field by the
        evidence rule (SPEC §7, type-II maximum likelihood), which profiles ``s^2 = sigma^2 h``
        at the lam used: ``s^2 = (rho(lam) + lam eta(lam)^2) / n_d`` (= ``2 J(x*) / n_d``,
        ``n_d`` the samples received), so ``sigma = (s^2 / h)^(1/2)``; with ``lam="evidence"``
        this is :class:`~torchfield.noise.LamChoice`'s profiled sigma. ``info["sigma_rule"]``
        says which (``"given"`` or ``"evidence"``). Not with ``prior_cov`` (whose weight
        ``Lam = sigma^2 h C^-1`` needs sigma) or the discrepancy rule (which needs it too).
    prior : None/"zero", "consensus" or a field, as in :func:`torchfield.reconstruct` (the prior
        mean).
    lams : candidate grid passed to :func:`~torchfield.noise.choose_lam` when ``lam`` is a rule.
    noise : the noise model the covariance describes (the mean is ``x*`` either way):
        ``"weighted"`` (default): ``Sigma = sigma^2 h (G + lam I)^-1``, the exact posterior for
        sample variances ``sigma^2 h / w_m`` (``2 sigma^2`` at the two end samples, SPEC §7),
        conservative against the same noise on every sample;
        ``"iid"``: the exact covariance of ``x* - x0`` for ``x0`` from the prior and
        ``e_m ~ N(0, sigma^2 I)`` on every sample, ``Sigma`` minus a rank-2k downdate
        (:mod:`torchfield.posterior`); its intervals are calibrated for the noise of SPEC §2.
    unmet : passed to :func:`~torchfield.noise.choose_lam` when ``lam`` is a rule (what the
        discrepancy principle does where no lam meets its bound; default ``"gcv"``).
    route : ``"auto"`` (default: exact where G fits as a matrix; beyond, kernel-SVD where it
        applies and ``r k < N``, low rank otherwise), ``"exact"``, ``"kernel-svd"`` (alias
        ``"svd"``) or ``"lowrank"`` (:func:`torchfield.noise.resolve_route`). The kernel-SVD
        and low-rank routes grow their Gramian ``G_r`` (time terms of ``B``, resp. Lanczos
        vectors) until ``||G - G_r||_2 <= lowrank_tol * lam``: variances, draws and the
        covariance are those of ``G_r`` (``std_error`` bounds the relative error of ``std``:
        about ``lowrank_tol / 2`` for ``noise="weighted"``, looser for ``"iid"``), the mean is
        CG on G itself, certified (``info["mean_error_bound"]``).
    lowrank_tol : the tolerance of the kernel-SVD and low-rank routes (> 0).
    prior_cov : the prior covariance ``C`` of x0, (N, N) symmetric positive definite in field
        units^2 (e.g. :func:`torchfield.placement.prior_covariance`; SPEC §8, "Smooth priors"), in
        place of ``lam``: ``lam I`` becomes ``Lam = sigma^2 h C^-1``, so ``mean = (G + Lam)^-1
        (b0 + Lam prior)`` and ``std_i = (sigma^2 h diag((G + Lam)^-1)_i)^(1/2)``. Route
        ``exact`` only (G + Lam as a dense or modal matrix; not ``rows``, kernel-SVD or low rank).

    Returns
    -------
    Posterior: exact mean, per-robot std, covariance (small N), draws and credible intervals.

    Cost: that of :func:`~torchfield.noise.choose_lam` (one eigendecomposition, one data sweep);
    ``"iid"`` adds k states swept over [0, T], their projection onto G's eigenbasis, and one
    unprojection of 2k vectors per network (one lam and sigma for every field) or per field
    (O(k N^2) each in the dense forms).

    Raises
    ------
    TypeError
        If an argument has the wrong type (e.g. ``obs`` not an :class:`~torchfield.Observer`).
    ValueError
        On bad input (a non-positive ``lam`` or ``sigma``, an unknown rule, noise model or
        route), and as :func:`~torchfield.noise.choose_lam` when ``lam`` is a rule.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> net, g = tf.grid(4), torch.Generator().manual_seed(0)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> y = obs.observe(tf.gaussian_field(net.positions), noise=0.01, generator=g)
    >>> post = tf.posterior(obs, y, lam=1e-2, sigma=0.01)
    >>> post.mean.shape, post.cov.shape, bool((post.std > 0).all())
    (torch.Size([16]), torch.Size([16, 16]), True)

    With the smooth prior that placement uses (SPEC §8): every std is below the prior's 0.3.

    >>> C = tf.placement.prior_covariance(net, length=0.2, std=0.3)
    >>> post = tf.posterior(obs, y, sigma=0.01, prior_cov=C)
    >>> bool((post.std < 0.3).all()), post.lam.isnan().item()
    (True, True)
    """
    sigma, noise = _check_arguments(obs, lam, sigma, noise, unmet, prior_cov)
    obs, y = received(obs, y)  # NaN samples: lost (SPEC §9)
    _check_samples(obs, noise, prior_cov)
    # The spectrum and the variances in float64 whatever the observer's dtype: in float32,
    # G's small eigenvalues are rounding noise next to lam.
    out_dtype, obs = obs.dtype, obs.astype(torch.float64)
    tol = check_number(lowrank_tol, "lowrank_tol (the low-rank route's tolerance)")
    asked = route
    reg = _prior_precision(obs, lam, sigma, prior_cov, lams, route) if prior_cov is not None else None
    route, why = _route_of(obs, lam, route, reg)
    ne, lr, b, g, beta, r0sq, p3, lead = _spectrum(obs, y, prior, route, reg, tol)
    G, B = p3.shape[:2]
    N = obs.n
    sig = None if sigma is None else _check_sigma(sigma, lead.shape, G, B)
    choice = _choice(obs, y, lam, sigma, prior, lams, unmet, asked, tol, G * B)
    rule = None if choice is None else choice.rule
    if choice is not None:
        lam_f = choice.lam.to(_F64).reshape(G, B).cpu()
    elif reg is not None:  # the weight is Lam, held by ne
        lam_f = torch.zeros(G, B, dtype=_F64)
    else:
        lam_f = _check_lam_arg(lam, lead.shape, G, B)
    h = 1.0 / obs.rate
    dev = p3.device
    lam_f = lam_f.to(dev)
    info = {"route": route, "route_reason": why, "form": ne.form, "prior_cov": reg is not None,
            "sigma_rule": "evidence" if sigma is None else "given"}
    if lr is not None:
        g, beta = _grow(lr, ne, b, lam_f, tol, route, info)
    sig = _sigma(sig, sigma, choice, g, beta, r0sq, lam_f, obs, h, info).to(dev)
    with torch.no_grad():
        mean3 = _mean(obs, ne, lr, g, beta, y, prior, lam_f, p3, lead, out_dtype, info)
        # One std per network when every field of it has the same lam and sigma.
        shared = bool((lam_f == lam_f[:, :1]).all() and (sig == sig[:, :1]).all())
        lam_s, s2 = (lam_f[:, :1], sig[:, :1] ** 2 * h) if shared else (lam_f, sig ** 2 * h)
        std3, err, Ec, iid_B = _std(obs, ne, lr, g, lam_s, s2, h, noise, route, reg)
    ctx = {"ne": ne, "g": g, "lead": lead, "G": G, "B": B, "n": N, "shared": shared,
           "batched": obs.batched, "s2": s2[..., None], "lam": lam_s[..., None],
           "mean3": mean3, "std3": std3, "noise": noise, "Ec": Ec, "h": h, "iid_B": iid_B}
    if shared:
        std = std3[:, 0] if obs.batched else std3[0, 0]
    else:
        std = lead.out(std3, tail=1)
    std_error = lead.out(err.expand(G, B).contiguous(), tail=0)
    return Posterior(mean=lead.out(mean3.to(out_dtype), tail=1), std=std.to(out_dtype),
                     lam=lead.out(lam_f if reg is None else torch.full_like(lam_f, torch.nan), tail=0),
                     sigma=lead.out(sig, tail=0), rule=rule,
                     choice=choice, noise=noise, std_error=std_error, info=info, _ctx=ctx)


def _route_of(obs: Observer, lam, route: str, reg):
    """``(route, why)``: exact with a prior covariance, else as
    :func:`~torchfield.noise.resolve_route` decides; refuses neither lam nor a prior covariance."""
    if reg is not None:
        return "exact", "a prior covariance: G + Lam held as a matrix (dense or modal form)"
    if lam is None:
        raise ValueError("the posterior needs lam (a number > 0, one per field, or a rule), or "
                         "prior_cov (a prior covariance, with sigma)")
    return _route(obs, route)


def _spectrum(obs: Observer, y, prior, route: str, reg, tol: float):
    """``(ne, lr, b, g, beta, r0sq, p3, lead)`` by the route: the form ``ne`` whose eigenbasis
    holds the spectrum ``g`` and the data's coordinates ``beta`` there. On the kernel-SVD and
    low-rank routes ``lr`` is the Gramian ``G_r`` (None on the exact route) and ``g``, ``beta``
    wait for lam, which sets the rank (``b = b0 - G p`` is kept for them); ``r0sq`` is None
    with a prior covariance (sigma is given there)."""
    lr = b = r0sq = None
    if reg is not None:  # the eigendecomposition of G + Lam, as a form of its own (lam = 0)
        ne_g = normal_equations(obs, 0.0, "matrix", reg)
        ne = ne_g.regularised()
        bg, _, p3, lead = _data(obs, y, prior, ne_g)  # b0 - G p
        g, beta = _project(ne, bg)
    elif route == "exact":
        ne, g, beta, r0sq, p3, lead = spectral_data(obs, y, prior, "exact")
    else:  # lam first (it sets the rank the variances need), then the spectral data
        lr = _gram(obs, route, factor=False, tol=tol)
        ne = LowRankBasis(lr)
        b, r0sq, p3, lead = _data(obs, y, prior, ne)
        g = beta = None
    return ne, lr, b, g, beta, r0sq, p3, lead


def _choice(obs: Observer, y, lam, sigma, prior, lams, unmet, asked: str, tol: float, fields: int):
    """The :class:`~torchfield.noise.LamChoice` behind lam: made by the rule ``lam`` names, or the
    one given (for the ``fields`` fields of y); None where lam is given as numbers."""
    if isinstance(lam, str):
        if lam not in RULES:
            raise ValueError(f"unknown rule {lam!r} for choosing lam; choose from {list(RULES)} "
                             "or give a number > 0")
        return choose_lam(obs, y, rule=lam, sigma=sigma, lams=lams, prior=prior, unmet=unmet,
                          route=asked, lowrank_tol=tol)
    if isinstance(lam, LamChoice):
        if lam.lam.numel() != fields:
            raise ValueError(f"the LamChoice holds {lam.lam.numel()} fields, y has {fields}")
        return lam
    return None


def _grow(lr, ne, b, lam_f, tol: float, route: str, info: dict):
    """``(g, beta)`` of the kernel-SVD or low-rank Gramian ``G_r``, grown until ``||G - G_r||_2 <=
    tol * lam`` for every network's smallest lam (warned where its limit stops it short)."""
    lr.grow(target_gap=tol * lam_f.amin(-1))
    g, beta = _project(ne, b)
    info.update(rank=lr.rank, gap=lr.gap.clone(), lowrank_tol=tol)
    if route == "kernel-svd":
        info.update(time_terms=lr.J, time_terms_max=lr.r, product_error=lr.product_error)
    if lr.maxed and bool((lr.gap > tol * lam_f.amin(-1)).any()):
        warnings.warn(f"posterior: the {lr.name} ({lr.limit}) is within "
                      f"{float(lr.gap.max()):.3g} of G, more than lowrank_tol = {tol:g} times "
                      f"the smallest lam ({float(lam_f.min()):.3g}): std_error says how far "
                      "the std can be trusted", AccuracyWarning, stacklevel=3)
    return g, beta


def _sigma(sig, sigma, choice, g, beta, r0sq, lam_f, obs: Observer, h: float, info: dict):
    """sigma (G, B) float64: ``sig``, the one given; else the sigma the rule's choice was made
    with; else by the evidence rule at lam (``info["sigma_rule"]`` says which)."""
    if sigma is None and choice is not None and choice.sigma is not None and choice.rule != "evidence":
        info["sigma_rule"] = "given"
        return choice.sigma.to(_F64).reshape(lam_f.shape).cpu()  # the sigma lam was chosen with
    if sigma is None:
        return _evidence_sigma(g, beta, r0sq, lam_f, obs.sampling.received(), h)
    return sig


def _evidence_sigma(g, beta, r0sq, lam_f, n_d: int, h: float) -> torch.Tensor:
    """sigma (G, B) by the evidence rule at lam (SPEC §7): the profiled ``s^2 = (rho + lam eta^2) /
    n_d`` with ``rho + lam eta^2 = ||r0||_w^2 - S_1``, ``S_1 = sum_i beta_i^2 / (g_i + lam)``, and
    ``sigma = (s^2 / h)^(1/2)``."""
    lam = lam_f.to(beta.device, _F64)[..., None]
    S1 = (beta * beta / (g[:, None, :] + lam)).sum(-1)
    q = (r0sq.to(_F64) - S1).clamp_min(0.0)
    if bool((q <= 0).any()):
        raise ValueError("sigma by the evidence rule needs data that the estimate does not fit "
                         f"exactly: {int((q <= 0).sum())} field(s) have no residual at this lam; "
                         "give sigma")
    return (q / (n_d * h)).sqrt()


def _mean(obs: Observer, ne, lr, g, beta, y, prior, lam_f, p3, lead, out_dtype, info: dict):
    """The mean ``x*`` (G, B, N) float64 from the spectrum; on the kernel-SVD and low-rank routes
    (``lr`` not None) refined by CG on G itself and certified (warned where it is not)."""
    mean3 = p3.to(_F64) + ne.unproject((beta / (g[:, None, :] + lam_f[..., None])).to(ne.dtype)).to(_F64)
    if lr is None:
        return mean3
    mean3 = _refine_mean(obs, lr, y, prior, lam_f, p3, mean3, info, lead)
    bound = info["mean_error_bound"]
    if out_dtype != _F64:  # the float64 mean rounded to the observer's dtype
        r = (mean3.to(out_dtype).to(_F64) - mean3).norm(dim=-1) / mean3.norm(dim=-1).clamp_min(1e-300)
        bound = info["mean_error_bound"] = bound + lead.out(r, tail=0)
    if bool((bound > 1e-3).any()):
        warnings.warn(f"posterior: the mean of {int((bound > 1e-3).sum())} field(s) is not "
                      f"certified (error bound up to {float(bound.max()):.2g}); raise lam",
                      AccuracyWarning, stacklevel=3)
    return mean3


def _refine_mean(obs, lr, y, prior, lam_f, p3, x3, info, lead):
    """The low-rank route's mean: CG on ``(G + lam I) x = b`` itself (per-field lam), started at
    the rank-r solution and preconditioned by ``(G_r + lam I)^-1`` (eigenvalues of the
    preconditioned matrix within ``1 -+ gap / lam``: a few iterations), then certified."""

    _, y3, _, _, _ = obs._pair(torch.zeros(obs.n, dtype=obs.dtype), y, 0.0, prior)
    x, iters, _, bound = _pcg_certified(obs, lr.ne, y3, lam_f, p3, x3,
                                        lambda r: lr.apply_inverse(r, lam_f))
    info.update(mean_error_bound=lead.out(bound, tail=0), mean_iterations=lead.out(iters, tail=0))
    return x


def _std(obs: Observer, ne, lr, g, lam_s, s2, h: float, noise: str, route: str, reg):
    """``(std3 (G, b, N), std_error (G, b), Ec, iid_B)`` of the noise model for lam_s and
    ``s2 = sigma^2 h`` (G, b): the end samples' rows in G's eigenbasis (``noise="iid"`` on the
    grid) or the per-robot times' ``B`` (:func:`~torchfield.posterior.iid._iid_variances`), else
    None, kept for the covariance and the draws."""
    var = _variances(ne, g, lam_s, lam_s.shape[0])  # (G, 1 or B, N)
    Ec = iid_B = None
    if noise == "iid" and obs.sampling.irregular:  # no end-sample downdate: the full sum
        if route != "exact":
            raise ValueError("noise='iid' with per-robot sample times needs G as a matrix "
                             f"(the exact route, N <= {MATRIX_MAX_N}); this posterior takes "
                             f"the {route!r} route: use noise='weighted'")
        var, iid_B = _iid_variances(obs, ne, g, lam_s, h)
    elif noise == "iid":
        Ec = ne.project(_end_sample_rows(obs).to(ne.dtype)).to(_F64)  # (G, 2k, r)
        down = _downdate_diagonal(ne, g, Ec, lam_s)
        if route != "exact":
            err = _iid_std_error(lr, var, down, lam_s, h)
        var = var - (h / 4) * down
    elif route != "exact":
        err = std_factor(lr.gap[:, None], lam_s) - 1.0  # (G, b)
    std3 = (s2[..., None] * var.clamp_min(0.0)).sqrt()  # (G, b, N)
    if route == "exact":
        err = _exact_std_error(obs, lam_s, reg)
    return std3, err, Ec, iid_B


def _exact_std_error(obs: Observer, lam_s, reg) -> torch.Tensor:
    """The exact route's std bound (G, b): exact to rounding for G of the propagator's own
    products, else from their error ``eps_P``."""
    P = obs.propagator
    eps_P = P.product_error(obs.T)
    lam_lo = lam_s if reg is None else torch.full_like(lam_s, reg.min)  # <= lambda_min(Lam)
    # ||G_P - G|| <= 2 eps_P sum_m max_a W_ma: T on a grid (SPEC §3, §13)
    Tw = float(obs.weights.double().sum()) if obs.sampling.irregular else obs.T
    return torch.zeros_like(lam_s) if not eps_P else std_factor(
        torch.full_like(lam_s, 2 * eps_P * Tw), lam_lo) - 1.0


def _variances(ne, g, lam_u, G):
    """diag((G + lam I)^-1) for lam_u (G, U) distinct values: (G, U, N)."""
    U = lam_u.shape[1]
    if U <= _FEW or ne.form in ("rows", "lowrank"):
        out = torch.empty(G, U, ne.n, dtype=_F64, device=ne.device)
        for j in range(U):
            col = lam_u[:, j]
            for lv in col.unique():
                sel = col == lv
                out[sel, j] = ne.shift(float(lv)).inverse_diagonal().to(_F64)[sel]
        return out
    # Squared eigenvectors in physical coordinates, once: Q[g, j, i] = E_ij^2.
    n = ne.n
    eye = torch.eye(n, dtype=ne.dtype, device=ne.device).expand(G, n, n)
    E = ne.unproject(eye).to(_F64)  # row j: eigenvector j (in the form's order) at the robots
    Q = E * E
    return torch.matmul(1.0 / (g[:, None, :] + lam_u[..., None]), Q)
