"""The Tikhonov objective J, its gradient by the discrete adjoint, and their autograd rules
(SPEC §3). The public entry points are :class:`~torchfield.observer.Observer`'s
``objective``, ``gradient`` and ``objective_and_gradient``; this module holds what they run::

    J(x0) = 1/2 sum_m sum_j W_mj (C exp(-L t_m) x0 - y_m)_j^2 + lam/2 ||x0 - prior||^2
    p_M = w_M C^T r_M;   p_m = exp(-L h) p_{m+1} + w_m C^T r_m;   grad J = p_0 + lam (x0 - prior)

(``W`` the trapezoid weight of each received sample, SPEC §9). With per-robot sample times
(SPEC §13) ``W_mj`` is robot j's trapezoid weight on its own times at the union time ``t_m`` (0
where it has no sample), and the adjoint steps each interval of the union grid,
``p_m = exp(-L (t_{m+1} - t_m)) p_{m+1} + C^T W_m r_m``, or for the spectral propagators sums
``sum_s W_s exp(-L t_s) C^T r_s`` over the samples held in one product (the same sum). Everything
works on the observer's internal layout (G, B, ...) and takes the observer as its first argument;
it never imports :mod:`torchfield.observer`.
"""

from __future__ import annotations

import torch

from . import layout
from .normal import resolve_form
from .propagators import serial
from .threads import single_threaded

__all__ = ["ANCHOR_EVERY", "OPERATORS", "AdjointObjective", "AdjointObserve", "gramian_gradient",
           "objective", "objective_and_gradient", "operator_form", "quadratic",
           "residual_objective", "sweep_gradient"]

#: How products with the sampled Gramian G are formed (``operator=`` of gradients and solvers).
OPERATORS = ("auto", "sweep", "gramian")

#: Optimisers evaluating J through the Gramian re-anchor on an exact sweep evaluation this
#: often (see :func:`quadratic`).
ANCHOR_EVERY = 25


def residual_objective(obs, x3, y3, lam, prior3):
    """J (G, B) and the weighted residuals ``W r`` (G, B, M+1, k) by plain torch ops (autograd
    can trace it): one forward sweep, no cancellation near the minimum. The passes over the
    residuals run on one thread where they are small (:func:`~torchfield.propagators.serial`):
    the forward map's products keep every thread."""
    reads = obs.forward(x3)
    with single_threaded(serial(reads, reads.numel())):
        r = reads - y3
        wr = obs.weighted(r)
        J = 0.5 * (wr * r).sum((-2, -1))
        if lam:
            J = J + 0.5 * lam * ((x3 - prior3) ** 2).sum(-1)
    return J, wr


def sweep_gradient(obs, x3, y3, lam, prior3):
    """``(J, grad J)`` by the forward sweep and the adjoint recursion on the residuals."""
    J, wr = residual_objective(obs, x3, y3, lam, prior3)
    g = obs.adjoint(wr)
    if lam:
        g = g + lam * (x3 - prior3)
    return J, g


def operator_form(obs, operator: str) -> str:
    """The form of G that ``operator`` (``"auto"``/``"sweep"``/``"gramian"``) means for ``obs``."""
    if operator not in OPERATORS:
        raise ValueError(f"unknown operator {operator!r}; use 'auto', 'sweep' or 'gramian'")

    return resolve_form(obs, {"gramian": "matrix"}.get(operator, operator))


def gramian_gradient(obs, x3, y3, lam, prior3, ne):
    """(J, grad J) as ``G x0 + lam (x0 - prior) - b`` from one adjoint sweep over the data.

    J from the expanded quadratic loses digits by cancellation near the minimum (absolute
    error ~ eps * sum_m w_m |y_m|^2, which can exceed J itself); the gradient is as accurate
    as the sweep's to ~eps * |b|.
    """
    wy = obs.weighted(y3)
    b = obs.adjoint(wy)
    Gx = ne.gram(x3)
    J = 0.5 * (wy * y3).sum((-2, -1)) + ((0.5 * Gx - b) * x3).sum(-1)
    g = Gx - b
    if lam:
        d = x3 - prior3
        J, g = J + 0.5 * lam * (d * d).sum(-1), g + lam * d
    return J, g


def quadratic(obs, y3, lam, prior3, operator: str = "auto", anchor_every: int = ANCHOR_EVERY):
    """``(x3 -> (J, grad J), form)`` for an optimiser's repeated evaluations on fixed data.

    With G held as a matrix, every ``anchor_every``-th evaluation is exact (forward and
    adjoint sweeps on the residuals) and the ones between are its Taylor expansion, exact
    for a quadratic: ``g = g_a + A d``, ``J = J_a + (g_a + A d / 2).d`` with ``d = x - x_a``
    and ``A = G + lam I``, one product with G each. Re-anchoring keeps the rounding error at
    ~eps * (|J_a| + |A d|.|d|), i.e. near the residual form's even close to the minimum,
    where the expanded quadratic of :func:`gramian_gradient` loses J to cancellation. In
    float32 ``"auto"`` means sweeps: at eps ~ 1e-7 the expansions' rounding stalls
    L-BFGS's line search (measured: J 30x higher on the paper's case).
    """
    single = operator == "auto" and obs.dtype == torch.float32
    used = "sweep" if single else operator_form(obs, operator)
    exact = lambda x3: sweep_gradient(obs, x3, y3, lam, prior3)
    if used == "sweep":
        return exact, used
    ne = obs.normal_equations(lam, used)
    anchor = {"calls": 0}

    def value_and_grad(x3):
        if anchor["calls"] % anchor_every == 0:
            J, g = exact(x3)
            anchor.update(x=x3.clone(), J=J, g=g)
        else:
            d = x3 - anchor["x"]
            Ad = ne.matvec(d)
            g = anchor["g"] + Ad
            J = anchor["J"] + ((anchor["g"] + 0.5 * Ad) * d).sum(-1)
        anchor["calls"] += 1
        return J, g

    return value_and_grad, used


def _small_input(obs, y) -> bool:
    """True where the checks of series ``y`` (a NaN scan for lost samples, one for finiteness)
    should run on one thread: small CPU input (:func:`~torchfield.propagators.serial`)."""
    if isinstance(y, torch.Tensor):
        return serial(y, y.numel())
    return obs.device.type == "cpu"  # a list or an array: on the CPU until checked


def objective(obs, x0, y, lam: float = 0.0, prior=None, adjoint: bool = True) -> torch.Tensor:
    """``J(x0)`` per field in the user's layout (:meth:`Observer.objective
    <torchfield.observer.Observer.objective>`)."""
    with single_threaded(_small_input(obs, y)):  # the input checks: passes over y
        obs, y = layout.received(obs, y)
        x3, y3, lam, p3, lead = obs._pair(x0, y, lam, prior)
    if adjoint:
        J = AdjointObjective.apply(x3, y3, p3, lam, obs)
    else:
        J, _ = residual_objective(obs, x3, y3, lam, p3)
    return lead.out(J, tail=0)


def objective_and_gradient(obs, x0, y, lam: float = 0.0, prior=None, operator: str = "sweep"):
    """``(J, grad J)`` in the user's layout (:meth:`Observer.objective_and_gradient
    <torchfield.observer.Observer.objective_and_gradient>`)."""
    with single_threaded(_small_input(obs, y)):  # the input checks: passes over y
        obs, y = layout.received(obs, y)
        x3, y3, lam, p3, lead = obs._pair(x0, y, lam, prior)
    single = operator == "auto" and obs.dtype == torch.float32  # J would lose its digits
    form = "sweep" if single else operator_form(obs, operator)
    with torch.no_grad():
        if form == "sweep":
            J, g = sweep_gradient(obs, x3, y3, lam, p3)
        else:
            J, g = gramian_gradient(obs, x3, y3, lam, p3, obs.normal_equations(lam, form))
    return lead.out(J, tail=0), lead.out(g, tail=1)


class AdjointObjective(torch.autograd.Function):
    """J with a backward pass by the discrete adjoint: stores the residual series, not the states."""

    @staticmethod
    def forward(ctx, x3, y3, p3, lam, obs):
        with torch.no_grad():
            J, wr = residual_objective(obs, x3, y3, lam, p3)
        ctx.save_for_backward(x3, p3, wr)
        ctx.lam, ctx.obs = lam, obs
        return J

    @staticmethod
    def backward(ctx, gJ):
        x3, p3, wr = ctx.saved_tensors
        obs = ctx.obs
        gx = gy = gp = None
        if ctx.needs_input_grad[0]:
            gx = obs.adjoint(wr)
            if ctx.lam:
                gx = gx + ctx.lam * (x3 - p3)
            gx = gJ[..., None] * gx
        if ctx.needs_input_grad[1]:
            gy = -gJ[..., None, None] * wr  # dJ/dy_m = -w_m r_m
        if ctx.needs_input_grad[2]:
            gp = -gJ[..., None] * ctx.lam * (x3 - p3)
        return gx, gy, gp, None, None


class AdjointObserve(torch.autograd.Function):
    """The forward map with its transpose (the adjoint sweep) as the backward pass."""

    @staticmethod
    def forward(ctx, x3, obs):
        ctx.obs = obs
        with torch.no_grad():
            return obs.forward(x3)

    @staticmethod
    def backward(ctx, gy):
        return ctx.obs.adjoint(gy), None
