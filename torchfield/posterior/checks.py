"""The checks of what :func:`~torchfield.posterior.posterior` is given: the observer and its
samples, the noise model, sigma (or the evidence rule for it), lam, and the prior covariance
with what it cannot serve (SPEC §7, §8 "Smooth priors", §13)."""

from __future__ import annotations

import torch

from ..noise import RULES, LamChoice, _check_unmet
from ..observer import Observer, check_choice, check_number
from ..solvers import _prior_precision as solvers_prior_precision

#: The noise models :func:`~torchfield.posterior.posterior` can describe (SPEC §7; see
#: :mod:`torchfield.posterior`).
NOISE = ("weighted", "iid")

_F64 = torch.float64


def _check_arguments(obs, lam, sigma, noise, unmet, prior_cov):
    """``(sigma, noise)`` checked: sigma None where the evidence rule chooses it (``None`` or
    ``"evidence"``), refused beside what needs it (a prior covariance, the discrepancy rule)."""
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    by_evidence = sigma is None or (isinstance(sigma, str) and sigma == "evidence")
    if isinstance(sigma, str) and not by_evidence:
        raise ValueError(f"sigma={sigma!r}: give the noise standard deviation (a number > 0, or one "
                         "per field), or None / 'evidence' to choose it by the evidence rule")
    if by_evidence:
        if prior_cov is not None:
            raise ValueError("prior_cov needs the noise level sigma (its weight is Lam = sigma^2 h "
                             "C^-1): give sigma, or lam instead of prior_cov to choose sigma by the "
                             "evidence rule")
        if isinstance(lam, str) and lam == "discrepancy" or isinstance(lam, LamChoice) and \
                lam.rule == "discrepancy" and lam.sigma is None:
            raise ValueError("the discrepancy rule needs the noise level sigma: give sigma, or "
                             "choose lam by 'gcv', 'lcurve' or 'evidence' to have sigma from the "
                             "evidence rule")
        sigma = None
    noise = _check_noise(noise)
    _check_unmet(unmet)
    return sigma, noise


def _check_samples(obs: Observer, noise: str, prior_cov) -> None:
    """Refuse the samples the posterior cannot describe: per-field masks, and per-robot times
    with both the iid model and a prior covariance."""
    if noise == "iid" and obs.sampling.irregular and prior_cov is not None:
        raise ValueError("noise='iid' with per-robot sample times takes lam (the prior "
                         "sigma^2 h / lam I), not prior_cov: use noise='weighted' with prior_cov")
    if obs.sampling.per_field:
        raise ValueError("the posterior needs one mask shared by the fields (each per-field mask "
                         "has its own Gramian): call it per field, with obs.masked(mask[b])")


def _check_noise(noise) -> str:
    return check_choice(noise, NOISE, "noise model (of the posterior)",
                        " ('weighted': variances sigma^2 h / w_m, SPEC §7; 'iid': the same "
                        "sigma^2 on every sample)")


def _check_lam_arg(lam, lead_shape, G, B):
    """A number > 0 or a per-field tensor > 0 -> (G, B) float64."""
    if isinstance(lam, (bool, bytes, complex)):
        raise TypeError(f"lam must be a number > 0, a per-field tensor or a rule name {list(RULES)}, "
                        f"got {lam!r}")
    if isinstance(lam, torch.Tensor) and lam.numel() != 1:
        t = lam.detach().to(_F64).cpu()
        if not (torch.isfinite(t).all() and (t > 0).all()):
            raise ValueError("lam must be finite and > 0 for every field (the prior variance "
                             "sigma^2 h / lam must be finite)")
        try:
            return t.expand(lead_shape).reshape(G, B).clone()
        except RuntimeError:
            raise ValueError(f"lam of shape {tuple(t.shape)} does not match the fields' batch shape "
                             f"{tuple(lead_shape)}") from None
    v = check_number(lam, "lam (the Tikhonov weight; the prior variance is sigma^2 h / lam)")
    return torch.full((G, B), v, dtype=_F64)


def _prior_precision(obs, lam, sigma, prior_cov, lams, route):
    """``Lam = sigma^2 h C^-1`` for ``prior_cov=C`` (as :func:`torchfield.reconstruct`), refusing
    what the posterior cannot serve with it."""
    if lams is not None:
        raise ValueError("lams (a lam grid for a rule) does not apply with prior_cov, whose weight "
                         "is Lam = sigma^2 h C^-1")
    if route not in ("auto", "exact"):
        raise ValueError(f"route={route!r} does not support prior_cov: the posterior with a prior "
                         "covariance holds G + Lam as a matrix (route 'auto' or 'exact')")
    return solvers_prior_precision(obs, lam, sigma, prior_cov)
