"""The result of :func:`~torchfield.solvers.reconstruct`: :class:`Reconstruction`, with its
certificate (SPEC §3)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["Reconstruction"]


#: The keys of ``Reconstruction.info`` on every route (None where a route has none).
INFO_KEYS = ("route", "propagator", "form", "operator", "prior", "prior_cov", "rule", "sigma")


@dataclass
class Reconstruction:
    """The result of :func:`reconstruct`; tensors carry the batch shape of ``y`` (``lead``).

    Attributes
    ----------
    x0 : (*lead, N)       the reconstructed initial field.
    objective : (*lead,)  final J.
    grad_norm : (*lead,)  final ``||grad J|| = ||(G + lam I) x - b||``, recomputed.
    residual : (*lead,)   ``||(G + lam I) x - b|| / ||b||`` of the normal equations, recomputed
        at the end (in float64 where refinement ran), not the solver's own recurrence
        (``G + Lam`` and ``b = b0 + Lam prior`` with ``prior_cov``).
    error_bound : (*lead,) a bound on ``||x0 - x*|| / ||x*||``, ``x*`` the exact minimiser of J
        for the data as given (float64 data for a float32 observer: those, not their float32
        rounding) (``inf`` where none can be given, e.g. lam = 0 without a known spectrum). It
        covers the residual, the rounding of the products, the rounding of ``x0`` itself where
        it lies below the dtype's normal range (float32 under 1.2e-38: few significant bits
        left) and, for rk4/chebyshev, their stated ``tol``;
        with ``prior_cov`` it divides by ``lambda_min(Lam) >= sigma^2 h / lambda_max(C)``
        (raised by G's spectrum where known) and holds for the C that the products with
        ``Lam = sigma^2 h C^-1`` are exact for (Cholesky solves: C to a backward error of rounding).
    iterations : (*lead,) iterations per field (0 for direct).
    converged : (*lead,)  bool: the recomputed residual met ``tol`` (or its rounding floor) and
        ``error_bound <= max_error_bound``.
    history : (iterations + 1, *lead) J after each iteration.
    seconds : wall-clock time of the solve.
    lam : (*lead,) the lam of each field (``nan`` with ``prior_cov``: the weight is the matrix
        Lam); ``lam_rule`` the rule that chose it (or None).
    unobservable : (N,) bool mask (or (G, N)) of robots in components without an accessible
        robot, returned at the prior (``unobservable="prior"``), or None.
    info : route ("direct/rows", "cg/sweep", ...), propagator, form, refinement, options.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.chain(8)
    >>> obs = tf.Observer(net, [0], T=5.0, rate=10.0)
    >>> res = tf.reconstruct(obs, obs.observe(tf.gaussian_field(net.positions)))
    >>> res.route, res.iterations.item(), res.converged.item(), bool(res.error_bound < 1e-3)
    ('direct/modal', 0, True, True)
    """

    x0: torch.Tensor
    method: str
    objective: torch.Tensor
    grad_norm: torch.Tensor
    residual: torch.Tensor
    error_bound: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    history: torch.Tensor
    seconds: float
    lam: torch.Tensor
    lam_rule: str | None = None
    unobservable: torch.Tensor | None = None
    info: dict = field(default_factory=dict)

    @classmethod
    def from_fields(cls, lead, *, x, method: str, objective, grad_norm, residual, error_bound,
                    iterations, converged, history, seconds: float, lam, lam_rule=None,
                    unobservable=None, **info) -> Reconstruction:
        """The one place a Reconstruction is made. Every per-field tensor comes in the solvers'
        (G, B) layout (``x`` (G, B, N), ``history`` (steps, G, B)) and leaves in the data's
        batch shape (``lead``, :func:`torchfield.layout.fields`); ``info`` carries every key of
        :data:`INFO_KEYS` (None where a route has nothing to say) and any others given."""
        def out(t):
            return lead.out(t, tail=0)

        return cls(x0=lead.out(x, tail=1), method=method, objective=out(objective),
                   grad_norm=out(grad_norm), residual=out(residual), error_bound=out(error_bound),
                   iterations=out(iterations), converged=out(converged),
                   history=history.reshape(history.shape[0], *lead.shape), seconds=seconds,
                   lam=out(lam), lam_rule=lam_rule, unobservable=unobservable,
                   info={**dict.fromkeys(INFO_KEYS), **info})

    @property
    def route(self) -> str:
        """Which route ran, e.g. ``"direct/rows"`` or ``"cg/sweep"``."""
        return self.info.get("route", self.method)

    def relative_error(self, x_true) -> torch.Tensor:
        """``||x0 - x_true|| / ||x_true||`` per field."""
        x_true = torch.as_tensor(x_true, dtype=self.x0.dtype, device=self.x0.device)
        return (self.x0 - x_true).norm(dim=-1) / x_true.norm(dim=-1)

    def __repr__(self):
        return (f"Reconstruction(route={self.route}, shape={tuple(self.x0.shape)}, "
                f"iterations≤{int(self.iterations.max())}, converged={int(self.converged.sum())}/"
                f"{self.converged.numel()}, error_bound≤{float(self.error_bound.max()):.2g}, "
                f"seconds={self.seconds:.3g})")
