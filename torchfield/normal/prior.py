"""The precision of a Gaussian prior on x0 as the regulariser of the normal equations (SPEC §8).

With noise ``sigma`` per sample and the prior ``x0 ~ N(x_prior, C)``, ``C`` (N, N) symmetric
positive definite in field units^2, J with ``lam/2 ||x0 - x_prior||^2`` replaced by
``1/2 (x0 - x_prior)^T Lam (x0 - x_prior)`` is minimised by the posterior mean

    x_hat = (G + Lam)^-1 (b0 + Lam x_prior),      Lam = s2 C^-1,   s2 = sigma^2 h   (units of G: s)

(``C = tau^2 I``: ``Lam = lam I``, ``lam = s2 / tau^2``, SPEC §7). :class:`PriorPrecision` holds
``Lam`` by one Cholesky factorisation of ``C`` (float64, whatever the observer's dtype): products
``Lam v = s2 C^-1 v`` by ``cholesky_solve``, the matrix by ``cholesky_inverse``, and what the
certificates need, ``lambda_min(Lam) >= min`` (rigorous: ``s2`` over ``lambda_max(C)`` computed,
plus its rounding) and ``||Lam||_2 <= norm``. A form of the normal equations carries it as
``ne.prior`` (:meth:`~torchfield.normal.base.NormalEquations.with_prior`).
"""

from __future__ import annotations

import math

import torch

from ..validate import check_covariance

__all__ = ["PriorPrecision"]

_F64 = torch.float64


class PriorPrecision:
    """``Lam = s2 C^-1``, the precision of the prior ``x0 ~ N(x_prior, C)`` times ``s2 = sigma^2 h``.

    Parameters
    ----------
    cov : (N, N) array, symmetric positive definite, field units^2 (e.g.
        :func:`torchfield.placement.prior_covariance`).
    s2 : ``sigma^2 h`` (> 0; field units^2 s), so that ``Lam`` has the units of G (s).
    n : the number of robots N.

    Raises
    ------
    TypeError, ValueError
        If ``cov`` is not an (N, N) finite symmetric positive definite array (or is singular to
        working precision), or ``s2`` is not a finite number > 0.
    """

    def __init__(self, cov, s2: float, n: int):

        C = check_covariance(cov, n)
        self.s2 = float(s2)
        if not (self.s2 > 0 and math.isfinite(self.s2)):
            raise ValueError(f"sigma^2 h (the prior precision's scale) must be finite and > 0, got {s2}")
        self.n = n
        ev = torch.linalg.eigvalsh(C)
        slack = 8 * n * torch.finfo(_F64).eps * float(ev[-1])  # Weyl: computed within this
        if not float(ev[0]) > slack:
            raise ValueError(f"prior_cov is singular to working precision (eigenvalues from "
                             f"{float(ev[0]):.3g} to {float(ev[-1]):.3g}); add a small multiple of "
                             "the identity (a jitter)")
        #: A rigorous lower bound on ``lambda_min(Lam)``; ``norm`` an upper bound on ``||Lam||_2``.
        self.min = self.s2 / (float(ev[-1]) + slack)
        self.norm = self.s2 / (float(ev[0]) - slack)
        self.cov = C
        self._chol = {torch.device("cpu"): torch.linalg.cholesky(C)}

    def _factor(self, device) -> torch.Tensor:
        device = torch.device(device)
        if device not in self._chol:
            self._chol[device] = self._chol[torch.device("cpu")].to(device)
        return self._chol[device]

    def apply(self, v: torch.Tensor) -> torch.Tensor:
        """``Lam v`` for v (..., N), computed in float64 and returned in v's dtype."""
        flat = v.reshape(-1, self.n).to(_F64).T
        out = self.s2 * torch.cholesky_solve(flat, self._factor(v.device))
        return out.T.reshape(v.shape).to(v.dtype)

    def matrix(self, dtype=_F64, device="cpu") -> torch.Tensor:
        """``Lam`` as a dense (N, N) matrix (symmetrised), in ``dtype`` on ``device``."""
        Lam = self.s2 * torch.cholesky_inverse(self._factor(device))
        return (0.5 * (Lam + Lam.T)).to(dtype)

    def __repr__(self):
        return f"PriorPrecision(N={self.n}, s2={self.s2:.3g}, lambda_min>={self.min:.3g})"
