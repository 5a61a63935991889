"""Choosing q, sigma and a by the marginal likelihood (SPEC §12, "Marginal likelihood").

``log p(y_0 … y_{J-1} | q, sigma, a)`` is the sum of the windows' log-likelihoods the filter
computes anyway; the evidence rule maximises it, as the evidence rule for lam does in §7. On
the fast route the windows' data in the eigenbasis do not depend on the parameters, so one
evaluation is O(N J) after the single eigendecomposition; on the general route it is one pass
of the dense filter. The search: a coarse grid (log q over ``prior variance x [1e-9, 10]``,
log sigma over a decade either side of a difference-based estimate, a in [0, 1]), then a
bounded Powell search from the best grid point.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch

from .fast import make_basis
from .information import dense_filter_step, dense_predict
from .model import Model

__all__ = ["Q_RANGE", "choose_by_evidence", "log_likelihood", "noise_estimate"]

#: log10 range of q over the prior variance searched by the evidence.
Q_RANGE = (-9.0, 1.0)
_F64 = torch.float64


def noise_estimate(windows) -> float:
    """A first guess of sigma: the rms of differences of consecutive received samples over
    sqrt(2) (consensus moves slowly between samples; the noise does not)."""
    num, cnt = 0.0, 0
    for w in windows:
        d = w[:, 1:] - w[:, :-1]
        ok = ~torch.isnan(d)
        num += float((torch.where(ok, d, torch.zeros((), dtype=d.dtype)) ** 2).sum())
        cnt += int(ok.sum())
    if cnt == 0 or num <= 0:
        return 1.0
    return math.sqrt(num / cnt / 2.0)


class _FastData:
    """The windows' data in the shared eigenbasis: independent of (q, sigma, a)."""

    def __init__(self, infos, model):
        first = next(i for i in infos if i.n > 0)
        self.basis = make_basis(first, model.prior, model.L)
        self.d = self.basis.d
        self.win = [(i.n, *self.basis.data(i)) if i.n > 0 else None for i in infos]

    def loglik(self, q, sigma, a, tau):
        d, s2 = self.d, sigma * sigma
        B = next(w for w in self.win if w is not None)[1].shape[0]
        z = torch.zeros(B, d.shape[0], dtype=_F64)
        v = torch.full_like(d, tau * tau)
        total = torch.zeros(B, dtype=_F64)
        for j, w in enumerate(self.win):
            if j:
                z, v = a * z, a * a * v + q
            if w is None:
                continue
            n, beta, yt = w
            r = v * d / s2
            vf = v / (1.0 + r)
            g = beta - d * z
            rr = yt - 2.0 * (z * beta).sum(-1) + (d * z * z).sum(-1)
            quad = rr / s2 - (vf * g * g).sum(-1) / (s2 * s2)
            total += -0.5 * (n * math.log(2 * math.pi * s2) + torch.log1p(r).sum() + quad)
            z, v = z + g * (vf / s2), vf
        return total


def log_likelihood(model: Model, infos, fast=None) -> torch.Tensor:
    """The marginal likelihood (B,) of the windows under ``model`` (every value given)."""
    if fast is not None:
        return fast.loglik(model.q, model.sigma, model.a, model.v0 ** 0.5)
    B = infos[0].b.shape[0]
    m = torch.zeros(B, model.n, dtype=_F64)
    P = model.P0()
    F, Q = model.Fmat(), model.Q()
    total = torch.zeros(B, dtype=_F64)
    for j, info in enumerate(infos):
        if j:
            m, P = dense_predict(m, P, F, Q)
        m, P, ll = dense_filter_step(m, P, info, model.sigma, model.prior)
        total += ll
    return total


def choose_by_evidence(model: Model, infos, windows, fast: bool) -> tuple[Model, dict]:
    """The model with its free values (``model.free``) set to the maximiser of the summed
    marginal likelihood of every history; returns ``(model, details)``."""
    from scipy.optimize import minimize

    names = list(model.free)
    if not any(i.n for i in infos):
        raise ValueError("no window received a sample: the evidence cannot choose "
                         f"{', '.join(names)}")
    fd = _FastData(infos, model) if fast else None
    scale = model.scale
    s0 = model.sigma if model.sigma is not None else noise_estimate(windows)
    ln10 = math.log(10)
    lo_q, hi_q = math.log(scale) + Q_RANGE[0] * ln10, math.log(scale) + Q_RANGE[1] * ln10
    bounds = {"q": (lo_q, hi_q), "sigma": (math.log(s0) - 2.5 * ln10, math.log(s0) + 1.5 * ln10),
              "a": (0.0, 1.0)}
    coarse = 3 if not fast else 1
    grids = {"q": np.linspace(lo_q, hi_q, 11 if coarse == 1 else 6),
             "sigma": math.log(s0) + np.log(10) * np.array([-2.0, -1.0, -0.5, 0.0, 0.5] if coarse == 1
                                                             else [-1.0, 0.0]),
             "a": np.array([0.0, 0.5, 0.8, 0.95, 1.0] if coarse == 1 else [0.5, 0.95, 1.0])}
    evals = [0]

    def values(theta):
        out = {}
        for name, t in zip(names, theta):
            out[name] = float(np.exp(t)) if name in ("q", "sigma") else float(np.clip(t, 0.0, 1.0))
        return out

    def negll(theta):
        evals[0] += 1
        mdl = model.with_values(**values(theta))
        v = float(log_likelihood(mdl, infos, fd).sum())
        return -v if math.isfinite(v) else 1e300

    best = min(itertools.product(*(grids[n] for n in names)), key=negll)
    res = minimize(negll, np.array(best, dtype=float), method="Powell",
                   bounds=[bounds[n] for n in names], options={"xtol": 1e-3, "ftol": 1e-9})
    theta = res.x if res.fun <= negll(best) else np.array(best)
    chosen = values(theta)
    at_edge = [n for n, t in zip(names, theta) if n != "a" and (abs(t - bounds[n][0]) < 1e-3
                                                               or abs(t - bounds[n][1]) < 1e-3)]
    details = {"chosen": tuple(names), "evidence_evaluations": evals[0],
               "evidence_at_bound": tuple(at_edge)}
    return model.with_values(**chosen), details
