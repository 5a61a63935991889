"""The checked arguments of :func:`~torchfield.solvers.reconstruct`, laid out for the solvers: the
options, the weight (lam, a rule's name, or the prior precision of SPEC §8), the (G, B, ...)
series, prior and start in units where the data are of moderate size, and the robots no sensor
observes."""

from __future__ import annotations

import inspect
from dataclasses import dataclass

import torch

from ..layout import received
from ..normal import PriorPrecision
from ..observability import unobservable_robots
from ..observer import Observer, check_number
from ..validate import check_lam
from .cg import _cg
from .checks import _OPTION_CHECKS
from .methods import SOLVERS
from .scaling import _data_scale, _prescaled, _wide_data_scale, _wide_layout, _wide_series


@dataclass
class _Problem:
    """One call of ``reconstruct`` after its checks. ``y``, ``prior`` and ``sigma`` as the lam
    rules read them (``y`` received: NaN samples lost); ``y3``, ``p3``, ``x3`` the series, prior
    and start (G, B, ...) divided by ``scale`` (and ``y3w``, the float64 data as given for a
    float32 observer, or None); ``pre`` and ``scale`` the powers of two that take a result back
    to the data's units; ``mask`` the robots no sensor observes (G, N)."""

    obs: Observer
    y: object
    prior: object
    sigma: object
    lam: object
    rule: str | None
    reg: PriorPrecision | None
    x3: torch.Tensor
    y3: torch.Tensor
    p3: torch.Tensor
    lead: object
    y3w: torch.Tensor | None
    scale: torch.Tensor | None
    pre: torch.Tensor | None
    mask: torch.Tensor


def _checked_arguments(obs, method, options, max_error_bound, unobservable, refine):
    """The solver options, checked and normalised, and ``max_error_bound``; raises on what
    ``reconstruct`` cannot take."""
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    if method not in SOLVERS:
        raise ValueError(f"unknown method {method!r}; choose from {sorted(SOLVERS)}")
    accepted = set(inspect.signature(SOLVERS[method]).parameters) - {"obs", "y3", "lam", "p3", "x3", "ne"}
    if method == "auto":
        accepted = set(inspect.signature(_cg).parameters) - {"obs", "y3", "lam", "p3", "x3", "ne"}
    unknown = set(options) - accepted
    if unknown:
        raise TypeError(f"method {method!r} takes no option(s) {sorted(unknown)}; it accepts "
                        f"{sorted(accepted) or 'none'}")
    options = {k: (_OPTION_CHECKS[k](v) if k in _OPTION_CHECKS and v is not None else v)
               for k, v in options.items()}
    max_error_bound = check_number(max_error_bound, "max_error_bound")
    if unobservable not in ("error", "prior"):
        raise ValueError(f"unobservable must be 'error' or 'prior', got {unobservable!r}")
    if refine is not None and not isinstance(refine, bool):
        raise TypeError(f"refine must be True, False or None, got {refine!r}")
    return options, max_error_bound


def _problem(obs: Observer, y, lam, method, prior, x_init, sigma, prior_cov) -> _Problem:
    """The call laid out for the solvers (:class:`_Problem`)."""
    # Data in a wider dtype than the observer's, far outside its range: powers of two per field
    # before the cast, which would round a float64 1e-42 to a float32 subnormal of a few bits.
    pre = _wide_data_scale(obs, y, per_field=not any(
        getattr(v, "ndim", 0) >= 2 for v in (prior, x_init) if not isinstance(v, str)))
    if pre is not None:
        pre, y, prior, x_init, sigma = _prescaled(pre, y, prior, x_init, sigma, prior_cov is None)
    wide = _wide_series(obs, y)
    obs, y = received(obs, y)  # NaN samples were lost (SPEC §9): a masked observer
    reg = None
    if prior_cov is not None:  # lam I -> Lam = sigma^2 h C^-1 (SPEC §8)
        reg, lam = _prior_precision(obs, lam, sigma, prior_cov, method), 0.0
    elif lam is None:
        lam = 1e-6
    rule = lam if isinstance(lam, str) else None
    start = x_init if x_init is not None else torch.zeros(obs.n)
    x3, y3, _, p3, lead = obs._pair(start, y, 0.0 if rule else lam, prior)
    if rule is None:
        lam = check_lam(lam)
    if x_init is None:
        x3 = p3.clone()
    # float64 data for a float32 observer: the refinement and the certificate use them as given
    y3w = _wide_layout(obs, wide, start, y3)

    # The minimiser is linear in (y, prior): solve for data of unit size and scale back, so
    # that neither the solvers nor the certificate meet under- or overflow (1e-300 or 1e200).
    scale = _data_scale(y3, p3, x3)
    if scale is not None:
        y3, p3, x3 = y3 / scale[..., None, None], p3 / scale[..., None], x3 / scale[..., None]
        if y3w is not None:
            y3w = y3w / scale.to(y3w.device, torch.float64)[..., None, None]
    return _Problem(obs=obs, y=y, prior=prior, sigma=sigma, lam=lam, rule=rule, reg=reg, x3=x3,
                    y3=y3, p3=p3, lead=lead, y3w=y3w, scale=scale, pre=pre,
                    mask=unobservable_robots(obs))


def _refuse_unobservable(pb: _Problem, method: str, unobservable: str) -> None:
    """Raise where robots no sensor observes cannot be served as asked."""
    mask = pb.mask
    if mask.any() and unobservable == "error":
        raise ValueError(_unobservable_message(mask))
    if pb.obs.sampling.per_field and mask.any():
        # a robot unread in one field may be read in another: the prior is right for some only
        raise ValueError(_unobservable_message(mask) + "; with per-field masks reconstruct the "
                         "fields whose sensors lost every sample separately")

    if mask.any() and pb.rule is None and pb.lam == 0 and pb.reg is None and method in ("auto", "direct"):
        raise ValueError(
            "lam = 0 with unobservable robots: G + lam I is exactly singular there. Any lam > 0 "
            "returns exactly the prior on them (unobservable='prior'), or use method='cg', "
            "which works on the observed robots only")


def _rule_inputs(pb: _Problem, options: dict):
    """``(y, prior, sigma)`` for a lam rule: the scaled data where they were scaled (the rule's
    choice is scale-invariant)."""
    if options:
        raise TypeError(f"lam={pb.rule!r} solves through G's eigendecomposition: it takes no "
                        f"solver option(s) {sorted(options)}")
    y, prior, sigma = pb.y, pb.prior, pb.sigma
    if pb.scale is not None:
        y, prior = pb.lead.out(pb.y3, tail=2), pb.lead.out(pb.p3, tail=1)
        if sigma is not None:
            sig = torch.as_tensor(sigma, dtype=torch.float64)
            sigma = sig / pb.lead.out(pb.scale, tail=0).to(sig.device, torch.float64)
    return y, prior, sigma


def _prior_label(prior) -> str | None:
    """The prior as ``info["prior"]`` names it: its name, None, or ``"tensor"``."""
    return prior if isinstance(prior, (str, type(None))) else "tensor"


def _prior_precision(obs: Observer, lam, sigma, prior_cov, method="auto") -> PriorPrecision:
    """``Lam = sigma^2 h C^-1`` for ``prior_cov=C`` (SPEC §8), after refusing what it cannot serve."""
    if lam is not None:
        raise ValueError("lam and prior_cov exclude each other: with a prior covariance C the "
                         "weight is the matrix Lam = sigma^2 h C^-1 (give sigma, not lam)")
    if method not in ("auto", "direct", "cg"):
        raise ValueError(f"method {method!r} does not support prior_cov; use 'auto', 'direct' or 'cg'")
    if sigma is None:
        raise ValueError("prior_cov needs sigma, the noise standard deviation per sample (field "
                         "units): the weight is Lam = sigma^2 h C^-1")
    sigma = check_number(sigma, "sigma (one noise standard deviation for every field, with prior_cov)")
    return PriorPrecision(prior_cov, sigma ** 2 / obs.rate, obs.n)



def _unobservable_message(mask):
    rows = mask.nonzero()[:, -1].unique()
    first = rows[:8].tolist()
    return (f"{int(rows.numel())} robot(s) (first: {first}) lie in connected component(s) with no "
            "accessible robot (or only read robots none of whose samples arrived; on a switching "
            "schedule, no chain of links in time order to a sensor before its last received "
            "sample): nothing they "
            "hold ever reaches a sensor, so they cannot be reconstructed. Read a robot in every "
            "component, or pass unobservable='prior' to "
            "return the prior there (res.unobservable marks them)")
