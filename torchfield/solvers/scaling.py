"""Solving for data of unit size: the minimiser is linear in the data, so powers of two (exact)
bring them to a moderate range before the solve and take the result back after it, with the
rounding that costs where the result leaves the dtype's normal range."""

from __future__ import annotations

import math

import torch

from ..observer import Observer
from .result import Reconstruction


def _data_scale(y3, p3, x3):
    """None where the data are of moderate size; else a power of two per field (G, B), in the
    data's dtype, that brings ``max(|y|, |prior|, |x_init|)`` to [0.5, 1). Powers of two
    scale exactly, so a scaled solve is the unscaled one, without its under- and overflow."""
    # max |y| as max(max y, -min y): two passes over the series, no |y| copy of its size
    ya = torch.maximum(y3.amax((-2, -1)), -y3.amin((-2, -1))) if y3.numel() else y3.abs().amax((-2, -1))
    a = torch.maximum(ya, torch.maximum(p3.abs().amax(-1), x3.abs().amax(-1)))
    lim = 2.0 ** (16 if y3.dtype != torch.float64 else 60)
    if bool(((a == 0) | ((a >= 1 / lim) & (a <= lim))).all()):
        return None
    e = torch.frexp(a.double()).exponent.to(torch.float64)  # a = m 2^e, m in [0.5, 1) (0: e = 0)
    top = 1023 if y3.dtype == torch.float64 else 127  # the largest finite power of two
    e = e.clamp(-top + 1, top)
    return torch.pow(2.0, e).to(y3.dtype)


def _wide_series(obs: Observer, y):
    """``y`` as a float64 tensor where it comes in float64 for an observer of narrower dtype
    (the cast would round it), else None."""
    t = y if isinstance(y, torch.Tensor) else None
    if t is None and getattr(getattr(y, "dtype", None), "kind", None) == "f":  # a numpy array
        t = torch.as_tensor(y)
    if t is None or t.dtype != torch.float64 or obs.dtype == torch.float64:
        return None
    return t.to(obs.device)


def _wide_layout(obs: Observer, wide, start, y3):
    """The float64 series ``wide`` in the (G, B, M+1, k) layout of ``y3`` (lost samples 0, as
    :func:`~torchfield.layout.received` makes them), or None where the cast lost nothing."""
    if wide is None:
        return None
    wide = torch.where(torch.isnan(wide), torch.zeros((), dtype=wide.dtype, device=wide.device), wide)
    obs64 = obs.astype(torch.float64)
    _, y3w, _, _, _ = obs64._pair(torch.as_tensor(start).double(), wide, 0.0, None)
    return None if torch.equal(y3w, y3.double()) else y3w


def _wide_data_scale(obs: Observer, y, per_field: bool = True):
    """None, or per field of ``y`` (its batch shape, float64) the power of two that brings
    ``max |y|`` to [0.5, 1) where ``y`` comes in a dtype of wider range than the observer's and
    that maximum lies beyond ``2^(+-100)`` (1 for the other fields): the cast to the observer's
    dtype would otherwise round it (to subnormals, or to inf). ``per_field=False`` (a prior or
    ``x_init`` with batch dimensions of its own, laid out later): one power of two, that of the
    largest field."""
    t = y if isinstance(y, torch.Tensor) else None
    if t is None and getattr(getattr(y, "dtype", None), "kind", None) == "f":  # a numpy array
        t = torch.as_tensor(y)
    if t is None or not t.is_floating_point() or t.dim() < 2 or \
            torch.finfo(t.dtype).max <= torch.finfo(obs.dtype).max:
        return None
    a = torch.nan_to_num(t.detach().abs().double(), nan=0.0, posinf=0.0).amax((-2, -1))
    a = a if per_field else a.max()
    far = (a > 0) & ((a < 2.0 ** -100) | (a > 2.0 ** 100))
    if not bool(far.any()):
        return None
    e = torch.frexp(a).exponent.to(torch.float64)
    return torch.where(far, torch.pow(2.0, e), torch.ones_like(a)).cpu()


def _prescaled(pre, y, prior, x_init, sigma, scale_sigma: bool):
    """``y``, a prior field, ``x_init`` and (for the lam rules) ``sigma`` divided by the per-field
    powers of two ``pre`` (exact in float64; a string prior is linear in y and needs none).
    Returns ``(pre, y, prior, x_init, sigma)``."""
    t = torch.as_tensor(y)
    y = t / pre.to(t.device, t.dtype)[..., None, None]

    def fields(v):
        if v is None or isinstance(v, str):
            return v
        v = torch.as_tensor(v)
        v = v.double() if v.dtype != torch.float64 and not v.is_complex() else v  # pre: no float32
        return v / pre.to(v.device, v.dtype)[..., None]

    sig = sigma
    if sigma is not None and scale_sigma:
        sig = torch.as_tensor(sigma, dtype=torch.float64) / pre
    return pre, y, fields(prior), fields(x_init), sig


def _unscaled(res: Reconstruction, scale, lead, max_error_bound: float = math.inf) -> Reconstruction:
    """A reconstruction of scaled data (:func:`_data_scale`, ``scale`` (G, B); with ``lead``
    None :func:`_wide_data_scale`, of the batch shape) in the data's own units; relative
    quantities (residual, error_bound, converged) are scale-free, except where ``x0 * scale``
    leaves the normal range of the dtype: :func:`_rounding_out_of_range` is then added to
    ``error_bound`` and ``converged`` is re-tested against ``max_error_bound``."""
    if scale is None:
        return res
    s = (lead.out(scale, tail=0) if lead is not None else
         torch.broadcast_to(scale.to(torch.float64), res.x0.shape[:-1])).to(res.x0.device)
    x_scaled = res.x0
    res.x0 = res.x0 * s[..., None].to(res.x0.dtype)
    rel = _rounding_out_of_range(x_scaled, res.x0)
    if bool((rel > 0).any()):
        res.error_bound = torch.where(rel > 0, res.error_bound + rel.to(res.error_bound.dtype) *
                                      (1 + res.error_bound), res.error_bound)
        res.converged = res.converged & (res.error_bound <= max_error_bound)
        res.info["output_rounding"] = rel
    sq = lambda t: (t.double() * s.double() * s.double()).to(t.dtype)  # s^2 may overflow float32
    res.objective = sq(res.objective)
    res.grad_norm = res.grad_norm * s.to(res.grad_norm.dtype)
    res.history = sq(res.history)
    if res.info.get("sigma") is not None:
        res.info["sigma"] = res.info["sigma"] * s.to(res.info["sigma"].dtype)
    res.info["data_scale"] = s if res.info.get("data_scale") is None else \
        res.info["data_scale"].double() * s.double()
    return res


def _rounding_out_of_range(x_scaled, x):
    """A bound on ``||x - x_scaled s|| / ||x_scaled s||`` per field for ``x = fl(x_scaled s)``,
    ``s`` a power of two: exact in the normal range, off by at most half the least subnormal
    per entry below it (a float32 field under 1.2e-38 keeps only the bits above 1.4e-45: the
    minimiser of such data has no closer float32 representation), ``inf`` where it overflowed
    or underflowed to zero while ``x_scaled`` was not."""
    fi = torch.finfo(x.dtype)
    below = ((x.abs() < fi.tiny) & (x_scaled != 0)).sum(-1).double()  # an exact zero stays exact
    # in units of m = max |x| (half the least subnormal, 2^-1075, is no float64 number)
    m = x.double().abs().amax(-1)
    unit = (fi.eps / 2) * (fi.tiny / m.clamp_min(torch.finfo(torch.float64).tiny))
    err = below.sqrt() * unit
    xn = (x.double() / m.clamp_min(torch.finfo(torch.float64).tiny)[..., None]).norm(dim=-1)
    rel = torch.where((m > 0) & (xn > err), err / (xn - err).clamp_min(torch.finfo(torch.float64).tiny),
                      torch.full_like(xn, math.inf))
    rel = torch.where(below == 0, torch.zeros_like(rel), rel)
    return torch.where(torch.isfinite(x).all(-1), rel, torch.full_like(rel, math.inf))
