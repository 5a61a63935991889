"""Prior covariances for noise-aware placement (SPEC §8, "Smooth priors").

With noise ``sigma`` per sample and the prior ``x0 ~ N(x_prior, C)`` the posterior precision is
``(G_S + Lam) / s2`` with ``s2 = sigma^2 h`` and ``Lam = s2 C^-1``; ``C = prior_std^2 I`` gives
``Lam = lam I``, ``lam = s2 / prior_std^2`` (SPEC §7). :class:`_Prior` holds ``Lam`` in a placement
model's modal coordinates (``Lam_modal = V^T Lam V``) with what the greedy and the exact
evaluations need: its inverse ``C_modal / s2`` (the greedy's start, ``(G_S + Lam)^-1`` at the
empty set), ``log det Lam``, ``tr Lam^-1`` and ``lambda_min(Lam)``.

:func:`prior_covariance` builds the squared-exponential covariance on the robots' positions,

    C_ij = prior_std^2 (exp(-|p_i - p_j|^2 / (2 length^2)) + JITTER delta_ij),

the jitter (:data:`JITTER`) keeping ``C`` invertible (``cond C <= (N + JITTER) / JITTER``).

Functions ``_reg*`` give the regulariser of either kind (a float ``lam`` or a :class:`_Prior`)
so that the criteria, the greedy, the swaps and the relaxation share one code path.
"""

from __future__ import annotations

import math

import torch

from ..networks import Network
from ..validate import positive_number as _positive
from ..validate import renamed_keyword

__all__ = ["JITTER", "prior_covariance"]

_F64 = torch.float64

#: Relative jitter added to the squared-exponential correlation's diagonal.
JITTER = 1e-6


@renamed_keyword("net", "network")
def prior_covariance(network: Network, length: float, std: float = 1.0) -> torch.Tensor:
    """The squared-exponential prior covariance of a field on the robots' positions (SPEC §8).

    ``C_ij = std^2 (exp(-|p_i - p_j|^2 / (2 length^2)) + JITTER delta_ij)`` with ``p_i`` the
    robots' positions (``network.positions``, unit square, SPEC §1) and ``JITTER = 1e-6``. It is the
    prior that ``place_sensors(..., sigma=..., prior_std=std, prior_length=length)`` places by;
    the matching reconstruction is the posterior mean with the same ``C`` (docs/placement.md).

    Parameters
    ----------
    network : Network
        The network (its positions).
    length : float
        Correlation length ``ell`` (> 0), in the units of the positions. For Gaussian bumps of
        width ``s`` at a uniformly random centre, ``E[x(p) x(q)]`` falls as
        ``exp(-|p - q|^2 / (4 s^2))``: ``length = sqrt(2) s``.
    std : float
        Prior standard deviation of the field at each robot (field units, > 0; default 1): the
        field's RMS spread about the prior mean.

    Returns
    -------
    Tensor
        (N, N) float64, symmetric positive definite.

    Raises
    ------
    TypeError, ValueError
        If ``network`` is not a Network or ``length`` / ``std`` are not finite numbers > 0.

    Examples
    --------
    >>> import torchfield as tf
    >>> C = tf.placement.prior_covariance(tf.chain(4), length=0.25, std=0.5)
    >>> C.shape, round(float(C[0, 0]), 6), round(float(C[0, 1]), 4)
    (torch.Size([4, 4]), 0.25, 0.0338)
    """
    if not isinstance(network, Network):
        raise TypeError(f"network must be a torchfield Network, got {type(network).__name__}")
    length = _positive(length, "prior correlation length prior_length")
    std = _positive(std, "prior standard deviation prior_std")
    p = network.positions.to(_F64)
    d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    C = torch.exp(-d2 / (2.0 * length**2))
    C.diagonal().add_(JITTER)
    return std**2 * C


class _Prior:
    """``Lam = s2 C^-1`` of one network in its model's modal coordinates (see module docstring).

    ``mat``: ``V^T Lam V`` (N, N); ``inv``: ``V^T C V / s2``; ``logdet``: ``log det Lam``;
    ``trace_inv``: ``tr Lam^-1``; ``min``: ``lambda_min(Lam)``; ``info``: a description.
    """

    def __init__(self, C: torch.Tensor, s2: float, V: torch.Tensor, info: dict):
        n = C.shape[0]
        Cm = V.T @ C @ V
        Cm = 0.5 * (Cm + Cm.T)
        R, err = torch.linalg.cholesky_ex(Cm)
        if int(err) != 0:
            raise ValueError("the prior covariance is not positive definite to rounding; add a "
                             "small multiple of the identity (a jitter)")
        Lam = s2 * torch.cholesky_inverse(R)
        self.n = n
        self.mat = 0.5 * (Lam + Lam.T)
        self.inv = Cm / s2
        self.logdet = n * math.log(s2) - 2.0 * float(R.diagonal().log().sum())
        self.trace_inv = float(Cm.diagonal().sum()) / s2
        self.min = s2 / float(torch.linalg.eigvalsh(Cm)[-1])
        self.info = info


def _reg(lam, n: int) -> torch.Tensor:
    """The regulariser as a matrix: ``lam I`` (float) or the prior's modal ``Lam`` (N, N)."""
    if isinstance(lam, _Prior):
        return lam.mat
    return lam * torch.eye(n, dtype=_F64)


def _reg_inv(lam, n: int) -> torch.Tensor:
    """``(G_S + reg)^-1`` at the empty set: ``I / lam`` or ``C_modal / s2`` (a fresh tensor)."""
    if isinstance(lam, _Prior):
        return lam.inv.clone()
    return torch.eye(n, dtype=_F64) / lam


def _reg_logdet(lam, n: int) -> float:
    return lam.logdet if isinstance(lam, _Prior) else n * math.log(lam)


def _reg_trace_inv(lam, n: int) -> float:
    return lam.trace_inv if isinstance(lam, _Prior) else n / lam


def _reg_min(lam) -> float:
    """The regulariser's smallest eigenvalue (``lam`` for ``lam I``)."""
    return lam.min if isinstance(lam, _Prior) else lam
