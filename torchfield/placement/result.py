"""The result of a placement: :class:`Placement` (SPEC §8)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

__all__ = ["Placement"]


@dataclass
class Placement:
    """The result of :func:`place_sensors` for one network (SPEC §8).

    Attributes
    ----------
    accessible : LongTensor (k,), the chosen robots, sorted.
    value : float, the criterion on ``accessible``, exact (dense float64, untruncated kernel):
        ``log det(G_S + lam I)`` (dopt), ``tr (G_S + lam I)^-1`` in seconds^-1 (aopt),
        ``lambda_min(G_S + lam I)`` in seconds (eopt), ``tr W_O(S)`` in seconds (trace).
        Not negated: ``aopt`` is to be minimised, the others maximised.
    criterion, method : what was asked for; ``refine`` is ``"swap"`` or ``None``.
    order : LongTensor (k,), the robots in the order they were chosen (``fixed`` first;
        after swaps, a swapped-in robot takes the place of the one it replaced).
    history : float64 tensor (k - len(fixed),), the criterion after each greedy step (the
        greedy's own running value, before any swap); empty for the baselines.
    seconds : wall-clock time of the whole call for this network (a topology batch shares
        the setup, which is counted in the first network's time).
    swaps : number of exchanges made by the refinement; ``passes`` the exchange passes run.
    evaluations : candidate gains evaluated by the greedy (N per step without laziness).
    rank : r, the rank kept of the time kernel K; ``truncation``: the largest dropped
        eigenvalue of K (seconds), a bound on the spectral-norm error of every ``G_S`` used by
        the greedy. For a schedule or a mask (the per-robot model) r is the largest rank kept
        of a robot's Gramian and ``truncation`` bounds each ``G_i``'s error (with eigh's
        backward error), so a k-set's ``G_S`` is within ``k * truncation``.
    lam, T, rate : the problem's Tikhonov weight, horizon (s) and sample rate (Hz); ``lam`` is
        ``nan`` with a smooth prior (``prior_length`` / ``prior_cov``: the weight is the matrix
        ``Lam = sigma^2 h C^-1``, SPEC §8).
    network : the network's name.
    bound : the certificate (same units as ``value``; SPEC §8): for dopt an upper bound on the
        best ``log det`` over every admissible k-set, for aopt a lower bound on the best trace
        of the inverse, for eopt an upper bound on the best ``lambda_min``, for trace the best
        trace; from the convex relaxation (:mod:`torchfield.placement.relaxation`), rigorous
        whenever its solver stops. ``nan`` where not computed, with the reason in
        ``info["bound_reason"]``.
    gap : ``|bound - value|`` (``nan`` without a bound): how far ``value`` can at most be from the
        best k-set. Zero only where the relaxation is tight; a positive gap does not mean the
        placement is not optimal.
    info : ``starts`` (value reached by each swap search), ``relaxation`` (the
        :class:`~torchfield.placement.Relaxation`), ``relaxed`` (its value), ``bound_seconds``,
        ``bound_iterations``, ``bound_converged``, ``bound_reason``, ``bayesian`` (sigma,
        prior_std, ``s2 = sigma^2 h``, ``prior``: ``"white"``, ``"squared-exponential"`` (with
        ``prior_length``) or ``"covariance"``), ``constraints`` (those applied), ``model``
        (``"modal"``, or ``"per-robot"`` for a schedule or a mask, SPEC §9), ``loss``.

    Examples
    --------
    >>> import torchfield as tf
    >>> p = tf.place_sensors(tf.chain(10), 2, T=5.0, method="first")
    >>> p.accessible.tolist(), p.method, p.refine, p.criterion
    ([0, 1], 'first', None, 'dopt')
    """

    accessible: torch.Tensor
    value: float
    criterion: str
    method: str
    refine: str | None
    order: torch.Tensor
    history: torch.Tensor
    seconds: float
    swaps: int = 0
    passes: int = 0
    evaluations: int = 0
    rank: int = 0
    truncation: float = 0.0
    lam: float = 0.0
    T: float = 50.0
    rate: float = 10.0
    network: str = ""
    bound: float = math.nan
    gap: float = math.nan
    info: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        return int(self.accessible.numel())
