"""The ``tracking`` group of the app's config: a field that changes window by window (SPEC §12).

Used with ``mode=tracking`` (``experiment=tracking`` / ``experiment=tracking_salinity``); the
job is :mod:`torchfield.app.tracking`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["TrackingConf"]


def _number_or(value, key: str, words, minimum: float, strict: bool):
    if isinstance(value, str):
        if value not in words:
            raise _config_error(f"tracking.{key}={value}: expected a number or one of {list(words)}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _config_error(f"tracking.{key}={value}: expected a number or one of {list(words)}")
    v = float(value)
    ok = v > minimum if strict else v >= minimum
    if not (ok and math.isfinite(v)):
        rel = ">" if strict else ">="
        raise _config_error(f"tracking.{key}={value}: must be a finite number {rel} {minimum:g}")
    return v


def _config_error(msg):
    from ..errors import ConfigError

    return ConfigError(msg)


@dataclass
class TrackingConf:
    """``tracking`` group: J windows of a field that changes.

    ``windows``: J. ``drift``: how far the field moves per window (unit-square units; the
    Gaussian bump's centre, or the salinity box's pattern: a synthetic drift). ``breathe``: the
    bump's relative change of width over a period of ``period`` windows. ``q``, ``sigma``: the
    model's change variance per window and noise std (numbers, or ``evidence``; ``sigma: given``
    takes ``noise.sigma``). ``F``: a number a (1 the random walk, < 1 mean reversion towards the
    prior mean) or ``evidence``. ``prior_cov``: a smooth prior covariance (correlation
    ``length``, std ``prior_std``) instead of ``prior_std^2 I``. ``per_window_lam``: the lam (a
    number or rule) of the per-window posterior it is compared with."""

    windows: int = 20
    drift: float = 0.02
    breathe: float = 0.2
    period: float = 10.0
    q: Any = "evidence"
    sigma: Any = "given"
    F: Any = 1.0
    prior_cov: bool = False
    length: float = 0.2
    prior_std: float = 1.0
    per_window_lam: Any = "gcv"

    def __post_init__(self):
        if isinstance(self.windows, bool) or not isinstance(self.windows, int) or self.windows < 1:
            raise _config_error(f"tracking.windows={self.windows}: must be an integer >= 1")
        for key in ("drift", "breathe"):
            v = getattr(self, key)
            if not (v >= 0 and math.isfinite(v)):
                raise _config_error(f"tracking.{key}={v}: must be a finite number >= 0")
        for key in ("period", "length", "prior_std"):
            v = getattr(self, key)
            if not (v > 0 and math.isfinite(v)):
                raise _config_error(f"tracking.{key}={v}: must be a finite number > 0")
        self.q = _number_or(self.q, "q", ("evidence",), 0.0, strict=False)
        self.sigma = _number_or(self.sigma, "sigma", ("given", "evidence"), 0.0, strict=True)
        self.F = _number_or(self.F, "F", ("evidence",), -math.inf, strict=True)
        from torchfield.noise import RULES

        self.per_window_lam = _number_or(self.per_window_lam, "per_window_lam", tuple(RULES), 0.0,
                                         strict=True)
