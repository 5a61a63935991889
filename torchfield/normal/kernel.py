"""The sampled time kernel of the Gramian in modal coordinates (SPEC §4, modal form).

``K_ij = sum_m w_m exp(-(a_i + b_j) t_m)`` with the trapezoid weights ``w_m`` on
``t_m = m h``, ``m = 0..M`` (SPEC §3): a geometric series in ``q = exp(-(a_i + b_j) h)``,
summed in closed form with ``expm1`` so that slow modes (``(a + b) h << 1``) keep full
relative precision. With ``L = V diag(lambda) V^T`` the sampled Gramian of an accessible set
``S`` is ``V ((V_S^T V_S) o K(lambda, lambda)) V^T`` and one robot's share is
``V ((v_i v_i^T) o K) V^T``.
"""

from __future__ import annotations

import torch

__all__ = ["sampled_kernel"]


def sampled_kernel(a: torch.Tensor, b: torch.Tensor, M: int, h: float) -> torch.Tensor:
    """``K[..., i, j] = sum_{m=0..M} w_m exp(-(a_i + b_j) m h)``; seconds.

    Parameters
    ----------
    a : (..., Na) rates (eigenvalues of L, 1/s, >= 0); b : (..., Nb) rates.
    M : number of sample steps (M + 1 samples); h : sample interval (s).

    Returns
    -------
    (..., Na, Nb) tensor in the dtype of ``a``. At ``a_i + b_j = 0`` it is ``M h``.
    """
    s = ((a[..., :, None] + b[..., None, :]) * h).clamp_min(0.0)
    pos = s > 0
    # sum_{m=0..M} q^m = expm1(-(M+1) s) / expm1(-s); trapezoid: minus half the two end terms.
    geo = torch.where(pos, torch.expm1(-(M + 1) * s) / torch.expm1(-s).where(pos, -1.0),
                      torch.full_like(s, M + 1.0))
    return h * (geo - 0.5 * (1.0 + torch.exp(-M * s)))
