"""The Bayesian criteria of placement (SPEC §7, §8): the weight ``lam = sigma^2 h / prior_std^2``
or a smooth prior's precision ``Lam = sigma^2 h C^-1`` from the noise and the prior, and the
criterion in the posterior's units from that of ``G_S + lam I``."""

from __future__ import annotations

import math

import torch

from ..networks import Network
from ..validate import check_covariance as _check_cov
from .priors import _positive as _check_positive
from .priors import _Prior, prior_covariance


def _check_bayes(sigma, prior_std, lam, criterion: str, h: float, prior_length=None,
                 prior_cov=None, n: int = 0):
    """``(lam, s2, prior)``: with ``sigma`` the noise variance per unit weight ``s2 = sigma^2 h``
    and either the white Bayesian weight ``lam = s2 / prior_std^2`` (SPEC §7; ``prior`` None) or,
    with ``prior_length`` / ``prior_cov``, ``lam`` None and ``prior`` the checked specification
    of the prior covariance (SPEC §8, smooth priors; built per network by :func:`_make_prior`).
    Without ``sigma``: ``(lam or 1e-6, None, None)``."""
    smooth = prior_length is not None or prior_cov is not None
    if sigma is None:
        if smooth or prior_std is not None:
            given = [name for name, v in (("prior_std", prior_std), ("prior_length", prior_length),
                                          ("prior_cov", prior_cov)) if v is not None]
            raise ValueError(f"{' and '.join(given)} need{'s' if len(given) == 1 else ''} sigma= "
                             "(the noise standard deviation per sample): a prior only enters the "
                             "Bayesian criteria (SPEC §7, §8)")
        return (1e-6 if lam is None else lam), None, None
    if criterion == "trace":
        raise ValueError("sigma= applies to the sampled-Gramian criteria 'dopt', 'aopt', 'eopt'; "
                         "'trace' (the continuous Gramian) has no noise model")
    if lam is not None:
        raise ValueError("give either lam or sigma (with prior_std), not both: with noise the "
                         "weight is lam = sigma^2 h / prior_std^2 (SPEC §7)")
    sigma = _check_positive(sigma, "noise level sigma")
    s2 = sigma**2 * h
    if prior_cov is not None:
        if prior_length is not None:
            raise ValueError("give either prior_length (the squared-exponential prior) or "
                             "prior_cov (a covariance matrix), not both")
        if prior_std is not None:
            raise ValueError("prior_std must not be given with prior_cov: the covariance "
                             "already carries the field's scale")
        return None, s2, {"kind": "covariance", "C": _check_cov(prior_cov, n)}
    prior_std = _check_positive(1.0 if prior_std is None else prior_std,
                                "prior standard deviation prior_std")
    if prior_length is not None:
        length = _check_positive(prior_length, "prior correlation length prior_length")
        return None, s2, {"kind": "squared-exponential", "length": length, "std": prior_std}
    return s2 / prior_std**2, s2, None


def _make_prior(prior: dict, s2: float, net: Network, V: torch.Tensor) -> _Prior:
    """The prior precision ``Lam = s2 C^-1`` of one network in its modal coordinates."""
    if prior["kind"] == "covariance":
        C, info = prior["C"], {"prior": "covariance"}
    else:
        C = prior_covariance(net, prior["length"], prior["std"])
        info = {"prior": "squared-exponential", "prior_length": prior["length"],
                "prior_std": prior["std"]}
    return _Prior(C, s2, V, info)


def _bayes_value(v, criterion: str, s2, n: int):
    """Criterion of ``G/s2 + I/prior_std^2`` from that of ``G + lam I`` (same set, SPEC §7)."""
    if s2 is None:
        return v
    if criterion == "dopt":
        return v - n * math.log(s2)
    if criterion == "aopt":
        return v * s2
    return v / s2
