"""The data in G's eigenbasis (:func:`spectral_data`): ``beta = U^T (b0 - G p)`` and the
prior's misfit ``||y - C Phi p||_w^2``, with the warning for a prior far from the data."""

from __future__ import annotations

import warnings

import torch

from ..errors import ModelWarning
from ..normal.lowrank import LowRankBasis
from ..observer import Observer
from .routes import _gram, _matrix_form, resolve_route
from .spectral import _F64


def _data(obs: Observer, y, prior, ne):
    """``b = b0 - G p`` (G, B, N), ``||y - C Phi p||_w^2`` (G, B), the prior (G, B, N), ``lead``."""
    _, y3, _, p3, lead = obs._pair(torch.zeros(obs.n, dtype=obs.dtype), y, 0.0, prior)
    with torch.no_grad():
        b = ne.rhs(y3)
        if bool((p3 != 0).any()):
            b = b - ne.gram(p3)
            r0 = y3 - obs.forward(p3)
        else:
            r0 = y3
        r0 = r0.to(_F64)
        # the received samples' weights W_ma (SPEC §9); w_m alone when every sample arrived
        W = obs.sampling.sample_weights().to(_F64)
        r0sq = ((r0 * r0).sum(-1) * W[:, 0]).sum(-1) if obs.mask is None else (r0 * r0 * W).sum((-2, -1))
        _warn_if_prior_far(obs, y3, r0sq)
    return b, r0sq, p3, lead


#: A prior whose predicted series misses the data by more than this many times the data's own
#: spread (RMS about their mean) is "far": Tikhonov's pull toward it then dominates the estimate.
PRIOR_FAR = 10.0


def _warn_if_prior_far(obs: Observer, y3, r0sq):
    W = obs.sampling.sample_weights().to(_F64)
    y = y3.to(_F64)
    n = obs.sampling.weight_total()
    if n <= 0:
        return
    mean = (y * W).sum((-2, -1)) / n  # (G, B)
    spread = ((((y - mean[..., None, None]) ** 2) * W).sum((-2, -1)) / n).sqrt()
    miss = (r0sq / n).sqrt()
    far = miss > PRIOR_FAR * spread
    if bool(far.any()):
        i = int(far.reshape(-1).nonzero()[0])
        warnings.warn(f"the prior is far from the data for {int(far.sum())}/{far.numel()} field(s): "
                      f"its predicted series misses y by {float(miss.reshape(-1)[i]):.3g} (RMS) while y "
                      f"varies by {float(spread.reshape(-1)[i]):.3g} about its mean "
                      f"{float(mean.reshape(-1)[i]):.3g}, so lam pulls every robot toward the prior. "
                      "Pass prior='consensus' (the accessible robots' mean at t = T) or a prior "
                      "near the data", ModelWarning, stacklevel=4)


def spectral_data(obs: Observer, y, prior=None, route: str = "auto"):
    """The spectral summary of the data every rule and the posterior use (SPEC §7).

    Returns ``(ne, g, beta, r0sq, p3, lead)``: the spectral form of ``G`` (lam = 0; the matrix
    form, or for ``route="lowrank"`` a :class:`~torchfield.normal.lowrank.LowRankBasis`), its
    eigenvalues ``g`` (G, n) clamped at 0 and the data's coordinates ``beta = U^T (b0 - G p)``
    (G, B, n) in the form's order (float64; n = N, or r + N for the low-rank basis),
    ``||y - C Phi p||_w^2`` (G, B), the prior (G, B, N) and the batch layout ``lead`` of ``y``.
    """
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    route = resolve_route(obs, route)
    ne = _matrix_form(obs) if route == "exact" else LowRankBasis(_gram(obs, route))
    b, r0sq, p3, lead = _data(obs, y, prior, ne)
    g, beta = _project(ne, b)
    return ne, g, beta, r0sq, p3, lead


def _project(ne, b):
    with torch.no_grad():
        g, _ = ne.eigh()
        return g.to(_F64).clamp_min(0.0), ne.project(b).to(_F64)
