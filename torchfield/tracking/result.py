"""The result of tracking a field window by window: :class:`Track` (SPEC §12)."""

from __future__ import annotations

from dataclasses import dataclass, field
from statistics import NormalDist

import torch

from ..layout import check_number
from .export import track_to_xarray

__all__ = ["Track"]


@dataclass
class Track:
    """The filtered and smoothed estimates of the fields x_0 … x_{J-1} (SPEC §12).

    Shapes are (J, N), or (B, J, N) for a batch of B histories; field units.

    Attributes
    ----------
    mean, std : the smoothed (Rauch-Tung-Striebel) mean and standard deviation: the exact
        marginals of the joint Gaussian posterior of every window's field given all windows.
        Equal to the filtered ones when ``smooth=False``.
    filtered_mean, filtered_std : the filter's estimate after window j, from windows 0 … j only
        (what :meth:`torchfield.Tracker.update` returns online).
    log_likelihood : log p(y_0 … y_{J-1}) under the model (the marginal likelihood, natural log):
        a float, or (B,) for a batch.
    q, sigma, a : the model's values (given, or chosen by the evidence); ``a`` is None for a
        matrix F. Floats, or (B,) tensors where a batch's histories chose their own.
    route : ``"fast"`` (one eigenbasis, N scalar recursions per window) or ``"general"`` (dense
        N x N covariances in information form); ``route_reason`` says why.
    info : ``memory`` (bytes the route holds), ``chosen`` (names chosen by the evidence),
        ``smoothed`` (bool), ``window_log_likelihood`` (J,) or (B, J), ``received`` (J,) samples.
    """

    mean: torch.Tensor
    std: torch.Tensor
    filtered_mean: torch.Tensor
    filtered_std: torch.Tensor
    log_likelihood: float | torch.Tensor
    q: float | torch.Tensor
    sigma: float | torch.Tensor
    a: float | torch.Tensor | None
    route: str
    route_reason: str
    info: dict = field(default_factory=dict)
    _ctx: dict = field(default_factory=dict, repr=False)

    @property
    def J(self) -> int:
        """The number of windows."""
        return self.mean.shape[-2]

    def interval(self, level: float = 0.95, filtered: bool = False):
        """Central credible intervals ``mean -+ z std`` per window and robot, two tensors shaped
        like :attr:`mean` (``filtered=True``: the filter's)."""
        level = check_number(level, "level (the credible level)")
        if not level < 1:
            raise ValueError(f"level (the credible level) must lie in (0, 1), got {level}")
        z = NormalDist().inv_cdf(0.5 + 0.5 * level)
        m, s = (self.filtered_mean, self.filtered_std) if filtered else (self.mean, self.std)
        return m - z * s, m + z * s

    def covariance(self, j: int | None = None) -> torch.Tensor:
        """The smoothed covariance of window j's field, (N, N) float64 (all windows: (J, N, N)).

        On the fast route ``U diag(v_j) U^T`` from the shared eigenbasis; on the general route the
        stored dense matrices. Not for a batch whose histories took their own routes."""
        fn = self._ctx.get("covariance")
        if fn is None:
            raise ValueError("this track keeps no covariances (a batch tracked history by history)")
        if j is None:
            return torch.stack([fn(i) for i in range(self.J)])
        return fn(range(self.J)[j])

    def to_xarray(self, network, field=None, **kwargs):
        """The track as an xarray Dataset with a ``window`` dimension
        (:func:`torchfield.tracking.track_to_xarray`)."""
        return track_to_xarray(self, network, field=field, **kwargs)

    def __repr__(self):
        def num(v, spec):
            return f"{v:{spec}}" if isinstance(v, float) else str(v)

        return (f"Track(J={self.J}, mean={tuple(self.mean.shape)}, route={self.route}, "
                f"q={num(self.q, '.3g')}, sigma={num(self.sigma, '.3g')}, "
                f"log_likelihood={num(self.log_likelihood, '.6g')})")
