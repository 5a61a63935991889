"""Scalar fields sampled at robot positions (SPEC §6)."""

from __future__ import annotations

import torch

__all__ = ["gaussian_field"]


def gaussian_field(positions, center=(0.5, 0.5), width: float = 0.15, amplitude: float = 1.0,
                   dtype=torch.float64) -> torch.Tensor:
    """``f(p) = amplitude * exp(-|p - center|^2 / (2 width^2))`` at ``positions`` (..., 2) -> (...).

    Positions are on the unit square (SPEC §1); the default is the paper's test bump.
    """
    p = torch.as_tensor(positions, dtype=dtype)
    if p.shape[-1:] != (2,):
        raise ValueError(f"positions must have shape (..., 2), got {tuple(p.shape)}")
    if not width > 0:
        raise ValueError(f"width must be > 0, got {width}")
    c = torch.as_tensor(center, dtype=dtype, device=p.device)
    return amplitude * torch.exp(-((p - c) ** 2).sum(-1) / (2 * width**2))
