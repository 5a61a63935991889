"""The rules by name, and the checks of what :func:`~torchfield.noise.choose_lam` is given:
the noise level, the fallback of the discrepancy principle, the candidate grid."""

from __future__ import annotations

import torch

from ..observer import check_choice, check_number
from .spectral import _F64

#: The rules :func:`choose_lam` knows (SPEC §7).
RULES = ("gcv", "discrepancy", "lcurve", "evidence")
#: Rules that cannot run without the noise level sigma.
NEEDS_SIGMA = ("discrepancy",)
#: What the discrepancy principle does for a field that no candidate lam satisfies.
UNMET = ("gcv", "smallest", "error")


def _check_sigma(sigma, lead_shape, G: int, B: int, what: str = "sigma") -> torch.Tensor:
    """sigma: a number or a tensor broadcastable to the fields' batch shape; returns (G, B) float64."""
    if isinstance(sigma, torch.Tensor) and sigma.numel() != 1 or (
            not isinstance(sigma, (torch.Tensor, str, bytes)) and hasattr(sigma, "__len__")):
        s = torch.as_tensor(sigma)
        if s.is_complex() or s.dtype == torch.bool:
            raise TypeError(f"{what} must be real numbers, got {s.dtype}")
        s = s.detach().to(_F64).cpu()
        if s.numel() == 0 or not (torch.isfinite(s).all() and (s > 0).all()):
            raise ValueError(f"{what} (the noise standard deviation) must be finite and > 0 for "
                             f"every field, got {s.reshape(-1)[:5].tolist()}")
        try:
            s = s.expand(lead_shape).reshape(G, B)
        except RuntimeError:
            raise ValueError(f"{what} of shape {tuple(s.shape)} does not match the fields' batch "
                             f"shape {tuple(lead_shape)}") from None
        return s.clone()
    v = check_number(sigma, f"{what} (the noise standard deviation)")
    return torch.full((G, B), v, dtype=_F64)


def _check_unmet(unmet) -> str:
    return check_choice(unmet, UNMET, "unmet (what the discrepancy principle does where no lam "
                        "meets its bound)")


def _check_lams(lams) -> torch.Tensor:
    """The candidate grid as a 1-D float64 tensor: Python numbers are read as float64 (never
    rounded through torch's float32 default); a tensor or array keeps its own values exactly."""
    if isinstance(lams, (str, bytes)):
        raise TypeError(f"lams must be a 1-D sequence of numbers > 0, got {lams!r}")
    try:
        if isinstance(lams, torch.Tensor):
            t = lams
        else:
            import numpy as np

            a = np.asarray(lams)
            t = torch.as_tensor(a if a.dtype.kind in "cb" or a.dtype == np.float32
                                else np.asarray(a, dtype=np.float64))
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"lams must be a 1-D sequence of numbers > 0, got {lams!r}") from None
    if t.is_complex() or t.dtype == torch.bool:
        raise TypeError(f"lams must be real numbers, got {t.dtype}")
    t = t.to(_F64).reshape(-1) if t.dim() <= 1 else None
    if t is None:
        raise ValueError("lams must be 1-D (a grid of candidate values)")
    if t.numel() == 0:
        raise ValueError("lams is empty: give at least one candidate lam > 0")
    bad = ~torch.isfinite(t) | ~(t > 0)
    if bool(bad.any()):
        i = int(bad.nonzero()[0, 0])
        raise ValueError(f"lams must be finite and > 0, got {float(t[i])} at index {i} "
                         f"({int(bad.sum())} bad value(s) of {t.numel()})")
    return t
