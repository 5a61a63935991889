"""The entry point :func:`reconstruct` (SPEC §3): its arguments checked and laid out, the solve
of the chosen method (or of a lam rule), the certificate, and the :class:`Reconstruction`."""

from __future__ import annotations

import math
import time

import torch

from ..errors import AccuracyWarning
from ..noise import each_field, field_by_field
from ..normal import normal_equations
from ..observer import Observer
from ..propagators import check_solve_work
from .certificate import _certified, _warn_if_uncertified
from .cg import _default_tol, _dot
from .checks import _check
from .methods import SOLVERS
from .problem import (
    _checked_arguments,
    _prior_label,
    _Problem,
    _problem,
    _refuse_unobservable,
    _rule_inputs,
)
from .refine import REFINE_INNER_ITER, REFINE_OUTER_ESTIMATE, _refined
from .result import Reconstruction
from .rules import _reconstruct_with_rule
from .scaling import _unscaled

__all__ = ["reconstruct"]


def reconstruct(obs: Observer, y, lam=None, method: str = "auto", prior=None, x_init=None,
                sigma=None, refine=None, max_error_bound: float = 1e-3,
                unobservable: str = "error", prior_cov=None, **options) -> Reconstruction:
    """Reconstruct the initial field from the accessible robots' series ``y`` (SPEC §3).

    Parameters
    ----------
    obs : Observer
    y : (..., M+1, k) tensor, the measured series (see :mod:`torchfield.observer` for shapes).
    lam : Tikhonov weight (a number >= 0; default 1e-6), or a rule that chooses it per field from
        the data (SPEC §7): ``"gcv"``, ``"discrepancy"`` (needs ``sigma``), ``"lcurve"``,
        ``"evidence"``. Not with ``prior_cov``. Each field gets its own lam (with per-field
        masks each field is chosen and solved alone, on its own Gramian:
        :func:`torchfield.choose_lam`).
    method : ``"auto"`` (default), ``"cg"``, ``"direct"``, ``"lbfgs"`` or ``"adam"``.
    prior : ``None``/``"zero"`` (the paper), ``"consensus"`` (the mean of the accessible robots
        at t = T), or a field broadcastable to x0 (with ``prior_cov``: the prior mean ``x_prior``).
    x_init : starting point of the iterative methods (default: the prior).
    sigma : the noise level (field units), for the lam rules that need it and ``prior_cov``.
    refine : mixed-precision refinement (float32 products, float64 residuals); default True
        for float32 observers and cg/direct/auto.
    max_error_bound : fields whose ``error_bound`` exceeds it are not ``converged`` and an
        :class:`AccuracyWarning` says so, with the remedies that apply to the run (raise lam;
        float64 for a float32 observer; more iterations for an iterative method; another rule,
        or a given lam, where a rule chose one too small to certify).
    unobservable : ``"error"`` (default) refuses a network with a component that holds no
        accessible robot; ``"prior"`` returns the prior there and marks it (with ``prior_cov``
        the exact minimiser there: the prior mean conditioned, through C, on the rest).
    prior_cov : a Gaussian prior covariance ``C`` of x0, (N, N) symmetric positive definite in
        field units^2 (e.g. :func:`torchfield.placement.prior_covariance`, the prior placement
        places by; SPEC §8, "Smooth priors"), with ``sigma`` (one number, > 0): ``lam I`` is
        replaced by ``Lam = sigma^2 h C^-1`` (h = 1 / rate), so ``x0`` is the posterior mean
        ``(G + Lam)^-1 (b0 + Lam prior)``. Methods ``auto``, ``direct`` (dense or modal form)
        and ``cg``; not with a ``lam``.
    options : solver options: ``tol``, ``max_iter``, ``log_every``; ``cg``: ``operator``,
        ``stall``, ``sync_every``, ``progress``; ``lbfgs``: ``history_size``, ``operator``;
        ``adam``: ``lr``, ``operator``, ``sync_every``, ``progress``. ``progress``: a bar on
        stderr (default: only when stderr is a terminal, or ``$TORCHFIELD_PROGRESS=1``).

    Returns
    -------
    Reconstruction, with ``x0`` of shape (..., N) and per-field diagnostics.

    Raises
    ------
    ValueError / TypeError on bad input; DivergenceError on NaN/inf or a singular problem.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.grid(4)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> x_true = tf.gaussian_field(net.positions)
    >>> res = tf.reconstruct(obs, obs.observe(x_true), lam=1e-6)
    >>> res.x0.shape, res.converged.item(), bool(res.relative_error(x_true) < 0.1)
    (torch.Size([16]), True, True)

    With the smooth prior of SPEC §8 (``Lam = sigma^2 h C^-1`` in place of ``lam I``):

    >>> C = tf.placement.prior_covariance(net, length=0.2, std=0.3)
    >>> res = tf.reconstruct(obs, obs.observe(x_true), prior_cov=C, sigma=0.01)
    >>> res.route, res.converged.item(), res.lam.isnan().item()
    ('direct/modal', True, True)
    """
    options, max_error_bound = _checked_arguments(obs, method, options, max_error_bound,
                                                  unobservable, refine)
    pb = _problem(obs, y, lam, method, prior, x_init, sigma, prior_cov)
    _refuse_unobservable(pb, method, unobservable)
    t0 = time.perf_counter()
    if pb.rule is None:
        res = _solve(pb, method, refine, options, t0, max_error_bound)
    else:
        y_r, prior_r, sigma_r = _rule_inputs(pb, options)
        if pb.obs.sampling.per_field:  # one Gramian per field: each field alone, at its own lam
            res = _rule_per_field(pb.obs, pb.y3 if pb.y3w is None else pb.y3w, pb.p3, pb.rule,
                                  sigma_r, pb.lead, method, t0, max_error_bound, unobservable)
        else:
            res = _reconstruct_with_rule(pb.obs, y_r, pb.y3, pb.rule, sigma_r, pb.p3, pb.lead,
                                         pb.mask, method, t0, max_error_bound, prior_r, pb.y3w)
        res.info["prior"] = _prior_label(pb.prior)
    res = _unscaled(_unscaled(res, pb.scale, pb.lead, max_error_bound), pb.pre, None, max_error_bound)
    _warn_if_uncertified(res, max_error_bound)
    return res


def _solve(pb: _Problem, method: str, refine, options: dict, t0: float,
           max_error_bound: float) -> Reconstruction:
    """A fixed lam (or prior precision): the method's solve, its certificate and its result."""
    refine, ne = _normal_equations(pb, method, refine, options)
    obs, y3, p3, lam = pb.obs, pb.y3, pb.p3, pb.lam
    with torch.no_grad():
        x, iters, history, extra, (obs_c, ne_c, y3c, p3c, x_c) = _run(pb, method, refine, ne, options)
        if pb.mask.any() and pb.reg is None:  # exactly the prior where nothing was observed
            m3 = pb.mask.to(x.device)[:, None, :]
            x = torch.where(m3, p3, x)
            x_c = torch.where(m3, p3c, x_c)
        residual, bound, floor, gnorm = _certified(obs_c, ne_c, y3c, lam, p3c, x_c, x, max_error_bound)
        # J in residual form (one forward sweep: no cancellation near the minimum); the
        # gradient is -(b - A x), whose norm the certificate has just computed.
        J, _ = obs._objective(x, y3, lam, p3)
        if pb.reg is not None:
            J = J + 0.5 * _dot(x - p3, pb.reg.apply(x - p3))
    final = int(iters.max()) if iters.numel() else 0
    _check(x, f"{method} result", final)
    _check(J, f"{method} objective", final)
    tol = options.get("tol") or _default_tol(obs_c.dtype)
    converged = (residual <= torch.maximum(torch.full_like(residual, tol), 4 * floor)) & \
        (bound <= max_error_bound)
    seconds = time.perf_counter() - t0
    hist = torch.stack([*history, J]) if history else J[None]
    return _result(pb, method, ne, options, extra, x, J, hist, iters, gnorm, residual, bound,
                   converged, seconds)


def _normal_equations(pb: _Problem, method: str, refine, options: dict):
    """``(refine, ne)``: whether float32 refinement runs (default: float32 observers and
    cg/direct/auto) and the normal equations the method works on, after refusing a matrix-free
    solve whose sweeps would take minutes."""
    obs = pb.obs
    refine = (obs.dtype == torch.float32 and method in ("auto", "cg", "direct")) if refine is None else refine
    if refine and method in ("lbfgs", "adam"):
        raise ValueError("refine=True applies to the auto, cg and direct methods")
    operator = options.get("operator", "auto")
    form = "matrix" if method == "direct" else obs._operator_form(operator) if method == "cg" else "auto"
    ne = normal_equations(obs, pb.lam, form, pb.reg)
    if ne.form == "sweep":  # matrix-free: a forward and an adjoint sweep per iteration
        # refinement: every float64 step (2 sweeps) is preconditioned by up to REFINE_INNER_ITER
        # float32 CG iterations (2 sweeps each); REFINE_OUTER_ESTIMATE steps is a floor
        sweeps = (REFINE_OUTER_ESTIMATE * (2 + 2 * REFINE_INNER_ITER)
                  if refine and obs.dtype != torch.float64 else None)
        check_solve_work(obs.propagator, f"reconstruct(method={method!r}) by matrix-free sweeps"
                         + (" with float64 refinement" if sweeps else ""), options.get("max_iter"),
                         sweeps=sweeps)
    return refine, ne


def _run(pb: _Problem, method: str, refine, ne, options: dict):
    """The method's solve: ``(x, iterations, J history, info, certified)``, ``certified`` the
    observer, normal equations, data, prior and field the certificate reads (float64 where
    refinement ran, or where the data came in float64 for a float32 observer)."""
    obs, y3, p3, x3, lam = pb.obs, pb.y3, pb.p3, pb.x3, pb.lam
    if refine and obs.dtype != torch.float64:
        obs64 = obs.astype(torch.float64)
        # once: the float64 data sweep is memoised on them
        y64, p64 = y3.double() if pb.y3w is None else pb.y3w, p3.double()
        x64, iters, extra, ne64 = _refined(method, obs, obs64, y3, lam, p3, x3, ne, options, y64, p64)
        return x64.to(obs.dtype), iters, [], extra, (obs64, ne64, y64, p64, x64)
    x, iters, history, extra = SOLVERS[method](obs, y3, lam, p3, x3, ne, **options)
    if pb.y3w is None:
        return x, iters, history, extra, (obs, ne, y3, p3, x)
    # certified against the float64 data as given, in float64
    obs_c = obs.astype(torch.float64)
    ne_c = normal_equations(obs_c, lam, ne.form, pb.reg)
    return x, iters, history, extra, (obs_c, ne_c, pb.y3w, p3.double(), x.double())


def _result(pb: _Problem, method, ne, options, extra, x, J, hist, iters, gnorm, residual, bound,
            converged, seconds) -> Reconstruction:
    """The :class:`Reconstruction` of a solve at a fixed lam, in the layout of ``y``."""
    lead, mask, reg = pb.lead, pb.mask, pb.reg
    route = extra.pop("route", None) or (
        f"{'direct' if method == 'auto' and ne.has_matrix else 'cg' if method == 'auto' else method}"
        f"/{ne.form if method != 'direct' else extra.get('form', ne.form)}")
    return Reconstruction.from_fields(
        lead, x=x, method=method, objective=J, grad_norm=gnorm.to(x.device, x.dtype),
        residual=residual.to(x.device), error_bound=bound.to(x.device), iterations=iters,
        converged=converged.to(x.device), history=hist, seconds=seconds,
        lam=torch.full(J.shape, math.nan if reg is not None else pb.lam, dtype=torch.float64,
                       device=x.device),
        unobservable=(mask if pb.obs.batched else mask[0]).to(x.device) if mask.any() else None,
        **{"route": route, "propagator": pb.obs.propagator_name, "options": options,
           "form": ne.form, "operator": _label(extra.pop("operator", ne.form)), **extra,
           "prior": _prior_label(pb.prior), "prior_cov": reg is not None})


def _label(form: str) -> str:
    """The user's word for how products with G were formed: ``sweep`` or ``gramian``."""
    return "sweep" if form == "sweep" else "gramian"


def _rule_per_field(obs, y3, p3, rule, sigma, lead, method, t0, max_error_bound, unobservable):
    """``lam=rule`` on an observer with per-field masks (one Gramian per field): every field is
    reconstructed alone on its own observer (:func:`~torchfield.noise.field_observer`), at the
    lam the rule chooses for it, exactly as ``reconstruct(field_observer(obs, g, b), y[g, b],
    lam=rule)`` would; the results are gathered into one :class:`Reconstruction`."""

    _, _, sig, _ = field_by_field(obs, lead.out(y3, tail=2), lead.out(p3, tail=1), sigma)
    G, B = y3.shape[:2]
    # the batch says once below which fields are not certified
    subs = each_field(obs, G, B, lambda o, g, b: reconstruct(
        o, y3[g, b], lam=rule, method=method, prior=p3[g, b],
        sigma=None if sig is None else float(sig[g, b]), max_error_bound=max_error_bound,
        unobservable=unobservable),
        keep=lambda w: not (issubclass(w.category, AccuracyWarning)
                            and "not certified" in str(w.message)))

    def each(get, dtype=None):
        t = torch.stack([torch.as_tensor(get(r)).reshape(()) for r in subs]).reshape(G, B)
        return t if dtype is None else t.to(dtype)

    x = torch.stack([r.x0.reshape(-1) for r in subs]).reshape(G, B, -1)
    J = each(lambda r: r.objective)
    routes = sorted({r.route for r in subs})
    sigmas = None if subs[0].info.get("sigma") is None else lead.out(
        each(lambda r: r.info["sigma"], torch.float64), tail=0)
    return Reconstruction.from_fields(
        lead, x=x, method=method, objective=J, grad_norm=each(lambda r: r.grad_norm),
        residual=each(lambda r: r.residual), error_bound=each(lambda r: r.error_bound),
        iterations=each(lambda r: r.iterations), converged=each(lambda r: r.converged),
        history=J[None], seconds=time.perf_counter() - t0, lam=each(lambda r: r.lam, torch.float64),
        lam_rule=rule, unobservable=None,
        route=routes[0] if len(routes) == 1 else "/".join(routes), propagator=obs.propagator_name,
        form=subs[0].info.get("form"), operator=subs[0].info.get("operator"), rule=rule,
        sigma=sigmas, prior=subs[0].info.get("prior"), masks="per-field",
        per_field=[r.info for r in subs])
