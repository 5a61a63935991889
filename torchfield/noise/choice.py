"""The result of :func:`~torchfield.noise.choose_lam`: :class:`LamChoice` (SPEC §7)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["LamChoice"]


@dataclass
class LamChoice:
    """The result of :func:`choose_lam`; ``*batch`` is the batch shape of ``y``.

    Attributes
    ----------
    lam : (*batch,) float64, the chosen lam per field (same units as ``G``: s, SPEC §3).
    lams : (n,) float64, the candidate grid the curves were evaluated on.
    curve : (*batch, n) float64, the rule's curve on ``lams``: the GCV function ``V`` (gcv),
        ``rho / (tau^2 sigma^2 k sum_m w_m)`` (discrepancy: <= 1 where satisfied), the
        curvature ``kappa`` (lcurve), ``log p(y | lam)`` (evidence).
    index : (*batch,) long, the grid index the rule picked (before refinement; for a field
        the discrepancy principle leaves unmet, the fallback's index).
    rule : the rule's name.
    sigma : (*batch,) float64 or None: the given sigma, or for ``"evidence"`` without sigma the
        profiled ``sigma = (s^2 / h)^(1/2)`` at the chosen lam (field units).
    refined : whether ``lam`` was refined off the grid (``lams=None``).
    rho, eta : (*batch, n) float64, residual ``rho(lam)`` (field units^2 s) and solution norm
        ``eta(lam) = ||x_lam - prior||`` on ``lams`` (SPEC §7).
    dof : (G, n) float64, ``t(lam) = tr(G (G + lam I)^-1)`` on ``lams`` per topology ((*batch, n),
        per field, with per-field masks: one Gramian per field).
    info : ``n_d``, ``h``, ``form``; for the discrepancy principle also ``tau``, ``unsatisfied``
        (int, how many fields no candidate lam brought down to the bound), ``unmet`` ((*batch,)
        bool, which ones) and ``fallback`` (the ``unmet`` option that chose their lam).

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> net, g = tf.grid(4), torch.Generator().manual_seed(0)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> y = obs.observe(tf.gaussian_field(net.positions), noise=0.01, generator=g)
    >>> choice = tf.choose_lam(obs, y, lams=[1e-6, 1e-5, 1e-4, 1e-3])
    >>> choice.curve.shape, choice.refined, bool(torch.isclose(choice.lam, choice.lams).any())
    (torch.Size([4]), False, True)
    """

    lam: torch.Tensor
    lams: torch.Tensor
    curve: torch.Tensor
    index: torch.Tensor
    rule: str
    sigma: torch.Tensor | None
    refined: bool
    rho: torch.Tensor
    eta: torch.Tensor
    dof: torch.Tensor
    info: dict = field(default_factory=dict)

    def __repr__(self):
        lam = self.lam.reshape(-1)
        return (f"LamChoice(rule={self.rule}, fields={lam.numel()}, lam in "
                f"[{float(lam.min()):.3g}, {float(lam.max()):.3g}], grid={self.lams.numel()} "
                f"points, refined={self.refined})")
