"""What is sampled when (SPEC §3): the sample times ``t_m = m h`` and their trapezoid
weights, shared by the propagators, the observer and the normal-equations forms."""

from __future__ import annotations

import torch

__all__ = ["trapezoid_weights"]


def trapezoid_weights(M: int, h: float, dtype=torch.float64, device=None) -> torch.Tensor:
    """Trapezoid weights on ``t_m = m h``, m = 0..M: ``h/2`` at both ends, ``h`` inside (SPEC §3).
    Shape (M+1,), units of time (s)."""
    w = torch.full((M + 1,), h, dtype=dtype, device=device)
    if M == 0:
        return w * 0.0  # a single sample spans no time
    w[0] = w[-1] = h / 2
    return w
