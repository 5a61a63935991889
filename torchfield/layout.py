"""Validation and batch layout of the observer's inputs (SPEC §2 "Shapes").

User tensors arrive as ``x0`` (..., N), ``y`` (..., M+1, k) and a prior; everything inside
torchfield is (G, B, ...), the layout the propagators batch over (G topologies, B fields).
These functions check the inputs, name what is wrong, and map between the two layouts; the
:class:`~torchfield.observer.Observer` exposes them as ``_fields``, ``_series``, ``_prior``
and ``_pair``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .validate import check_lam

__all__ = ["as_accessible", "check_choice", "check_number", "fields", "pair", "prior_fields",
           "series"]


def as_accessible(accessible, n: int) -> torch.Tensor:
    """Validate an accessible set: a 1-D integer index list of distinct robots in ``0..n-1``.

    Returns a LongTensor (k,). A 2-D (G, k) tensor gives one set per topology.
    """
    if isinstance(accessible, (int, float)) and not isinstance(accessible, bool):
        raise TypeError("accessible must be an index list (use net.first(k) or net.ratio(rho))")
    if isinstance(accessible, (str, bytes)):
        raise TypeError(f"accessible must be an index list such as [0, 1], not the string "
                        f"{accessible!r} (use net.first(k) or net.ratio(rho))")
    try:
        acc = torch.as_tensor(accessible)
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"accessible must be a list of integer robot indices, got {accessible!r:.80}") from None
    if acc.dtype == torch.bool:
        if acc.shape[-1] != n:
            raise ValueError(f"a boolean accessible mask needs length N={n}, got {acc.shape[-1]}")
        acc = acc.nonzero()[:, -1].reshape(*acc.shape[:-1], -1)
    if (acc.is_floating_point() or acc.is_complex()) and not torch.equal(acc, acc.round()):
        raise TypeError("accessible indices must be integers")
    acc = acc.long().cpu()
    if acc.dim() not in (1, 2):
        raise ValueError(f"accessible must be 1-D (k,) or 2-D (G, k), got shape {tuple(acc.shape)}")
    if acc.shape[-1] == 0:
        raise ValueError("the accessible set is empty: at least one robot must be read (k >= 1)")
    if acc.shape[-1] > n:
        raise ValueError(f"k = {acc.shape[-1]} accessible robots exceeds N = {n}")
    if (acc < 0).any() or (acc >= n).any():
        bad = acc[(acc < 0) | (acc >= n)].unique().tolist()
        raise ValueError(f"accessible indices out of range 0..{n - 1}: {bad[:10]}")
    for row in acc.reshape(-1, acc.shape[-1]):
        if len(row.unique()) != len(row):
            raise ValueError(f"duplicate accessible indices: {sorted(set(row[row.bincount(minlength=n)[row] > 1].tolist()))}")
    return acc


def check_number(value, what: str, minimum: float = 0.0, strict: bool = True,
                 unit: str = "") -> float:
    """A finite real number above ``minimum`` (``>=`` when ``strict=False``); booleans,
    strings and complex numbers are refused with a message naming ``what``."""
    if isinstance(value, (bool, str, bytes, complex)) or (
            isinstance(value, torch.Tensor) and (value.numel() != 1 or value.dtype.is_complex
                                                 or value.dtype == torch.bool)):
        raise TypeError(f"{what} must be a real number{unit and ' of ' + unit}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a real number, got {value!r}") from None
    ok = v > minimum if strict else v >= minimum
    if not (ok and math.isfinite(v)):
        rel = ">" if strict else ">="
        raise ValueError(f"{what} must be a finite number {rel} {minimum:g}{unit and ' ' + unit}, got {v}")
    return v


#: Series longer than this many elements ((M+1) * k * fields) are refused up front.
MAX_SERIES_ELEMENTS = 1 << 31


def check_choice(value, choices, what: str, hint: str = "") -> str:
    """One of the strings ``choices``: a TypeError for a non-string, a ValueError naming them.
    ``what`` names the argument in the user's words; ``hint`` follows the list."""
    if not isinstance(value, str):
        raise TypeError(f"{what} must be one of {list(choices)}, got {value!r}")
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}; choose from {list(choices)}{hint}")
    return value


def _as_real(t, what: str, dtype, device) -> torch.Tensor:
    """A real tensor in ``dtype``; complex or boolean input is refused, not cast."""
    if isinstance(t, torch.Tensor):
        if t.is_complex():
            raise TypeError(f"{what} must be real, got a complex tensor")
        if t.dtype == torch.bool:
            raise TypeError(f"{what} must be real numbers, got a boolean tensor")
    else:
        import numpy as np

        a = np.asarray(t)
        if np.iscomplexobj(a):
            raise TypeError(f"{what} must be real, got complex values")
        if a.dtype.kind not in "biuf":
            raise TypeError(f"{what} must be real numbers, got {a.dtype}")
        if a.dtype.kind == "b":
            raise TypeError(f"{what} must be real numbers, got booleans")
    return torch.as_tensor(t, dtype=dtype, device=device)


def _check_finite(t: torch.Tensor, what: str):
    # A finite sum proves every entry finite (a NaN or an inf would propagate) and costs a tenth
    # of isfinite's pass over a large series; only a non-finite sum (or overflow) is examined.
    if t.numel() and bool(torch.isfinite(t.sum())):
        return
    if not torch.isfinite(t).all():
        bad = (~torch.isfinite(t)).sum().item()
        raise ValueError(f"{what} contains {bad} NaN or inf value(s)")


@dataclass(frozen=True)
class _Lead:
    """How a user tensor's leading dimensions map to the internal (G, B) layout."""

    shape: tuple  # the user's leading shape, restored on outputs

    def out(self, t: torch.Tensor, tail: int) -> torch.Tensor:
        return t.reshape(*self.shape, *t.shape[2:]) if tail else t.reshape(self.shape)


def fields(obs, x, what="x0") -> tuple[torch.Tensor, _Lead]:
    """Fields ``x`` (N,), (B, N) (one network) or (G, N), (G, B, N) -> (G, B, N) and the layout."""
    x = _as_real(x, what, obs.dtype, obs.device)
    if x.shape[-1:] != (obs.n,):
        raise ValueError(f"{what} must end in N={obs.n}, got shape {tuple(x.shape)}")
    _check_finite(x, what)
    if not obs.batched:
        if x.dim() > 2:
            raise ValueError(f"{what} must be (N,) or (B, N) for one network, got {tuple(x.shape)}")
        return x.reshape(1, -1, obs.n), _Lead(tuple(x.shape[:-1]))
    if x.dim() == 1:
        x = x.expand(obs.topologies, obs.n)
    if x.dim() > 3 or x.shape[0] != obs.topologies:
        raise ValueError(f"{what} must be (N,), (G, N) or (G, B, N) with G={obs.topologies}, got {tuple(x.shape)}")
    return x.reshape(obs.topologies, -1, obs.n), _Lead(tuple(x.shape[:-1]))


def series(obs, y) -> tuple[torch.Tensor, _Lead]:
    """Series ``y`` (..., M+1, k) -> (G, B, M+1, k) and the layout; every value finite."""
    y = _as_real(y, "y", obs.dtype, obs.device)
    tail = (obs.M + 1, obs.k)
    if y.shape[-2:] != tail:
        raise ValueError(f"y must end in (M+1, k) = {tail} (T={obs.T:g} s at {obs.rate:g} Hz, "
                         f"k={obs.k}), got shape {tuple(y.shape)}")
    _check_finite(y, "y")
    lead = tuple(y.shape[:-2])
    if y.numel() == 0:
        raise ValueError(f"y holds no series: its batch shape {lead} is empty (give at least one "
                         "field's (M+1, k) series)")
    mask = obs.sampling.mask
    if mask is not None and mask.shape[1] > 1:
        fields = y.numel() // (tail[0] * tail[1] * (obs.topologies if obs.batched else 1))
        if fields != mask.shape[1]:
            raise ValueError(f"the observer's mask holds one (M+1, k) mask for each of "
                             f"{mask.shape[1]} fields; y holds {fields} field(s)")
    if not obs.batched:
        if len(lead) > 1:
            raise ValueError(f"y must be (M+1, k) or (B, M+1, k) for one network, got {tuple(y.shape)}")
        return y.reshape(1, -1, *tail), _Lead(lead)
    if len(lead) not in (1, 2) or lead[0] != obs.topologies:
        raise ValueError(f"y must be (G, M+1, k) or (G, B, M+1, k) with G={obs.topologies}, got {tuple(y.shape)}")
    return y.reshape(obs.topologies, -1, *tail), _Lead(lead)


def prior_fields(obs, prior, y3: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """The prior as a (G, B, N) tensor: 0, a given field, or the consensus of the last sample."""
    if prior is None or (isinstance(prior, str) and prior == "zero"):
        return torch.zeros_like(like)
    if isinstance(prior, str):
        if prior != "consensus":
            raise ValueError(f"unknown prior {prior!r}; use None/'zero', 'consensus' or a tensor")
        # At t = T the swarm is near consensus: the accessible mean estimates the field's mean.
        mask = obs.sampling.mask
        if mask is None:
            return y3[:, :, -1, :].mean(-1, keepdim=True).expand_as(like).clone()
        # Lost samples: each sensor's last received sample, averaged over the sensors read.
        m = mask.expand(y3.shape[0], y3.shape[1], -1, -1)
        idx = torch.arange(m.shape[2], device=m.device)
        last = torch.where(m, idx[:, None], -1).amax(2)  # (G, B, k); -1: never received
        vals = y3.gather(2, last.clamp_min(0)[:, :, None, :])[:, :, 0, :]
        got = (last >= 0).to(y3.dtype)
        mean = (vals * got).sum(-1, keepdim=True) / got.sum(-1, keepdim=True)
        return mean.expand_as(like).clone()
    p = _as_real(prior, "prior", obs.dtype, obs.device)
    _check_finite(p, "prior")
    if p.shape[-1:] != (obs.n,):
        raise ValueError(f"prior must end in N={obs.n}, got shape {tuple(p.shape)}")
    if p.dim() == 1:
        return p.expand_as(like).clone()
    if p.numel() != like.numel():
        raise ValueError(f"prior of shape {tuple(p.shape)} does not match the fields' batch")
    return p.reshape(like.shape).clone()


def received(obs, y):
    """``(obs, y)`` with NaN samples of ``y`` taken as lost (SPEC §9): the observer masked to the
    received samples (:meth:`~torchfield.observer.Observer.masked`, combined with its own mask)
    and ``y`` with 0 where a sample was lost. Unchanged when ``y`` holds no NaN. With per-robot
    sample times (SPEC §13) the observer is kept and ``y`` holds the samples held, 0 elsewhere
    (whatever it held where a robot has no sample, NaN included); a NaN where a robot has a
    sample is refused."""
    y = _as_real(y, "y", obs.dtype, obs.device)
    if obs.sampling.irregular and y.shape[-2:] == (obs.M + 1, obs.k):
        # Per-robot times (SPEC §13) say which samples exist: the samples held, NaN refused there
        return obs, obs.sampling.held_series(y, obs.times)
    if y.numel() and bool(torch.isfinite(y.sum())):  # a NaN would make the sum NaN: one pass
        return obs, y
    nan = torch.isnan(y)
    if not bool(nan.any()):
        return obs, y
    tail = (obs.M + 1, obs.k)
    if y.shape[-2:] != tail:
        return obs, y  # series() names the shape error
    got = ~nan
    lead = got.shape[:-2]
    if not obs.batched:
        m = got.reshape(1, -1, *tail)
    elif len(lead) in (1, 2) and lead[0] == obs.topologies:
        m = got.reshape(obs.topologies, -1, *tail)
    else:
        return obs, y
    if obs.sampling.mask is not None:
        m = m & obs.sampling.mask.to(m.device)
    if bool((m == m[:1, :1]).all()):  # one pattern for every field: one Gramian
        m = m[:1, :1]
    return obs.masked(m.cpu()), torch.where(nan, torch.zeros((), dtype=y.dtype, device=y.device), y)


def broadcast_shapes(*shapes) -> tuple:
    """NumPy broadcasting of shape tuples (RuntimeError where they do not broadcast).

    ``torch.broadcast_shapes`` imports ``torch.fx``'s symbolic shapes and with it sympy on its
    first call (~0.5-1 s once per process); this is the same rule in a few lines."""
    n = max((len(s) for s in shapes), default=0)
    out = []
    for dims in zip(*[(1,) * (n - len(s)) + tuple(s) for s in shapes]):
        big = {int(d) for d in dims if d != 1}
        if len(big) > 1:
            raise RuntimeError(f"shapes {shapes} do not broadcast")
        out.append(big.pop() if big else 1)
    return tuple(out)


def pair(obs, x0, y, lam, prior):
    """Validate and broadcast ``x0`` (..., N) against ``y`` (..., M+1, k) to (G, B, ...)."""
    lam = check_lam(lam)
    y = _as_real(y, "y", obs.dtype, obs.device)
    x0 = _as_real(x0, "x0", obs.dtype, obs.device)
    if x0.dim() == 0 or y.dim() < 2:
        raise ValueError(f"x0 must be (..., N) and y (..., M+1, k); got {tuple(x0.shape)}, {tuple(y.shape)}")
    xl, yl = x0.shape[:-1], y.shape[:-2]
    if obs.batched and (len(xl) == 2 or len(yl) == 2):
        # The topology is the *first* batch dimension: align it, not the last one.
        xl = (1, 1) if len(xl) == 0 else (xl[0], 1) if len(xl) == 1 else xl
        yl = (yl[0], 1) if len(yl) == 1 else yl
        x0, y = x0.reshape(*xl, x0.shape[-1]), y.reshape(*yl, *y.shape[-2:])
    try:
        lead = broadcast_shapes(xl, yl)
    except RuntimeError:
        raise ValueError(f"x0 batch shape {tuple(x0.shape[:-1])} does not match y batch shape "
                         f"{tuple(y.shape[:-2])}") from None
    x3, _ = fields(obs, x0.expand(*lead, x0.shape[-1]))
    y3, ylead = series(obs, y.expand(*lead, *y.shape[-2:]))
    return x3, y3, lam, prior_fields(obs, prior, y3, x3), ylead
