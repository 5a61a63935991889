"""Reconstruction of the initial field: minimise J of SPEC §3 for every field of a batch.

One public entry point, :func:`reconstruct`, with the solvers in a registry (:data:`SOLVERS`):

``auto``    (default) the fastest exact route: ``direct`` through a form of G that holds it
            as a matrix (closed form for spectral propagators; block by block for grids read
            on whole rows, any N that fits in memory), else ``cg`` with matrix-free sweeps.
``cg``      conjugate gradient on the normal equations ``(G + lam I) x = b`` (SPEC §3).
            ``operator="sweep"``: every product is one forward and one adjoint sweep (any N,
            any propagator); ``"gramian"``: products with G held as a matrix; ``"auto"``
            picks the matrix where it is closed-form. Every field has its own step sizes and
            stopping test; converged fields are frozen while the rest go on.
``direct``  ``x*`` by Cholesky factorisations of ``G + lam I`` (dense, modal or per block).
``lbfgs``   ``torch.optim.LBFGS`` (strong Wolfe), **per problem**: torch's L-BFGS flattens a
            batch into one vector with one line search (pytorch #49993).
``adam``    ``torch.optim.Adam`` on the batch (elementwise, so fields stay independent).

Every result certifies itself (:class:`Reconstruction`): the residual of the normal
equations is recomputed at the end, and ``error_bound`` bounds the distance to the exact
minimiser from it and a lower bound on the spectrum of ``G + lam I``. ``converged`` is
True only where that bound is below ``max_error_bound`` (default 1e-3). In float32 the
default is mixed-precision refinement: the expensive products and factorisations run in
float32 and the residuals and corrections are accumulated in float64.

With a Gaussian prior covariance (``prior_cov=C``, ``sigma``; SPEC §8, "Smooth priors") the
weight ``lam I`` is replaced by the matrix ``Lam = sigma^2 h C^-1`` (a
:class:`~torchfield.normal.prior.PriorPrecision` on the normal equations): ``x*`` is then the
posterior mean ``(G + Lam)^-1 (b0 + Lam prior)``, by ``direct`` (dense or modal form) or ``cg``,
and the certificate's lower bound on the spectrum is ``lambda_min(Lam) >= sigma^2 h /
lambda_max(C)``.
"""

from __future__ import annotations

import inspect
import logging
import math
import time
import warnings
from dataclasses import dataclass, field

import torch

from .errors import AccuracyWarning, DivergenceError
from .layout import received
from .noise import choose_lam, each_field, field_by_field, lowrank_gram
from .normal import PriorPrecision, normal_equations
from .normal.base import check_lam
from .observability import unobservable_robots
from .observer import Observer, check_number
from .progress import _Null as _NullBar
from .progress import progress_bar
from .propagators import check_solve_work

__all__ = ["SOLVERS", "AccuracyWarning", "DivergenceError", "Reconstruction", "reconstruct"]

log = logging.getLogger("torchfield")


#: float32 CG refinement: each float64 outer step is preconditioned by at most this many
#: float32 CG iterations, to this relative residual.
REFINE_INNER_ITER = 200
#: Float64 steps a refined matrix-free solve is estimated to take (measured: 3 to 8) when its
#: work is checked before it starts (torchfield.propagators.check_solve_work).
REFINE_OUTER_ESTIMATE = 5
REFINE_INNER_TOL = 1e-6

#: Where lam alone cannot certify a result, forms holding G compute its spectrum for a
#: sharper bound up to this N.
SPECTRUM_FOR_BOUND_MAX_N = 4096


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


def _dot(a, b):
    return (a * b).sum(-1)


def _check_growth(J, J0, what, it, factor=1e3):
    """An objective far above its starting value means the optimiser is diverging."""
    if (J > factor * J0.clamp_min(torch.finfo(J0.dtype).tiny)).any():
        raise DivergenceError(f"{what} grew from {float(J0.max()):.3g} to {float(J.max()):.3g} by "
                              f"iteration {it}; lower the learning rate")


def _check(x, what, it):
    if not torch.isfinite(x).all():
        raise DivergenceError(f"{what} became NaN/inf at iteration {it}; check the data's scale, "
                              "lam, and (for adam) the learning rate")


# ---------------------------------------------------------------------------- option checks
def _int_option(value, what, minimum):
    if isinstance(value, bool) or not isinstance(value, int) and not (
            isinstance(value, float) and value.is_integer()):
        raise TypeError(f"{what} must be an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _bool_option(value, what):
    if not isinstance(value, bool):
        raise TypeError(f"{what} must be True, False or None, got {value!r}")
    return value


_OPTION_CHECKS = {
    "tol": lambda v: check_number(v, "tol"),
    "max_iter": lambda v: _int_option(v, "max_iter", 1),
    "history_size": lambda v: _int_option(v, "history_size", 1),
    "lr": lambda v: check_number(v, "lr (the learning rate)"),
    "log_every": lambda v: _int_option(v, "log_every", 0),
    "stall": lambda v: _int_option(v, "stall", 1),
    "sync_every": lambda v: _int_option(v, "sync_every", 1),
    "progress": lambda v: _bool_option(v, "progress"),
}


# ------------------------------------------------------------------------ conjugate gradients
def _pcg(A, b, x, precond=None, tol=1e-14, max_iter=1000, stall=1000, log_every=0,
         sync_every=8, const=None, what="cg", progress=None):
    """Batched (flexible) preconditioned CG on ``A x = b`` for (G, B, N) fields.

    Fields stop on their own (relative residual ``tol``) and are frozen; the host reads the
    masks once every ``sync_every`` iterations only (no device sync per iteration). With a
    preconditioner the Polak-Ribiere beta keeps CG convergent when it varies (an inner solve).
    Returns x, iterations, reached (residual test met), stalled, history (J if ``const``).
    """
    r = b - A(x)
    z = precond(r) if precond else r
    d = z.clone()
    rz = _dot(r, z)
    bnorm = b.norm(dim=-1).clamp_min(torch.finfo(b.dtype).tiny)
    rn = r.norm(dim=-1)
    active = rn > tol * bnorm
    iters = torch.zeros(rz.shape, dtype=torch.long, device=b.device)
    best, best_it = rn.clone(), torch.zeros_like(iters)
    stalled = torch.zeros_like(active)
    bad = torch.zeros_like(active)
    history = [] if const is None else [const - 0.5 * _dot(x, b + r)]
    bar = progress_bar(max_iter, what, progress)
    it = 0
    while it < max_iter:
        if it % sync_every == 0:
            if bad.any():
                bar.close()
                raise DivergenceError(
                    f"{what} met a direction of non-positive curvature by iteration {it}: G + lam I "
                    "is singular to working precision; use lam > 0")
            if not active.any():
                break
            if it and not isinstance(bar, _NullBar):  # a host read, at the sync points only
                bar.update(sync_every)
                bar.set_postfix_str(f"{int(active.sum())} active, residual {float((rn / bnorm).max()):.1e}")
        it += 1
        Ad = A(d)
        dAd = _dot(d, Ad)
        bad |= active & ~(dAd > 0)
        step = active & (dAd > 0)
        alpha = torch.where(step, rz / torch.where(step, dAd, 1.0), 0.0)
        x = x + alpha[..., None] * d
        r = r - alpha[..., None] * Ad
        z_new = precond(r) if precond else r
        rz_new = _dot(r, z_new)
        num = _dot(r, z_new - z) if precond else rz_new
        beta = torch.where(step, num / torch.where(step, rz, 1.0), 0.0)
        d = torch.where(active[..., None], z_new + beta[..., None] * d, d)
        rz = torch.where(active, rz_new, rz)
        z = z_new
        iters += active.long()
        if const is not None:
            history.append(const - 0.5 * _dot(x, b + r))
        rn = r.norm(dim=-1)
        improved = rn < best
        best = torch.where(improved, rn, best)
        best_it = torch.where(improved, it, best_it)
        newly_stalled = active & (it - best_it >= stall)
        stalled |= newly_stalled
        active = active & (rn > tol * bnorm) & ~newly_stalled
        if log_every and it % log_every == 0:
            log.info("%s iteration %d: %d/%d fields active, max rel. residual %.3e", what, it,
                     int(active.sum()), active.numel(), float((rn / bnorm).max()))
    bar.close()
    if not torch.isfinite(x).all():
        raise DivergenceError(f"{what} iterate became NaN/inf; check the data's scale and lam")
    return x, iters, ~active & ~stalled, stalled, history


def _pcg_certified(obs: Observer, ne, y3, lam_f, p3, x3, precond, max_iter: int = 200):
    """PCG on ``(G + lam I) x = b`` with one lam per field (G, B), then :func:`_certify`.
    Returns (x, iterations, residual, error_bound)."""
    lam_x = lam_f[..., None].to(obs.dtype)
    rhs = ne.rhs(y3) + lam_x * p3
    x, iters, _, _, _ = _pcg(lambda v: ne.gram(v) + lam_x * v, rhs, x3, precond=precond,
                             tol=_default_tol(obs.dtype), max_iter=max_iter, stall=20)
    residual, bound, _, _ = _certify(obs, ne, y3, lam_f, p3, x)
    return x, iters, residual, bound


def _default_tol(dtype):
    # 50 eps: 1e-14 in float64 reaches x* to ~1e-9 on the paper's case (cond ~1.6e7).
    return 50 * torch.finfo(dtype).eps


def _full_sampling_preconditioner(obs: Observer, lam: float):
    """``r -> (f G_full + lam I)^-1 r`` for an observer with lost samples, or None.

    ``G_full`` is the Gramian with every sample received and ``f`` the received fraction:
    under scattered loss ``G ~ f G_full``, so CG on the masked ``G + lam I`` preconditioned by
    the closed-form solve of the full one (the rows or modal form) needs a few iterations
    where plain CG needs hundreds. Any SPD preconditioner leaves CG's answer exact. None
    when nothing is lost, lam = 0, or the full Gramian has no closed-form solve here."""
    if obs.mask is None or not lam > 0:  # lam = 0: G_full may be singular
        return None
    full = obs.unmasked()
    if full.plan.form("auto") not in ("rows", "modal"):
        return None
    f = obs.sampling.received_fraction()
    ne = full.normal_equations(lam / f, "auto")
    return lambda r: ne.solve(r) / f


def _cg(obs: Observer, y3, lam, p3, x3, ne, tol=None, max_iter=None, operator="auto", stall=1000,
        log_every=0, sync_every=8, progress=None):
    tol = _default_tol(obs.dtype) if tol is None else tol
    max_iter = max_iter or max(1000, 4 * obs.n)
    b = ne.rhs(y3, p3)
    _check(b, "CG right-hand side", 0)
    const = 0.5 * (obs.weighted(y3) * y3).sum((-2, -1)) + 0.5 * lam * _dot(p3, p3)
    if ne.prior is not None:
        const = const + 0.5 * _dot(p3, ne.prior.apply(p3))
    precond = _full_sampling_preconditioner(obs, lam) if ne.form == "sweep" else None
    x, iters, _, stalled, history = _pcg(ne.matvec, b, x3, precond=precond, tol=tol,
                                         max_iter=max_iter, stall=stall, log_every=log_every,
                                         sync_every=sync_every, const=const, progress=progress)
    if stalled.any():
        log.warning("cg: %d/%d fields stalled at their rounding floor above tol=%.1e",
                    int(stalled.sum()), stalled.numel(), tol)
    return x, iters, history, {"stalled": int(stalled.sum())}


def _direct(obs: Observer, y3, lam, p3, x3, ne):
    if not ne.has_matrix:
        ne = normal_equations(obs, lam, "matrix", ne.prior)
    b = ne.rhs(y3, p3)
    x = ne.solve(b)
    if ne.factor_cached():
        # One step of iterative refinement in working precision: cheap with the factor kept
        # (O(N^2)), and it removes most of the factorisation's backward error.
        x = x + ne.solve(b - ne.matvec(x))
    zeros = torch.zeros(x.shape[:2], dtype=torch.long, device=x.device)
    return x, zeros, [], {"form": ne.form}


# ---------------------------------------------------------------------- L-BFGS and Adam
def _lbfgs_one(obs: Observer, x0, y, lam, prior, tol, max_iter, history_size, operator):
    """torch.optim.LBFGS on one problem (shapes (1, 1, ...)): (x, iterations, J history, form)."""
    x = x0.clone().requires_grad_(True)
    value_and_grad, used = obs.quadratic(y, lam, prior, operator)
    _, g0 = value_and_grad(x0)
    gtol = tol * float(g0.abs().max())
    opt = torch.optim.LBFGS([x], lr=1.0, max_iter=max_iter, max_eval=2 * max_iter,
                            tolerance_grad=gtol, tolerance_change=0.0,
                            history_size=history_size, line_search_fn="strong_wolfe")
    hist = []

    def closure():
        J, grad = value_and_grad(x.detach())
        _check(grad, "L-BFGS gradient", len(hist))
        if hist:
            _check_growth(J.reshape(()), hist[0], "L-BFGS objective", len(hist))
        x.grad = grad
        hist.append(J.reshape(()))
        return J.sum()

    opt.step(closure)
    return x.detach(), opt.state[x].get("n_iter", 0), torch.stack(hist), used


def _lbfgs(obs: Observer, y3, lam, p3, x3, ne, tol=1e-10, max_iter=1000, history_size=20,
           operator="auto", log_every=0):
    G, B, _ = x3.shape
    out = x3.clone()
    iters = torch.zeros(G, B, dtype=torch.long, device=x3.device)
    histories, used = {}, set()
    for g in range(G):
        og = obs.select(g) if obs.batched else obs
        for b in range(B):
            sl = (slice(g, g + 1), slice(b, b + 1))
            m = og.mask
            ob = og.masked(m[:, b:b + 1] if m.shape[1] > 1 else m) if og.sampling.per_field else og
            x, iters[g, b], histories[g, b], op = _lbfgs_one(
                ob, x3[sl], y3[sl], lam, p3[sl], tol, max_iter, history_size, operator)
            used.add(op)
            out[g, b] = x[0, 0]
            if log_every:
                log.info("lbfgs problem (%d, %d): %d iterations, J=%.6g", g, b, iters[g, b],
                         histories[g, b][-1])
    length = max(len(h) for h in histories.values())
    history = [torch.stack([torch.stack([histories[g, b][min(i, len(histories[g, b]) - 1)]
                                         for b in range(B)]) for g in range(G)])
               for i in range(length)]
    return out, iters, history, {"per_problem": True, "operator": "/".join(sorted(used))}


def _adam(obs: Observer, y3, lam, p3, x3, ne, tol=1e-8, max_iter=5000, lr=None, operator="auto",
          log_every=0, sync_every=8, progress=None):
    x = x3.clone().requires_grad_(True)
    value_and_grad, used = obs.quadratic(y3, lam, p3, operator)
    if lr is None:  # a step of ~1 % of the field's scale
        lr = 1e-2 * max(float(y3.abs().max()), 1e-12)
    opt = torch.optim.Adam([x], lr=lr)
    J, g = value_and_grad(x.detach())
    _check(J, "Adam objective", 0)
    g0 = g.norm(dim=-1).clamp_min(torch.finfo(g.dtype).tiny)
    active = g.norm(dim=-1) > tol * g0
    iters = torch.zeros(active.shape, dtype=torch.long, device=x.device)
    history = [J]
    bar = progress_bar(max_iter, "adam", progress)
    it = 0
    while it < max_iter:
        if it % sync_every == 0:  # host reads once every sync_every steps
            _check(J, "Adam objective", it)
            _check(g, "Adam gradient", it)
            _check_growth(J, history[0], "Adam objective", it)
            if not active.any():
                break
            if it:
                bar.update(sync_every)
        it += 1
        x.grad = g
        before = x.detach().clone()
        opt.step()
        with torch.no_grad():
            x.copy_(torch.where(active[..., None], x, before))  # frozen fields stay put
        J, g = value_and_grad(x.detach())
        iters += active.long()
        history.append(J)
        active = active & (g.norm(dim=-1) > tol * g0)
        if log_every and it % log_every == 0:
            log.info("adam iteration %d: %d fields active, max J %.6g", it, int(active.sum()), float(J.max()))
    bar.close()
    _check(J, "Adam objective", it)
    return x.detach(), iters, history, {"lr": lr, "operator": used}


def _auto(obs: Observer, y3, lam, p3, x3, ne, **options):
    if ne.has_matrix:
        return _direct(obs, y3, lam, p3, x3, ne)
    return _cg(obs, y3, lam, p3, x3, ne, **options)


SOLVERS = {"auto": _auto, "cg": _cg, "direct": _direct, "lbfgs": _lbfgs, "adam": _adam}


# -------------------------------------------------------------------- unobservable robots
def _unobservable_message(mask):
    rows = mask.nonzero()[:, -1].unique()
    first = rows[:8].tolist()
    return (f"{int(rows.numel())} robot(s) (first: {first}) lie in connected component(s) with no "
            "accessible robot (or only read robots none of whose samples arrived; on a switching "
            "schedule, no chain of links in time order to a sensor before its last received "
            "sample): nothing they "
            "hold ever reaches a sensor, so they cannot be reconstructed. Read a robot in every "
            "component, or pass unobservable='prior' to "
            "return the prior there (res.unobservable marks them)")


# --------------------------------------------------------------------- honest convergence
def _certify(obs_c: Observer, ne_c, y3c, lam, p3c, x_c, extra_rel=None):
    """Residual and error bound of ``x_c`` for ``(G + lam I) x = b`` in ``obs_c``'s precision.

    ``lam`` is a float, or one per field (G, B) (lam chosen by a rule). ``||x - x*|| <=
    (||r|| + e) / mu`` with ``mu`` a rigorous lower bound on ``lambda_min(G + lam I)`` (lam,
    raised by the spectrum where known) and ``e`` a bound on the rounding of the computed
    residual and of G itself, ``(8 + sqrt N) eps (||A|| ||x|| + ||b||)``, plus
    ``2 e_P T ||x|| + e_P (T sum_m w_m ||y_m||^2)^(1/2)`` where the propagator is exact only to
    ``e_P = propagator.product_error(T)`` (a spectrum computed to ``eps ||L||``; rk4/chebyshev's
    ``tol``). Relative to ``||x*|| >= ||x|| - ||x - x*||``; zero data
    with a zero field is exact. With a prior precision on ``ne_c`` (``G + Lam``, lam = 0) the
    residual is that of ``(G + Lam) x = b0 + Lam prior``, ``||A|| <= ||G|| + ||Lam||`` and
    ``mu >= lambda_min(Lam)`` (Weyl) plus G's. Returns (residual, error_bound, floor, ||r||) per field.
    """
    lam_t = torch.as_tensor(lam, dtype=torch.float64, device=x_c.device)
    lam_t = lam_t.expand(x_c.shape[:2]) if lam_t.dim() == 0 else lam_t.reshape(x_c.shape[:2])
    lam_x = lam_t.to(x_c.dtype)[..., None]
    base = ne_c.shift(0.0)  # G (+ Lam): lam per field is added here
    b = base.rhs(y3c, p3c) + lam_x * p3c
    r = b - (base.matvec(x_c) + lam_x * x_c)
    eps = torch.finfo(obs_c.dtype).eps
    bn = b.norm(dim=-1).double()
    xn = x_c.norm(dim=-1).double()
    rn = r.norm(dim=-1).double()
    Anorm = base.norm_bound().double()[:, None] + lam_t + (0.0 if base.prior is None else base.prior.norm)
    slack = (8 + math.sqrt(obs_c.n)) * eps * (Anorm * xn + bn)
    if ne_c.product_error:  # the kernel form: products of a Gramian within this of G
        slack = slack + ne_c.product_error * xn
    # Propagators exact only to an absolute error eps_P over [0, T] (a computed spectrum,
    # rk4/chebyshev's tol): G is then off by 2 eps_P T and b by eps_P (T sum_m w_m ||y_m||^2)^(1/2).
    eps_P = obs_c.propagator.product_error(obs_c.T)
    if eps_P:
        yw = (obs_c.weighted(y3c) * y3c).sum((-2, -1)).double().sqrt()
        # per-robot times (SPEC §13): T becomes sum_m max_a W_ma, the bound on ||G|| it stands for
        Tw = float(obs_c.weights.double().sum()) if obs_c.sampling.irregular else obs_c.T
        slack = slack + eps_P * (2 * Tw * xn + math.sqrt(Tw) * yw)
    mu = base.lower_bound()[:, None] + lam_t
    tiny = torch.finfo(torch.float64).tiny
    inf = torch.full_like(rn, math.inf)
    dist = torch.where(mu > 0, (rn + slack) / mu.clamp_min(tiny), inf)
    denom = xn - dist
    bound = torch.where(denom > 0, dist / denom.clamp_min(tiny), inf)
    bound = torch.where((bn == 0) & (xn == 0), torch.zeros_like(bound), bound)  # x* = 0 exactly
    if extra_rel is not None:
        bound = bound + extra_rel * (1 + bound)
    return rn / bn.clamp_min(tiny), bound, slack / bn.clamp_min(tiny), rn


# ------------------------------------------------------------------- mixed precision
def _refined(method, obs, obs64, y3, lam, p3, x3, ne, options, y64, p64):
    """float32 solve, float64 residuals: flexible PCG in float64 preconditioned by the
    float32 solver (a Cholesky solve, or a few float32 CG iterations)."""
    form = ne.form
    ne64 = normal_equations(obs64, lam, form, ne.prior)
    b64 = ne64.rhs(y64, p64)
    scale = lambda r: r.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(torch.float64).tiny)
    if method == "direct" or (method == "auto" and ne.has_matrix):
        if not ne.has_matrix:
            ne = normal_equations(obs, lam, "matrix", ne.prior)
            ne64 = normal_equations(obs64, lam, ne.form, ne.prior)
            b64 = ne64.rhs(y64, p64)
        # The float32 Cholesky of an ill-conditioned G + lam I may fail: shift it by the least
        # multiple of eps32 ||G|| that factors (remembered per lam: a failed factorisation costs
        # as much as a good one). Any SPD preconditioner keeps the float64 PCG exact.
        shifts = ne._cache.setdefault("float32_shift", {})
        key = (lam, ne.prior)
        shift = shifts.get(key, 0.0)
        unit = torch.finfo(torch.float32).eps * (float(ne.norm_bound().max()) +
                                                 (0.0 if ne.prior is None else ne.prior.norm))
        for _ in range(8):
            inner_ne = ne.shift(lam + shift)
            try:
                inner_ne.solve(torch.zeros_like(x3[:, :1]))
                shifts[key] = shift
                break
            except DivergenceError:
                shift = 4 * shift if shift else unit
        else:
            raise DivergenceError("float32 Cholesky of G + lam I failed even when shifted; use float64")

        def precond(r):
            s = scale(r)
            return inner_ne.solve((r / s).float()).double() * s

        route = f"direct/{ne.form}+refine"
        inner_iters = 0
    else:
        inner_max = REFINE_INNER_ITER

        def precond(r):
            s = scale(r)
            z, *_ = _pcg(ne.matvec, (r / s).float(), torch.zeros_like(r, dtype=torch.float32),
                         tol=REFINE_INNER_TOL, max_iter=inner_max, sync_every=inner_max + 1,
                         progress=False)
            return z.double() * s

        route = f"cg/{form}+refine"
        inner_iters = inner_max
    tol = options.get("tol") or _default_tol(torch.float64)
    max_iter = options.get("max_iter") or max(200, obs.n)
    x64, iters, _, stalled, _ = _pcg(ne64.matvec, b64, x3.double(), precond=precond, tol=tol,
                                     max_iter=max_iter, stall=options.get("stall", 50),
                                     log_every=options.get("log_every", 0), what="refinement",
                                     progress=options.get("progress"))
    return x64, iters, {"refine": True, "route": route, "inner_iterations": inner_iters,
                        "stalled": int(stalled.sum()), "form": ne.form}, ne64


# ------------------------------------------------------------------------------ entry point
def reconstruct(obs: Observer, y, lam=None, method: str = "auto", prior=None, x_init=None,
                sigma=None, refine=None, max_error_bound: float = 1e-3,
                unobservable: str = "error", prior_cov=None, **options) -> Reconstruction:
    """Reconstruct the initial field from the accessible robots' series ``y`` (SPEC §3).

    Parameters
    ----------
    obs : Observer
    y : (..., M+1, k) tensor, the measured series (see :mod:`torchfield.observer` for shapes).
    lam : Tikhonov weight (a number >= 0; default 1e-6), or a rule that chooses it per field from
        the data (SPEC §7): ``"gcv"``, ``"discrepancy"`` (needs ``sigma``), ``"lcurve"``,
        ``"evidence"``. Not with ``prior_cov``. Each field gets its own lam (with per-field
        masks each field is chosen and solved alone, on its own Gramian:
        :func:`torchfield.choose_lam`).
    method : ``"auto"`` (default), ``"cg"``, ``"direct"``, ``"lbfgs"`` or ``"adam"``.
    prior : ``None``/``"zero"`` (the paper), ``"consensus"`` (the mean of the accessible robots
        at t = T), or a field broadcastable to x0 (with ``prior_cov``: the prior mean ``x_prior``).
    x_init : starting point of the iterative methods (default: the prior).
    sigma : the noise level (field units), for the lam rules that need it and ``prior_cov``.
    refine : mixed-precision refinement (float32 products, float64 residuals); default True
        for float32 observers and cg/direct/auto.
    max_error_bound : fields whose ``error_bound`` exceeds it are not ``converged`` and an
        :class:`AccuracyWarning` says so, with the remedies that apply to the run (raise lam;
        float64 for a float32 observer; more iterations for an iterative method; another rule,
        or a given lam, where a rule chose one too small to certify).
    unobservable : ``"error"`` (default) refuses a network with a component that holds no
        accessible robot; ``"prior"`` returns the prior there and marks it (with ``prior_cov``
        the exact minimiser there: the prior mean conditioned, through C, on the rest).
    prior_cov : a Gaussian prior covariance ``C`` of x0, (N, N) symmetric positive definite in
        field units^2 (e.g. :func:`torchfield.placement.prior_covariance`, the prior placement
        places by; SPEC §8, "Smooth priors"), with ``sigma`` (one number, > 0): ``lam I`` is
        replaced by ``Lam = sigma^2 h C^-1`` (h = 1 / rate), so ``x0`` is the posterior mean
        ``(G + Lam)^-1 (b0 + Lam prior)``. Methods ``auto``, ``direct`` (dense or modal form)
        and ``cg``; not with a ``lam``.
    options : solver options: ``tol``, ``max_iter``, ``log_every``; ``cg``: ``operator``,
        ``stall``, ``sync_every``, ``progress``; ``lbfgs``: ``history_size``, ``operator``;
        ``adam``: ``lr``, ``operator``, ``sync_every``, ``progress``. ``progress``: a bar on
        stderr (default: only when stderr is a terminal, or ``$TORCHFIELD_PROGRESS=1``).

    Returns
    -------
    Reconstruction, with ``x0`` of shape (..., N) and per-field diagnostics.

    Raises
    ------
    ValueError / TypeError on bad input; DivergenceError on NaN/inf or a singular problem.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.grid(4)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> x_true = tf.gaussian_field(net.positions)
    >>> res = tf.reconstruct(obs, obs.observe(x_true), lam=1e-6)
    >>> res.x0.shape, res.converged.item(), bool(res.relative_error(x_true) < 0.1)
    (torch.Size([16]), True, True)

    With the smooth prior of SPEC §8 (``Lam = sigma^2 h C^-1`` in place of ``lam I``):

    >>> C = tf.placement.prior_covariance(net, length=0.2, std=0.3)
    >>> res = tf.reconstruct(obs, obs.observe(x_true), prior_cov=C, sigma=0.01)
    >>> res.route, res.converged.item(), res.lam.isnan().item()
    ('direct/modal', True, True)
    """
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    if method not in SOLVERS:
        raise ValueError(f"unknown method {method!r}; choose from {sorted(SOLVERS)}")
    accepted = set(inspect.signature(SOLVERS[method]).parameters) - {"obs", "y3", "lam", "p3", "x3", "ne"}
    if method == "auto":
        accepted = set(inspect.signature(_cg).parameters) - {"obs", "y3", "lam", "p3", "x3", "ne"}
    unknown = set(options) - accepted
    if unknown:
        raise TypeError(f"method {method!r} takes no option(s) {sorted(unknown)}; it accepts "
                        f"{sorted(accepted) or 'none'}")
    options = {k: (_OPTION_CHECKS[k](v) if k in _OPTION_CHECKS and v is not None else v)
               for k, v in options.items()}
    max_error_bound = check_number(max_error_bound, "max_error_bound")
    if unobservable not in ("error", "prior"):
        raise ValueError(f"unobservable must be 'error' or 'prior', got {unobservable!r}")
    if refine is not None and not isinstance(refine, bool):
        raise TypeError(f"refine must be True, False or None, got {refine!r}")

    # Data in a wider dtype than the observer's, far outside its range: powers of two per field
    # before the cast, which would round a float64 1e-42 to a float32 subnormal of a few bits.
    pre = _wide_data_scale(obs, y, per_field=not any(
        getattr(v, "ndim", 0) >= 2 for v in (prior, x_init) if not isinstance(v, str)))
    if pre is not None:
        pre, y, prior, x_init, sigma = _prescaled(pre, y, prior, x_init, sigma, prior_cov is None)
    wide = _wide_series(obs, y)
    obs, y = received(obs, y)  # NaN samples were lost (SPEC §9): a masked observer
    reg = None
    if prior_cov is not None:  # lam I -> Lam = sigma^2 h C^-1 (SPEC §8)
        reg, lam = _prior_precision(obs, lam, sigma, prior_cov, method), 0.0
    elif lam is None:
        lam = 1e-6
    rule = lam if isinstance(lam, str) else None
    start = x_init if x_init is not None else torch.zeros(obs.n)
    x3, y3, _, p3, lead = obs._pair(start, y, 0.0 if rule else lam, prior)
    if rule is None:
        lam = check_lam(lam)
    if x_init is None:
        x3 = p3.clone()
    # float64 data for a float32 observer: the refinement and the certificate use them as given
    y3w = _wide_layout(obs, wide, start, y3)

    # The minimiser is linear in (y, prior): solve for data of unit size and scale back, so
    # that neither the solvers nor the certificate meet under- or overflow (1e-300 or 1e200).
    scale = _data_scale(y3, p3, x3)
    if scale is not None:
        y3, p3, x3 = y3 / scale[..., None, None], p3 / scale[..., None], x3 / scale[..., None]
        if y3w is not None:
            y3w = y3w / scale.to(y3w.device, torch.float64)[..., None, None]

    mask = unobservable_robots(obs)
    if mask.any() and unobservable == "error":
        raise ValueError(_unobservable_message(mask))
    if obs.sampling.per_field and mask.any():
        # a robot unread in one field may be read in another: the prior is right for some only
        raise ValueError(_unobservable_message(mask) + "; with per-field masks reconstruct the "
                         "fields whose sensors lost every sample separately")

    if mask.any() and rule is None and lam == 0 and reg is None and method in ("auto", "direct"):
        raise ValueError(
            "lam = 0 with unobservable robots: G + lam I is exactly singular there. Any lam > 0 "
            "returns exactly the prior on them (unobservable='prior'), or use method='cg', "
            "which works on the observed robots only")
    t0 = time.perf_counter()
    if rule is not None:
        if options:
            raise TypeError(f"lam={rule!r} solves through G's eigendecomposition: it takes no "
                            f"solver option(s) {sorted(options)}")
        label = prior if isinstance(prior, (str, type(None))) else "tensor"
        if scale is not None:  # the rule sees the scaled data (its choice is scale-invariant)
            y, prior = lead.out(y3, tail=2), lead.out(p3, tail=1)
            if sigma is not None:
                sig = torch.as_tensor(sigma, dtype=torch.float64)
                sigma = sig / lead.out(scale, tail=0).to(sig.device, torch.float64)
        if obs.sampling.per_field:  # one Gramian per field: each field alone, at its own lam
            res = _rule_per_field(obs, y3 if y3w is None else y3w, p3, rule, sigma, lead, method,
                                  t0, max_error_bound, unobservable)
        else:
            res = _reconstruct_with_rule(obs, y, y3, rule, sigma, p3, lead, mask, method, t0,
                                         max_error_bound, prior, y3w)
        res.info["prior"] = label
        res = _unscaled(_unscaled(res, scale, lead, max_error_bound), pre, None, max_error_bound)
        _warn_if_uncertified(res, max_error_bound)
        return res

    refine = (obs.dtype == torch.float32 and method in ("auto", "cg", "direct")) if refine is None else refine
    if refine and method in ("lbfgs", "adam"):
        raise ValueError("refine=True applies to the auto, cg and direct methods")
    operator = options.get("operator", "auto")
    form = "matrix" if method == "direct" else obs._operator_form(operator) if method == "cg" else "auto"
    ne = normal_equations(obs, lam, form, reg)
    if ne.form == "sweep":  # matrix-free: a forward and an adjoint sweep per iteration
        # refinement: every float64 step (2 sweeps) is preconditioned by up to REFINE_INNER_ITER
        # float32 CG iterations (2 sweeps each); REFINE_OUTER_ESTIMATE steps is a floor
        sweeps = (REFINE_OUTER_ESTIMATE * (2 + 2 * REFINE_INNER_ITER)
                  if refine and obs.dtype != torch.float64 else None)
        check_solve_work(obs.propagator, f"reconstruct(method={method!r}) by matrix-free sweeps"
                         + (" with float64 refinement" if sweeps else ""), options.get("max_iter"),
                         sweeps=sweeps)
    with torch.no_grad():
        if refine and obs.dtype != torch.float64:
            obs64 = obs.astype(torch.float64)
            # once: the float64 data sweep is memoised on them
            y64, p64 = y3.double() if y3w is None else y3w, p3.double()
            x64, iters, extra, ne64 = _refined(method, obs, obs64, y3, lam, p3, x3, ne, options, y64, p64)
            history = []
            x = x64.to(obs.dtype)
            obs_c, ne_c, y3c, p3c, x_c = obs64, ne64, y64, p64, x64
        else:
            x, iters, history, extra = SOLVERS[method](obs, y3, lam, p3, x3, ne, **options)
            obs_c, ne_c, y3c, p3c, x_c = obs, ne, y3, p3, x
            if y3w is not None:  # certified against the float64 data as given, in float64
                obs_c = obs.astype(torch.float64)
                ne_c = normal_equations(obs_c, lam, ne.form, reg)
                y3c, p3c, x_c = y3w, p3.double(), x.double()
        if mask.any() and reg is None:  # exactly the prior where nothing was observed
            m3 = mask.to(x.device)[:, None, :]
            x = torch.where(m3, p3, x)
            x_c = torch.where(m3, p3c, x_c)
        extra_rel = None
        if x_c.dtype != x.dtype:  # the returned field is the refined one rounded to float32
            extra_rel = ((x.double() - x_c).norm(dim=-1) / x_c.norm(dim=-1).clamp_min(1e-300))
        residual, bound, floor, gnorm = _certify(obs_c, ne_c, y3c, lam, p3c, x_c, extra_rel)
        if (bound > max_error_bound).any() and ne_c.has_matrix and "eigh" not in ne_c._cache \
                and obs_c.n <= SPECTRUM_FOR_BOUND_MAX_N:
            # lam alone bounds lambda_min(G + lam I) from below; G's own spectrum may do better
            # (lam = 0 with every mode observed). An eigendecomposition costs what the solve did.
            ne_c.eigh()
            residual, bound, floor, gnorm = _certify(obs_c, ne_c, y3c, lam, p3c, x_c, extra_rel)
        # J in residual form (one forward sweep: no cancellation near the minimum); the
        # gradient is -(b - A x), whose norm the certificate has just computed.
        J, _ = obs._objective(x, y3, lam, p3)
        if reg is not None:
            J = J + 0.5 * _dot(x - p3, reg.apply(x - p3))
    final = int(iters.max()) if iters.numel() else 0
    _check(x, f"{method} result", final)
    _check(J, f"{method} objective", final)
    tol = options.get("tol") or _default_tol(obs_c.dtype)
    converged = (residual <= torch.maximum(torch.full_like(residual, tol), 4 * floor)) & \
        (bound <= max_error_bound)
    seconds = time.perf_counter() - t0
    hist = torch.stack([*history, J]) if history else J[None]
    route = extra.pop("route", None) or (
        f"{'direct' if method == 'auto' and ne.has_matrix else 'cg' if method == 'auto' else method}"
        f"/{ne.form if method != 'direct' else extra.get('form', ne.form)}")
    res = Reconstruction(
        x0=lead.out(x, tail=1),
        method=method,
        objective=lead.out(J, tail=0),
        grad_norm=lead.out(gnorm.to(x.device, x.dtype), tail=0),
        residual=lead.out(residual.to(x.device), tail=0),
        error_bound=lead.out(bound.to(x.device), tail=0),
        iterations=lead.out(iters, tail=0),
        converged=lead.out(converged.to(x.device), tail=0),
        history=hist.reshape(hist.shape[0], *lead.shape),
        seconds=seconds,
        lam=torch.full(lead.shape, math.nan if reg is not None else lam, dtype=torch.float64, device=x.device),
        unobservable=(mask if obs.batched else mask[0]).to(x.device) if mask.any() else None,
        info={"route": route, "propagator": obs.propagator_name, "options": options,
              "form": ne.form, "operator": _label(extra.pop("operator", ne.form)),
              **extra, "prior": prior if isinstance(prior, (str, type(None))) else "tensor",
              "prior_cov": reg is not None},
    )
    res = _unscaled(_unscaled(res, scale, lead, max_error_bound), pre, None, max_error_bound)
    _warn_if_uncertified(res, max_error_bound)
    return res


def _prior_precision(obs: Observer, lam, sigma, prior_cov, method="auto") -> PriorPrecision:
    """``Lam = sigma^2 h C^-1`` for ``prior_cov=C`` (SPEC §8), after refusing what it cannot serve."""
    if lam is not None:
        raise ValueError("lam and prior_cov exclude each other: with a prior covariance C the "
                         "weight is the matrix Lam = sigma^2 h C^-1 (give sigma, not lam)")
    if method not in ("auto", "direct", "cg"):
        raise ValueError(f"method {method!r} does not support prior_cov; use 'auto', 'direct' or 'cg'")
    if sigma is None:
        raise ValueError("prior_cov needs sigma, the noise standard deviation per sample (field "
                         "units): the weight is Lam = sigma^2 h C^-1")
    sigma = check_number(sigma, "sigma (one noise standard deviation for every field, with prior_cov)")
    return PriorPrecision(prior_cov, sigma ** 2 / obs.rate, obs.n)


def _data_scale(y3, p3, x3):
    """None where the data are of moderate size; else a power of two per field (G, B), in the
    data's dtype, that brings ``max(|y|, |prior|, |x_init|)`` to [0.5, 1). Powers of two
    scale exactly, so a scaled solve is the unscaled one, without its under- and overflow."""
    a = torch.maximum(y3.abs().amax((-2, -1)), torch.maximum(p3.abs().amax(-1), x3.abs().amax(-1)))
    lim = 2.0 ** (16 if y3.dtype != torch.float64 else 60)
    if bool(((a == 0) | ((a >= 1 / lim) & (a <= lim))).all()):
        return None
    e = torch.frexp(a.double()).exponent.to(torch.float64)  # a = m 2^e, m in [0.5, 1) (0: e = 0)
    top = 1023 if y3.dtype == torch.float64 else 127  # the largest finite power of two
    e = e.clamp(-top + 1, top)
    return torch.pow(2.0, e).to(y3.dtype)


def _wide_series(obs: Observer, y):
    """``y`` as a float64 tensor where it comes in float64 for an observer of narrower dtype
    (the cast would round it), else None."""
    t = y if isinstance(y, torch.Tensor) else None
    if t is None and getattr(getattr(y, "dtype", None), "kind", None) == "f":  # a numpy array
        t = torch.as_tensor(y)
    if t is None or t.dtype != torch.float64 or obs.dtype == torch.float64:
        return None
    return t.to(obs.device)


def _wide_layout(obs: Observer, wide, start, y3):
    """The float64 series ``wide`` in the (G, B, M+1, k) layout of ``y3`` (lost samples 0, as
    :func:`~torchfield.layout.received` makes them), or None where the cast lost nothing."""
    if wide is None:
        return None
    wide = torch.where(torch.isnan(wide), torch.zeros((), dtype=wide.dtype, device=wide.device), wide)
    obs64 = obs.astype(torch.float64)
    _, y3w, _, _, _ = obs64._pair(torch.as_tensor(start).double(), wide, 0.0, None)
    return None if torch.equal(y3w, y3.double()) else y3w


def _wide_data_scale(obs: Observer, y, per_field: bool = True):
    """None, or per field of ``y`` (its batch shape, float64) the power of two that brings
    ``max |y|`` to [0.5, 1) where ``y`` comes in a dtype of wider range than the observer's and
    that maximum lies beyond ``2^(+-100)`` (1 for the other fields): the cast to the observer's
    dtype would otherwise round it (to subnormals, or to inf). ``per_field=False`` (a prior or
    ``x_init`` with batch dimensions of its own, laid out later): one power of two, that of the
    largest field."""
    t = y if isinstance(y, torch.Tensor) else None
    if t is None and getattr(getattr(y, "dtype", None), "kind", None) == "f":  # a numpy array
        t = torch.as_tensor(y)
    if t is None or not t.is_floating_point() or t.dim() < 2 or \
            torch.finfo(t.dtype).max <= torch.finfo(obs.dtype).max:
        return None
    a = torch.nan_to_num(t.detach().abs().double(), nan=0.0, posinf=0.0).amax((-2, -1))
    a = a if per_field else a.max()
    far = (a > 0) & ((a < 2.0 ** -100) | (a > 2.0 ** 100))
    if not bool(far.any()):
        return None
    e = torch.frexp(a).exponent.to(torch.float64)
    return torch.where(far, torch.pow(2.0, e), torch.ones_like(a)).cpu()


def _prescaled(pre, y, prior, x_init, sigma, scale_sigma: bool):
    """``y``, a prior field, ``x_init`` and (for the lam rules) ``sigma`` divided by the per-field
    powers of two ``pre`` (exact in float64; a string prior is linear in y and needs none).
    Returns ``(pre, y, prior, x_init, sigma)``."""
    t = torch.as_tensor(y)
    y = t / pre.to(t.device, t.dtype)[..., None, None]

    def fields(v):
        if v is None or isinstance(v, str):
            return v
        v = torch.as_tensor(v)
        v = v.double() if v.dtype != torch.float64 and not v.is_complex() else v  # pre: no float32
        return v / pre.to(v.device, v.dtype)[..., None]

    sig = sigma
    if sigma is not None and scale_sigma:
        sig = torch.as_tensor(sigma, dtype=torch.float64) / pre
    return pre, y, fields(prior), fields(x_init), sig


def _unscaled(res: Reconstruction, scale, lead, max_error_bound: float = math.inf) -> Reconstruction:
    """A reconstruction of scaled data (:func:`_data_scale`, ``scale`` (G, B); with ``lead``
    None :func:`_wide_data_scale`, of the batch shape) in the data's own units; relative
    quantities (residual, error_bound, converged) are scale-free, except where ``x0 * scale``
    leaves the normal range of the dtype: :func:`_rounding_out_of_range` is then added to
    ``error_bound`` and ``converged`` is re-tested against ``max_error_bound``."""
    if scale is None:
        return res
    s = (lead.out(scale, tail=0) if lead is not None else
         torch.broadcast_to(scale.to(torch.float64), res.x0.shape[:-1])).to(res.x0.device)
    x_scaled = res.x0
    res.x0 = res.x0 * s[..., None].to(res.x0.dtype)
    rel = _rounding_out_of_range(x_scaled, res.x0)
    if bool((rel > 0).any()):
        res.error_bound = torch.where(rel > 0, res.error_bound + rel.to(res.error_bound.dtype) *
                                      (1 + res.error_bound), res.error_bound)
        res.converged = res.converged & (res.error_bound <= max_error_bound)
        res.info["output_rounding"] = rel
    sq = lambda t: (t.double() * s.double() * s.double()).to(t.dtype)  # s^2 may overflow float32
    res.objective = sq(res.objective)
    res.grad_norm = res.grad_norm * s.to(res.grad_norm.dtype)
    res.history = sq(res.history)
    if res.info.get("sigma") is not None:
        res.info["sigma"] = res.info["sigma"] * s.to(res.info["sigma"].dtype)
    res.info["data_scale"] = s if res.info.get("data_scale") is None else \
        res.info["data_scale"].double() * s.double()
    return res


def _rounding_out_of_range(x_scaled, x):
    """A bound on ``||x - x_scaled s|| / ||x_scaled s||`` per field for ``x = fl(x_scaled s)``,
    ``s`` a power of two: exact in the normal range, off by at most half the least subnormal
    per entry below it (a float32 field under 1.2e-38 keeps only the bits above 1.4e-45: the
    minimiser of such data has no closer float32 representation), ``inf`` where it overflowed
    or underflowed to zero while ``x_scaled`` was not."""
    fi = torch.finfo(x.dtype)
    below = ((x.abs() < fi.tiny) & (x_scaled != 0)).sum(-1).double()  # an exact zero stays exact
    # in units of m = max |x| (half the least subnormal, 2^-1075, is no float64 number)
    m = x.double().abs().amax(-1)
    unit = (fi.eps / 2) * (fi.tiny / m.clamp_min(torch.finfo(torch.float64).tiny))
    err = below.sqrt() * unit
    xn = (x.double() / m.clamp_min(torch.finfo(torch.float64).tiny)[..., None]).norm(dim=-1)
    rel = torch.where((m > 0) & (xn > err), err / (xn - err).clamp_min(torch.finfo(torch.float64).tiny),
                      torch.full_like(xn, math.inf))
    rel = torch.where(below == 0, torch.zeros_like(rel), rel)
    return torch.where(torch.isfinite(x).all(-1), rel, torch.full_like(rel, math.inf))


def _label(form: str) -> str:
    """The user's word for how products with G were formed: ``sweep`` or ``gramian``."""
    return "sweep" if form == "sweep" else "gramian"


def _warn_if_uncertified(res: Reconstruction, max_error_bound: float):
    bad = ~res.converged
    if bad.any():
        worst = float(res.error_bound[bad].max())
        warnings.warn(
            f"{int(bad.sum())}/{bad.numel()} field(s) not certified: error bound on the distance "
            f"to the exact minimiser up to {worst:.2g} (threshold {max_error_bound:g}, relative "
            f"residual up to {float(res.residual[bad].max()):.2g}). {_advice(res, bad, max_error_bound)}",
            AccuracyWarning, stacklevel=3)


def _advice(res: Reconstruction, bad, max_error_bound: float) -> str:
    """What would certify the fields ``bad``: only remedies that apply to this run (float64
    is no advice to a float64 run, nor more iterations to a direct solve)."""
    float32 = res.x0.dtype != torch.float64
    rounding = res.info.get("output_rounding")
    if not bool(torch.isfinite(res.x0[bad]).all()):
        return (f"The field exceeds the range of {str(res.x0.dtype)[6:]}: "
                f"{'use float64, or ' if float32 else ''}give the data in smaller units")
    if rounding is not None and float(rounding.to(bad.device)[bad].max()) > max_error_bound / 2:
        # the solve was fine; the answer has no closer representation in this dtype
        return (f"The field lies below the normal range of {str(res.x0.dtype)[6:]} (its entries "
                "are subnormal, with few significant bits): "
                f"{'use float64, or ' if float32 else ''}give the data in larger units")
    if res.lam_rule is not None:  # solved in float64 by a factorisation, whatever the dtype
        return (f"The {res.lam_rule} rule chose lam down to {float(res.lam[bad].min()):.3g}, where "
                "G + lam I is too ill-conditioned to certify the answer: the rule may be unreliable "
                "for these data; try another rule, or give lam" +
                (" (or use float64: the answer was rounded to float32)" if float32 else ""))
    remedies = ["raise lam"]
    if float32:
        remedies.append("use float64")
    if res.method in ("cg", "lbfgs", "adam") or bool((res.iterations[bad] > 0).any()):
        remedies.append("give the solver more iterations")
    text = ", ".join(remedies[:-1]) + (" or " if len(remedies) > 1 else "") + remedies[-1]
    return text[0].upper() + text[1:]


def _rule_per_field(obs, y3, p3, rule, sigma, lead, method, t0, max_error_bound, unobservable):
    """``lam=rule`` on an observer with per-field masks (one Gramian per field): every field is
    reconstructed alone on its own observer (:func:`~torchfield.noise.field_observer`), at the
    lam the rule chooses for it, exactly as ``reconstruct(field_observer(obs, g, b), y[g, b],
    lam=rule)`` would; the results are gathered into one :class:`Reconstruction`."""

    _, _, sig, _ = field_by_field(obs, lead.out(y3, tail=2), lead.out(p3, tail=1), sigma)
    G, B = y3.shape[:2]
    # the batch says once below which fields are not certified
    subs = each_field(obs, G, B, lambda o, g, b: reconstruct(
        o, y3[g, b], lam=rule, method=method, prior=p3[g, b],
        sigma=None if sig is None else float(sig[g, b]), max_error_bound=max_error_bound,
        unobservable=unobservable),
        keep=lambda w: not (issubclass(w.category, AccuracyWarning)
                            and "not certified" in str(w.message)))

    def each(get, dtype=None):
        t = torch.stack([torch.as_tensor(get(r)).reshape(()) for r in subs]).reshape(G, B)
        return lead.out(t if dtype is None else t.to(dtype), tail=0)

    x = torch.stack([r.x0.reshape(-1) for r in subs]).reshape(G, B, -1)
    J = each(lambda r: r.objective)
    routes = sorted({r.route for r in subs})
    sigmas = None if subs[0].info.get("sigma") is None else each(lambda r: r.info["sigma"], torch.float64)
    return Reconstruction(
        x0=lead.out(x, tail=1), method=method, objective=J, grad_norm=each(lambda r: r.grad_norm),
        residual=each(lambda r: r.residual), error_bound=each(lambda r: r.error_bound),
        iterations=each(lambda r: r.iterations), converged=each(lambda r: r.converged),
        history=J[None], seconds=time.perf_counter() - t0, lam=each(lambda r: r.lam, torch.float64),
        lam_rule=rule, unobservable=None,
        info={"route": routes[0] if len(routes) == 1 else "/".join(routes),
              "propagator": obs.propagator_name, "form": subs[0].info.get("form"), "rule": rule,
              "sigma": sigmas, "masks": "per-field", "per_field": [r.info for r in subs]})


def _reconstruct_with_rule(obs, y, y3, rule, sigma, p3, lead, mask, method, t0, max_error_bound,
                           prior, y3_wide=None):
    """Choose lam per field by ``rule`` (SPEC §7) and solve each field at its own lam (with
    ``y3_wide``, the float64 data as given, where ``y3`` holds them rounded to float32)."""

    if method not in ("auto", "direct"):
        raise ValueError(f"lam={rule!r} chooses lam from G's spectrum: use method 'auto' or 'direct'")
    choice = choose_lam(obs, y, rule=rule, sigma=sigma, prior=prior)
    out_dtype = obs.dtype
    if obs.dtype != torch.float64:  # one eigendecomposition serves every lam: in float64
        obs, y3, p3 = obs.astype(torch.float64), y3.double() if y3_wide is None else y3_wide, p3.double()
    lam_f = choice.lam.reshape(obs.G, -1).to(torch.float64).to(y3.device)  # (G, B)
    lowrank = choice.info.get("route") == "lowrank"
    iters = torch.zeros_like(lam_f, dtype=torch.long)
    with torch.no_grad():
        if lowrank:  # CG on G, preconditioned by the rank-r Gramian the rule used

            lr = lowrank_gram(obs)
            ne = lr.ne
            x, iters, residual, bound = _pcg_certified(
                obs, ne, y3, lam_f, p3, p3, lambda r: lr.apply_inverse(r, lam_f))
        else:
            ne = obs.normal_equations(0.0, "matrix")
            b0 = ne.rhs(y3)  # data part; + lam prior per field below
            rhs = b0 + lam_f[..., None].to(b0.dtype) * p3
            if choice.info.get("route") == "exact":  # the rule's eigendecomposition, cached
                g, _ = ne.eigh()
                x = ne.unproject(ne.project(rhs) / (g[:, None, :] + lam_f[..., None].to(g.dtype)))
            else:  # band, kernel-SVD: no eigendecomposition; a Cholesky per distinct lam
                x = torch.zeros_like(rhs)
                for lam in torch.unique(lam_f).tolist():
                    x = torch.where((lam_f == lam)[..., None], ne.shift(lam).solve(rhs), x)
        if mask.any():
            x = torch.where(mask.to(x.device)[:, None, :], p3, x)
        residual, bound, _, _ = _certify(obs, ne, y3, lam_f, p3, x)
        J, gr = obs._gradient(x, y3, 0.0, p3)
        J = J + 0.5 * lam_f.to(J.dtype) * ((x - p3) ** 2).sum(-1)
        if out_dtype != x.dtype:  # the float64 solution rounded to the observer's dtype
            xr = x.to(out_dtype)
            bound = bound + (xr.double() - x).norm(dim=-1) / x.norm(dim=-1).clamp_min(1e-300)
            x, J, gr = xr, J.to(out_dtype), gr.to(out_dtype)
    converged = bound <= max_error_bound
    res = Reconstruction(
        x0=lead.out(x, tail=1), method=method, objective=lead.out(J, tail=0),
        grad_norm=lead.out((gr + lam_f[..., None].to(gr.dtype) * (x - p3)).norm(dim=-1), tail=0),
        residual=lead.out(residual, tail=0), error_bound=lead.out(bound, tail=0),
        iterations=lead.out(iters, tail=0),
        converged=lead.out(converged, tail=0), history=lead.out(J, tail=0)[None],
        seconds=time.perf_counter() - t0, lam=lead.out(lam_f, tail=0), lam_rule=rule,
        unobservable=(mask if obs.batched else mask[0]).to(x.device) if mask.any() else None,
        info={"route": f"cg+lowrank/{ne.form}" if lowrank else f"direct/{ne.form}",
              "propagator": obs.propagator_name, "form": ne.form,
              "rule": rule, "sigma": None if choice.sigma is None else choice.sigma,
              "prior": prior if isinstance(prior, (str, type(None))) else "tensor"})
    return res  # reconstruct warns once the result is back in the data's units
