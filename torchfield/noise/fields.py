"""Per-field masks: one observer, and one call, per field (:func:`each_field`)."""

from __future__ import annotations

import warnings

import torch

from ..observer import Observer
from .checks import _check_sigma


def field_observer(obs: Observer, g: int, b: int) -> Observer:
    """The single-network observer of field ``(g, b)`` of an observer with per-field masks: its
    own mask, shared by nothing else (one Gramian, the forms that hold it as a matrix)."""
    og = obs.select(g) if obs.batched else obs
    m = og.mask
    return og.masked(m[:, b:b + 1] if m.shape[1] > 1 else m)


def field_by_field(obs: Observer, y, prior, sigma):
    """``(y3, p3, sigma (G, B) or None, lead)`` of a call on an observer with per-field masks:
    the series, priors (``"consensus"`` resolved per field) and noise levels of each field."""
    _, y3, _, p3, lead = obs._pair(torch.zeros(obs.n, dtype=obs.dtype), y, 0.0, prior)
    G, B = y3.shape[:2]
    sig = None if sigma is None else _check_sigma(sigma, lead.shape, G, B)
    return y3, p3, sig, lead


def each_field(obs: Observer, G: int, B: int, call, keep=lambda w: True, caller: str = "") -> list:
    """``[call(field_observer(obs, g, b), g, b)]`` for every field (g, b) in order, each call's
    warnings (those ``keep`` accepts) re-emitted once, naming the field after ``caller``
    (whose own ``"caller: "`` prefix is then dropped from their text)."""
    out = []
    for g in range(G):
        for b in range(B):
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                out.append(call(field_observer(obs, g, b), g, b))
            field = (g, b) if obs.batched else b
            where = f"{caller + ', ' if caller else ''}field {field} (its own mask)"
            for w in caught:
                if keep(w):
                    text = str(w.message).removeprefix(f"{caller}: ") if caller else str(w.message)
                    warnings.warn(f"{where}: {text}", w.category, stacklevel=4)
    return out
