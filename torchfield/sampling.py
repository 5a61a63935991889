"""What is sampled when (SPEC §3, §9): the sample times ``t_m = m h``, their trapezoid weights,
and which samples arrived.

One :class:`Sampling` per observer holds the quadrature weights ``w_m`` and the mask of received
samples; everything that sums over samples (the objective, the adjoint, every form of
``G + lam I``, the lam rules, the posterior) takes its per-sample weights ``W_ma = w_m [received]``
from it (SPEC §9). A switching network changes *which* Laplacian acts when; its sample-aligned
segments are :meth:`torchfield.schedule.Schedule.segments`.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["Sampling", "lossy_channel", "trapezoid_weights"]


def trapezoid_weights(M: int, h: float, dtype=torch.float64, device=None) -> torch.Tensor:
    """Trapezoid weights on ``t_m = m h``, m = 0..M: ``h/2`` at both ends, ``h`` inside (SPEC §3).
    Shape (M+1,), units of time (s)."""
    w = torch.full((M + 1,), h, dtype=dtype, device=device)
    if M == 0:
        return w * 0.0  # a single sample spans no time
    w[0] = w[-1] = h / 2
    return w


def as_mask(mask, M: int, k: int, G: int = 1) -> torch.Tensor:
    """A received-samples mask as a (Gm, Bm, M+1, k) bool tensor (Gm in {1, G}), validated.

    Accepts (M+1, k) (every field), (B, M+1, k) (one mask per field) or, for a batch of G
    topologies, (G, B, M+1, k). True = the sample arrived."""
    if isinstance(mask, np.ndarray):
        mask = torch.from_numpy(mask)
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"mask must be a bool tensor or array of shape (M+1, k) = ({M + 1}, {k}) "
                        f"(True = received), got {type(mask).__name__}")
    if mask.dtype != torch.bool:
        raise TypeError(f"mask must have dtype bool (True = received), got {mask.dtype}")
    if mask.dim() < 2 or tuple(mask.shape[-2:]) != (M + 1, k) or mask.dim() > 4 \
            or (mask.dim() == 4 and mask.shape[0] not in (1, G)):
        raise ValueError(f"mask must be (M+1, k) = ({M + 1}, {k}), (B, M+1, k)"
                         f"{f' or (G, B, M+1, k) with G = {G}' if G > 1 else ''}, got "
                         f"{tuple(mask.shape)}")
    if mask.numel() == 0:
        raise ValueError("mask is empty: give (M+1, k) received flags")
    m = mask.reshape((1,) * (4 - mask.dim()) + tuple(mask.shape)).cpu()
    lost = ~m.any(-1).any(-1)
    if bool(lost.any()):
        raise ValueError(f"every sample is lost for {int(lost.sum())} field(s): nothing was "
                         "received, nothing can be reconstructed")
    return m


def lossy_channel(M: int, k: int, loss: float, burst: float = 1.0, seed=0, fields: int | None = None
                  ) -> torch.Tensor:
    """A received-samples mask (M+1, k) (or (fields, M+1, k)) of a lossy link (SPEC §9).

    Each sensor's samples pass a two-state (Gilbert-Elliott) channel: in the bad state a
    sample is lost. The stationary loss fraction is ``loss`` and a run of lost samples lasts
    ``burst`` samples on average: ``P(bad -> good) = 1 / burst``, ``P(good -> bad) = loss /
    (burst (1 - loss))``, the first sample drawn from the stationary law. ``burst = 1`` is
    i.i.d. loss (each sample lost with probability ``loss``, independently).

    Parameters
    ----------
    M, k : int
        Samples 0..M of k sensors.
    loss : float
        Fraction of samples lost, in [0, 1).
    burst : float
        Mean length of a run of lost samples (>= 1; default 1, i.i.d.).
    seed : int or numpy.random.Generator
        The channel's randomness (default 0).
    fields : int, optional
        One mask per field: (fields, M+1, k).

    Returns
    -------
    BoolTensor
        True where the sample arrived.

    Examples
    --------
    >>> from torchfield.sampling import lossy_channel
    >>> mask = lossy_channel(999, 50, loss=0.3, burst=5.0, seed=1)
    >>> mask.shape, abs(1 - mask.double().mean().item() - 0.3) < 0.02
    (torch.Size([1000, 50]), True)
    """
    loss, burst = float(loss), float(burst)
    if not 0.0 <= loss < 1.0:
        raise ValueError(f"loss = {loss}: the fraction of lost samples must be in [0, 1)")
    if not (burst >= 1.0 and np.isfinite(burst)):
        raise ValueError(f"burst = {burst}: the mean run of lost samples must be >= 1 sample")
    if burst > 1.0 and loss / (burst * (1.0 - loss)) > 1.0:
        raise ValueError(f"loss = {loss} with runs of {burst:g} samples needs a channel that goes bad "
                         f"more often than every sample: the runs must last at least "
                         f"loss / (1 - loss) = {loss / (1 - loss):.3g} samples")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    shape = (1 if fields is None else int(fields), int(k))
    u = rng.random((int(M) + 1, *shape))
    if burst == 1.0 or loss == 0.0:
        lost = u < loss
    else:
        to_good, to_bad = 1.0 / burst, loss / (burst * (1.0 - loss))
        lost = np.empty(u.shape, dtype=bool)
        lost[0] = u[0] < loss
        for m in range(1, len(u)):  # sequential in time, vectorised over sensors and fields
            lost[m] = np.where(lost[m - 1], u[m] >= to_good, u[m] < to_bad)
    mask = torch.from_numpy(~lost).permute(1, 0, 2)  # (fields, M+1, k)
    return mask[0].contiguous() if fields is None else mask.contiguous()


class Sampling:
    """The samples of one observer: ``t_m = m h`` (m = 0..M), weights ``w_m``, the received mask.

    ``weights`` (M+1,) are the trapezoid weights of SPEC §3. ``mask`` is None (every sample
    received) or a (Gm, Bm, M+1, k) bool tensor (:func:`as_mask`); the per-sample weights are
    then ``W_ma = w_m`` where sample m of sensor a arrived and 0 where it was lost (SPEC §9).
    """

    def __init__(self, M: int, h: float, k: int, dtype, device, mask=None, G: int = 1):
        self.M, self.h, self.k = int(M), float(h), int(k)
        self.weights = trapezoid_weights(M, h, dtype, device)
        self.mask = None if mask is None else as_mask(mask, M, k, G).to(device)

    @property
    def per_field(self) -> bool:
        """True when fields (or topologies) have masks of their own: G then differs per field."""
        return self.mask is not None and (self.mask.shape[0] > 1 or self.mask.shape[1] > 1)

    def sample_weights(self) -> torch.Tensor:
        """``W`` broadcastable to (G, B, M+1, k): ``w_m`` (M+1, 1) or ``w_m [received]``."""
        if self.mask is None:
            return self.weights[:, None]
        W = self.__dict__.get("_W")
        if W is None:
            W = self._W = self.weights[:, None] * self.mask.to(self.weights.dtype)
        return W

    def weigh(self, r3: torch.Tensor) -> torch.Tensor:
        """``W_ma r_ma`` for series (G, B, M+1, k)."""
        return r3 * self.sample_weights()

    def keep(self, y3: torch.Tensor) -> torch.Tensor:
        """The series with lost samples set to 0 (whatever they held, NaN included)."""
        return y3 if self.mask is None else torch.where(self.mask, y3, torch.zeros((), dtype=y3.dtype,
                                                                                   device=y3.device))

    def received(self) -> int:
        """The number ``n_d`` of received samples (per field: the largest)."""
        if self.mask is None:
            return (self.M + 1) * self.k
        return int(self.mask.sum((-2, -1)).max())

    def received_fraction(self) -> float:
        """Received samples over all samples, in [0, 1] (averaged over per-field masks)."""
        if self.mask is None:
            return 1.0
        return float(self.mask.double().mean())

    def weight_total(self) -> float:
        """``sum_{m,a} W_ma`` (s): ``k sum_m w_m`` when every sample arrived (per field: the largest)."""
        if self.mask is None:
            return self.k * float(self.weights.double().sum())
        return float((self.weights.double()[:, None] * self.mask.double().cpu()).sum((-2, -1)).max())

    def read_sensors(self) -> torch.Tensor:
        """(Gm, Bm, k) bool: the sensors with at least one received sample."""
        if self.mask is None:
            return torch.ones(1, 1, self.k, dtype=torch.bool)
        return self.mask.any(-2).cpu()

