"""Structural uncertainty: derivatives with respect to the link weights, calibration, the
observability radius, model mismatch and the continuum limit (docs/structure.md; SPEC §3 for J,
§10 for the definitions).

Everything here treats the edge weights ``w`` (E,) of a network as variables of the model
``y_m = C exp(-L(w) t_m) x0``, ``L(w) = sum_e w_e b_e b_e^T`` with ``b_e = e_i - e_j`` for
edge ``e = (i, j)`` of ``net.edges`` (in that order). Weights are rates (1/s); fields are in
field units.

- :func:`weight_gradient` (``Observer.weight_gradient``): ``dJ/dw`` by a hand-written adjoint
  in the Laplacian's eigenbasis (the Daleckii-Krein formula).
- :func:`calibrate`: the weights (and, optionally, the fields) that fit the data best, by
  Gauss-Newton (Levenberg-Marquardt) with the hand-written Jacobian.
- :func:`observability_radius`: the smallest edge-weight change that makes the network
  unobservable, with a certified lower bound.
- :func:`model_mismatch`: reconstruction error with the nominal weights when the data come
  from perturbed ones, beside the first-order prediction (:func:`series_derivative`).
- :func:`heat_strip_trace`, :func:`lattice_strip_trace`: the continuum limit of the Gramian trace
  (the heat equation read on a boundary strip).

The derivative of the matrix exponential
-----------------------------------------
For ``L = V diag(lambda) V^T`` and a symmetric direction ``H``,
``D exp(-L t)[H] = V (F(t) o (V^T H V)) V^T`` with the divided differences
``F_ij(t) = (exp(-lambda_i t) - exp(-lambda_j t)) / (lambda_i - lambda_j)`` and, for
``lambda_i = lambda_j``, the limit ``-t exp(-lambda_i t)``. With ``H = b_e b_e^T``,
``beta_e = V^T b_e``, ``s = V^T x0`` and the modal weighted residuals ``a_m = V^T C^T w_m r_m``,

    dJ/dw_e = beta_e^T Gamma beta_e,     Gamma_ij = s_j sum_m a_mi F_ij(t_m),

and for well separated eigenvalues ``sum_m a_mi F_ij(t_m) = (P_ii - P_ij) / (lambda_i -
lambda_j)`` with ``P = sum_m a_m exp(-lambda t_m)^T = (C V)^T sum_m w_m r_m exp(-lambda t_m)^T``:
the time is contracted on the k sensors first, one (k x M) @ (M x N) product per field.
Pairs closer than :data:`CLOSE_GAP` (relative to ``max(lambda_max, 1)``) are summed directly
with the stable form ``F_ij(t) = -t exp(-(lambda_i + lambda_j) t / 2) sinh(d t / 2) / (d t / 2)``,
``d = lambda_i - lambda_j``, so repeated eigenvalues (grids have many) cost nothing in accuracy.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .networks import Network, from_edges
from .propagators import EighPropagator, _ModalPropagator, trapezoid_weights

__all__ = [
    "CLOSE_GAP",
    "Calibration",
    "Mismatch",
    "ObservabilityRadius",
    "calibrate",
    "exp_derivative_kernel",
    "heat_strip_trace",
    "laplacian_from_weights",
    "lattice_strip_trace",
    "model_mismatch",
    "observability_radius",
    "series_derivative",
    "weight_gradient",
    "with_weights",
]

_F64 = torch.float64

#: Eigenvalue pairs with ``|lambda_i - lambda_j| <= CLOSE_GAP * max(lambda_max, 1)`` are summed
#: sample by sample with the stable divided difference; the others by the one-GEMM route,
#: whose cancellation error is ~eps / CLOSE_GAP relative (~2e-13 in float64).
CLOSE_GAP = 1e-3


# ----------------------------------------------------------------------------- helpers
def laplacian_from_weights(n: int, edges: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Dense ``L(w) = sum_e w_e (e_i - e_j)(e_i - e_j)^T`` (N, N); differentiable in ``weights``
    (any sign: a weight < 0 gives a symmetric matrix that is no longer a Laplacian)."""
    i, j = edges[:, 0], edges[:, 1]
    w = weights
    L = torch.zeros(n, n, dtype=w.dtype, device=w.device)
    L = L.index_put((i, j), -w, accumulate=True).index_put((j, i), -w, accumulate=True)
    deg = torch.zeros(n, dtype=w.dtype, device=w.device).index_add(0, i, w).index_add(0, j, w)
    return L + torch.diag(deg)


def with_weights(net: Network, weights, name: str | None = None) -> Network:
    """``net`` with new edge weights (E,) on the same edges; edges of weight 0 are dropped
    (a cut link). Negative or non-finite weights are refused, naming the edge."""
    w = torch.as_tensor(np.asarray(weights, dtype=np.float64))
    if w.shape != (net.num_edges,):
        raise ValueError(f"weights must have one entry per edge of {net.name}: shape "
                         f"({net.num_edges},), got {tuple(w.shape)}")
    bad = ~torch.isfinite(w) | (w < 0)
    if bad.any():
        e = int(bad.nonzero()[0, 0])
        i, j = net.edges[e].tolist()
        raise ValueError(f"edge ({i}, {j}) would get weight {float(w[e]):g}: weights must be finite "
                         "and >= 0 (0 cuts the link)")
    keep = w > 0
    return from_edges(net.edges[keep], net.n, w[keep], net.positions, name or f"{net.name}*")


def exp_derivative_kernel(lam_i: torch.Tensor, lam_j: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """The divided difference ``F(t) = (exp(-lam_i t) - exp(-lam_j t)) / (lam_i - lam_j)``
    (limit ``-t exp(-lam t)`` on ties), in the stable form that never subtracts: broadcast
    over ``lam_i``, ``lam_j`` (..., P) and ``t`` (T, 1), giving (T, ..., P).

    ``exp(-(lam_i + lam_j) t / 2) sinh(z) / z`` with ``z = (lam_i - lam_j) t / 2`` is evaluated
    as ``exp(-min(lam_i, lam_j) t) (1 - exp(-2|z|)) / (2|z|)``: the same value, without the
    ``0 x inf`` that ``sinh`` would give beyond ``|z| ~ 710`` (eigenvalues far apart)."""
    z = 0.5 * (lam_i - lam_j) * t
    a = z.abs()
    small = a < 1e-4
    a_safe = torch.where(small, torch.ones_like(a), a)
    far = torch.exp(-torch.minimum(lam_i, lam_j) * t) * (-torch.expm1(-2.0 * a_safe) / (2.0 * a_safe))
    near = torch.exp(-0.5 * (lam_i + lam_j) * t) * (1.0 + z * z / 6.0)
    return -t * torch.where(small, near, far)


def _modal_parts(obs):
    """``(P, lam (G, N), Vrows (G, N, N) with Vrows[g, i] = V[i, :])`` for an observer: its own
    propagator where it is modal (eigh, spectral), else a float64 eigh twin (the exact model;
    the observer's propagator approximates it to its stated ``tol``)."""
    from .propagators import EIGH_GENERAL_MAX_N

    P = obs.propagator
    if obs.n > EIGH_GENERAL_MAX_N:
        raise ValueError(f"the weight gradient works with the dense eigenbasis (N x N): N = {obs.n} "
                         f"exceeds {EIGH_GENERAL_MAX_N} robots")
    if not isinstance(P, _ModalPropagator) or P.dtype != _F64:
        cache = obs.__dict__.setdefault("_structure_eigh", {})
        key = tuple(id(n) for n in obs.networks)
        if key not in cache:
            cache.clear()
            cache[key] = EighPropagator(obs.networks, P.acc, P.h, _F64, obs.device)
        P = cache[key]
    if isinstance(P, EighPropagator):
        Vrows = P.V
    else:
        eye = torch.eye(obs.n, dtype=_F64, device=obs.device).expand(P.G, 1, obs.n, obs.n)
        Vrows = P.encode(eye.reshape(P.G, obs.n, obs.n))
    return P, P.lam, Vrows


def _close_pairs(lam: torch.Tensor, gap: float = CLOSE_GAP):
    """Index pairs (i, j) (both orders, and i = j) of eigenvalues closer than ``gap * scale``."""
    scale = max(float(lam.max()), 1.0)
    order = torch.argsort(lam)
    ls = lam[order]
    tol = gap * scale
    pairs = []
    n = len(ls)
    for a in range(n):  # sorted: the partners of a are a contiguous run
        b = a
        while b + 1 < n and float(ls[b + 1] - ls[a]) <= tol:
            b += 1
        if b > a:
            idx = order[a:b + 1]
            ii, jj = torch.meshgrid(idx, idx, indexing="ij")
            pairs.append(torch.stack([ii.reshape(-1), jj.reshape(-1)], 1))
    diag = torch.arange(n, device=lam.device)
    pairs.append(torch.stack([diag, diag], 1))
    pr = torch.unique(torch.cat(pairs), dim=0)
    return pr[:, 0], pr[:, 1]


def _divided_plan(lam: torch.Tensor, t: torch.Tensor):
    """What :func:`_divided_sums` needs of a spectrum and a sampling alone: the time factors
    ``[exp(-lambda_j t_m) | -t_m exp(-lambda_j t_m) | F_p(t_m) for the close pairs i != j]``
    (M+1, 2N + P), the reciprocal gaps with the close pairs masked, and the close pairs."""
    n = len(lam)
    E = torch.exp(-t[:, None] * lam[None, :])
    ii, jj = _close_pairs(lam)
    off = ii != jj
    io, jo = ii[off], jj[off]
    d = lam[:, None] - lam[None, :]
    d[ii, jj] = 1.0
    Fc = exp_derivative_kernel(lam[io], lam[jo], t[:, None])
    factors = torch.cat([E, -t[:, None] * E, Fc], 1)
    return factors, 1.0 / d, io, jo, n


def _divided_sums(rw: torch.Tensor, Vc: torch.Tensor, plan) -> torch.Tensor:
    """``H_ij = sum_m a_mi F_ij(t_m)`` (B, N, N) with ``a_m = V^T C^T rw_m`` for the weighted
    residuals rw (B, M+1, k) and ``C V`` = Vc (k, N) (module doc): the time is contracted first,
    one (k x M) @ (M x (2N + P)) product per field."""
    factors, inv_d, io, jo, n = plan
    Q = torch.matmul(rw.transpose(-1, -2), factors)  # (B, k, 2N + P)
    Pm = torch.matmul(Vc.T, Q[..., :n])  # (B, N, N): P_ij = sum_m a_mi e^{-lam_j t_m}
    H = (torch.diagonal(Pm, dim1=-2, dim2=-1)[..., :, None] - Pm).mul_(inv_d)
    diag = (Vc * Q[..., n:2 * n]).sum(-2)  # (B, N): sum_m a_mi (-t_m) e^{-lam_i t_m}
    ar = torch.arange(n, device=H.device)
    H[:, ar, ar] = diag
    if len(io):
        H[:, io, jo] = (Vc[:, io] * Q[..., 2 * n:]).sum(-2)
    return H


def _plan_for(obs, g: int, lam: torch.Tensor, t: torch.Tensor):
    """:func:`_divided_plan` of topology ``g``, kept on the observer (keyed by the network)."""
    cache = obs.__dict__.setdefault("_structure_plans", {})
    key = (id(obs.networks[g]), obs.M, obs.rate)
    if key not in cache:
        if len(cache) >= 8:
            cache.clear()
        cache[key] = _divided_plan(lam, t)
    return cache[key]


def _edge_quadratic(Gamma: torch.Tensor, Vrows: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """``beta_e^T Gamma beta_e`` for every edge: (B, N, N) modal -> (B, E), via the robot-basis
    matrix ``V Gamma V^T`` (entries ii + jj - ij - ji)."""
    Gp = Vrows @ Gamma @ Vrows.T
    i, j = edges[:, 0], edges[:, 1]
    return Gp[:, i, i] + Gp[:, j, j] - Gp[:, i, j] - Gp[:, j, i]


# ------------------------------------------------------------------------ weight gradient
def weight_gradient(obs, x0, y, lam: float = 0.0):
    """``dJ/dw_e`` for every edge of ``net.edges`` (in that order), J of SPEC §3.

    Parameters
    ----------
    obs : Observer
    x0 : fields (N,) or (B, N) (topology batch: (G, N) or (G, B, N)), field units.
    y : series (M+1, k) or (B, M+1, k) (topology batch: leading G), field units.
    lam : the Tikhonov weight of J; its term does not depend on the weights, so it only is
        validated (kept for the signature of :meth:`Observer.gradient`).

    Returns
    -------
    (E,) for one field, (B, E) for B fields (field units^2 x s^2: J is field^2 x s and a weight
    is 1/s). For a topology batch: (G, [B,] E) when every topology has the same number of
    edges, else a list of G tensors ([B,] E_g).

    Exact for the modal propagators (``eigh``, ``spectral``): the hand-written adjoint of the
    same model the observer evaluates. For ``expm``, ``rk4`` and ``chebyshev`` it is the
    gradient of the exact model (a float64 eigendecomposition), which those propagators
    approximate to their stated accuracy (``Propagator.product_error``): the derivative of their
    own discretisation differs from it by that order.
    """
    if obs.mask is not None or not obs.propagator.has_step:
        raise ValueError("weight_gradient differentiates one network's links over the full series; "
                         "lost samples, per-robot sample times and switching networks are not "
                         "supported")
    x3, y3, _lam, _p3, lead = obs._pair(x0, y, lam, None)
    P, lam_g, Vrows = _modal_parts(obs)
    x3, y3 = x3.to(_F64), y3.to(_F64)
    with torch.no_grad():
        s = torch.matmul(x3, Vrows)  # (G, B, N) modal field
        Vc = P.accessible_modes()  # (G, k, N)
        yhat = P.time_reads(s, obs.M)
        r = yhat - y3
        w = trapezoid_weights(obs.M, 1.0 / obs.rate, _F64, obs.device)
        rw = r * w[:, None]  # (G, B, M+1, k)
        t = torch.arange(obs.M + 1, dtype=_F64, device=obs.device) / obs.rate
        out = []
        for g, net in enumerate(obs.networks):
            H = _divided_sums(rw[g], Vc[g], _plan_for(obs, g, lam_g[g], t))
            Gamma = H * s[g][:, None, :]
            out.append(_edge_quadratic(Gamma, Vrows[g], net.edges.to(obs.device)).to(obs.dtype))
    if not obs.batched:
        return out[0].reshape(*lead.shape, -1)
    shapes = {o.shape[-1] for o in out}
    tail = lead.shape[1:]
    if len(shapes) == 1:
        return torch.stack(out).reshape(obs.G, *tail, -1)
    return [o.reshape(*tail, -1) for o in out]


# ------------------------------------------------------------------- the dense model
class _Model:
    """``y_m = C exp(-L(w) t_m) x0`` for one network's edges at weights ``w`` (float64), by the
    eigendecomposition of the dense L(w), and its Jacobians (SPEC §10, docs/structure.md)."""

    def __init__(self, n, edges, w, acc, M, h):
        self.n, self.edges, self.acc, self.M, self.h = n, edges, acc, M, h
        self.w = w
        self.lam, self.V = torch.linalg.eigh(laplacian_from_weights(n, edges, w))
        self.Vc = self.V[acc]  # (k, N)
        self.beta = self.V[edges[:, 0]] - self.V[edges[:, 1]]  # (E, N)
        self.t = torch.arange(M + 1, dtype=_F64) * h
        self.tw = trapezoid_weights(M, h, _F64)
        self.decay = torch.exp(-self.t[:, None] * self.lam[None, :])  # (M+1, N)

    def reads(self, x):
        """(B, N) -> (B, M+1, k)."""
        s = x @ self.V
        return torch.einsum("bn,mn,kn->bmk", s, self.decay, self.Vc)

    def field_jacobian(self):
        """``d y_m / d x0`` (M+1, k, N), the same for every field."""
        return torch.einsum("kn,mn,jn->mkj", self.Vc, self.decay, self.V)

    def weight_jacobian(self, x, chunk_elements: int = 1 << 22):
        """``d y_m / d w_e`` (B, M+1, k, E): ``C V (beta_e o (F_m (beta_e o s)))``."""
        s = x @ self.V  # (B, N)
        B, N, E = s.shape[0], self.n, len(self.edges)
        U = self.beta[None] * s[:, None, :]  # (B, E, N)
        out = torch.empty(B, self.M + 1, len(self.acc), E, dtype=_F64)
        c = max(1, chunk_elements // max(1, B * E * N + N * N))
        li, lj = self.lam[None, :, None], self.lam[None, None, :]
        for m0 in range(0, self.M + 1, c):
            m1 = min(self.M + 1, m0 + c)
            F = exp_derivative_kernel(li, lj, self.t[m0:m1, None, None])  # (c, N, N)
            Z = torch.einsum("mij,bej->bmei", F, U) * self.beta[None, None]  # (B, c, E, N)
            out[:, m0:m1] = torch.einsum("bmei,ki->bmke", Z, self.Vc)
        return out


def _check_edge_weights(w, E: int, what: str, nonnegative: bool, edges) -> torch.Tensor:
    w = torch.as_tensor(np.asarray(w, dtype=np.float64))
    if w.shape != (E,):
        raise ValueError(f"{what} must have one entry per edge, shape ({E},), got {tuple(w.shape)}")
    bad = ~torch.isfinite(w)
    if nonnegative:
        bad |= w < 0
    if bad.any():
        e = int(bad.nonzero()[0, 0])
        i, j = edges[e].tolist()
        need = "finite and >= 0 (nonnegative=True)" if nonnegative else "finite"
        raise ValueError(f"{what}: edge ({i}, {j}) has weight {float(w[e]):g}; weights must be {need}")
    return w


# ------------------------------------------------------------------------ calibration
@dataclass
class Calibration:
    """The result of :func:`calibrate`.

    Attributes
    ----------
    weights : (E,) the fitted edge weights (1/s), in the order of ``net.edges``.
    x0 : (B, N) the fields: the given ones, or the jointly estimated ones (field units).
    std : (E,) standard deviations of the weights from the Gauss-Newton Hessian,
        ``sqrt(diag(sigma^2 h (J_r^T J_r)^-1))`` (``sigma`` given, or estimated from the residual).
    x0_std : (B, N) the same for the estimated fields (None when they were given).
    converged : True only when the Gauss-Newton Hessian is nonsingular and the full Gauss-Newton
        step from the returned point is below ``xtol`` relative to the weights (and the fields):
        the first-order conditions hold to that accuracy at the returned point.
    objective : final J (summed over fields); history: J after each iteration.
    step : the norm of that last Gauss-Newton step relative to ``||w||`` (and ``||x0||``).
    """

    weights: torch.Tensor
    x0: torch.Tensor
    std: torch.Tensor
    x0_std: torch.Tensor | None
    converged: bool
    objective: float
    iterations: int
    step: float
    history: list
    seconds: float
    sigma: float
    info: dict = field(default_factory=dict)

    def __repr__(self):
        return (f"Calibration(E={len(self.weights)}, converged={self.converged}, "
                f"iterations={self.iterations}, J={self.objective:.3g}, step={self.step:.2g})")


def calibrate(net: Network, accessible, y, x0=None, T: float = 50.0, rate: float = 10.0,
              lam: float = 0.0, prior=None, weights0=None, sigma: float | None = None,
              max_iter: int = 100, xtol: float = 1e-7, nonnegative: bool = True) -> Calibration:
    """Fit the edge weights (and optionally the fields) to measured series (docs/structure.md).

    Minimises ``J(w, x0) = sum_b [1/2 sum_m w_m ||C exp(-L(w) t_m) x0_b - y_bm||^2
    + lam/2 ||x0_b - prior||^2]`` (SPEC §3 summed over fields; the lam term only when the
    fields are estimated) by Levenberg-Marquardt on the hand-written Jacobians
    (``dy/dw`` by the Daleckii-Krein kernel, ``dy/dx0 = C exp(-L t_m)``).

    Parameters
    ----------
    net : the network whose edges are calibrated; its weights are the start unless ``weights0``.
    accessible : the read robots (k,).
    y : (M+1, k) or (B, M+1, k), field units; ``M = round(T * rate)``.
    x0 : the true fields (N,) or (B, N), or None to estimate them jointly.
    T, rate : horizon (s) and sampling rate (Hz), as for :class:`~torchfield.Observer`.
    lam, prior : Tikhonov weight and prior of the estimated fields (SPEC §3).
    sigma : the noise level for ``std`` (field units); None estimates it from the residual.
    max_iter : iteration limit (an integer >= 1).
    xtol : (> 0) ``converged`` means that the full Gauss-Newton step from the returned point is at most
        ``xtol`` relative to ``||(w, x0)||``; the iterations go on to ``xtol / 1000`` or until no
        step lowers J (its rounding floor).
    nonnegative : keep the weights >= 0 (a step that would cross 0 is clipped there).

    Dense: O(N^3) per iteration plus the Jacobian's O(B M E N^2); for N up to a few hundred.
    """
    from .observer import as_accessible, check_number

    t0 = time.perf_counter()
    T = check_number(T, "observation horizon T", unit="s")
    rate = check_number(rate, "sampling rate", unit="Hz")
    lam = check_number(lam, "lam", strict=False)
    xtol = check_number(xtol, "xtol")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    M = round(T * rate)
    h = 1.0 / rate
    n, edges = net.n, net.edges
    E = len(edges)
    acc = as_accessible(accessible, n)
    if acc.dim() != 1:
        raise ValueError("calibrate takes one accessible set (k,)")
    k = len(acc)
    y = torch.as_tensor(np.asarray(y, dtype=np.float64))
    if y.dim() == 2:
        y = y[None]
    if y.dim() != 3 or y.shape[1:] != (M + 1, k):
        raise ValueError(f"y must be (M+1, k) = ({M + 1}, {k}) or (B, M+1, k) for T={T:g} s at "
                         f"{rate:g} Hz, got shape {tuple(y.shape)}")
    if not torch.isfinite(y).all():
        raise ValueError("y contains NaN or inf values")
    B = y.shape[0]
    joint = x0 is None
    if not joint:
        x = torch.as_tensor(np.asarray(x0, dtype=np.float64))
        if x.dim() == 1 and x.shape[0] == n:
            x = x[None].expand(B, n)
        if x.shape != (B, n):
            raise ValueError(f"x0 must be (N,) or (B, N) = ({B}, {n}) to match y, got shape "
                             f"{tuple(torch.as_tensor(np.asarray(x0)).shape)}")
        x = x.clone()
    pr = torch.zeros(B, n, dtype=_F64)
    if prior is not None:
        p_ = torch.as_tensor(np.asarray(prior, dtype=np.float64))
        if p_.shape not in ((n,), (B, n)):
            raise ValueError(f"prior must be (N,) or (B, N) = ({B}, {n}), got shape {tuple(p_.shape)}")
        pr = p_.expand(B, n).clone()
    w = _check_edge_weights(net.weights if weights0 is None else weights0, E, "weights0",
                            nonnegative, edges).clone()
    sw = trapezoid_weights(M, h, _F64).sqrt()[None, :, None]  # residual weights sqrt(w_m)

    def model(wv):
        return _Model(n, edges, wv, acc, M, h)

    def fields_for(mod):  # the exact minimiser of J in x0 for fixed weights (start of a joint fit)
        G = torch.einsum("mkj,m,mki->ji", mod.field_jacobian(), sw[0, :, 0] ** 2, mod.field_jacobian())
        b = torch.einsum("mkj,m,bmk->bj", mod.field_jacobian(), sw[0, :, 0] ** 2, y) + lam * pr
        lam0 = max(lam, 1e-8 * float(torch.diagonal(G).mean()))  # a regularised start
        return torch.linalg.solve(G + lam0 * torch.eye(n, dtype=_F64), b.T).T

    def cost(mod, xv):
        r = (mod.reads(xv) - y) * sw
        J = 0.5 * float((r * r).sum())
        if joint and lam:
            J += 0.5 * lam * float(((xv - pr) ** 2).sum())
        return J, r

    def normal(mod, xv, r):
        """J_r^T J_r and J_r^T r in the unknowns (w, x0_1, ..., x0_B)."""
        Jw = mod.weight_jacobian(xv) * sw[..., None]  # (B, M+1, k, E)
        Jw2 = Jw.reshape(B, -1, E)
        rf = r.reshape(B, -1)
        A_ww = torch.einsum("bre,brf->ef", Jw2, Jw2)
        g_w = torch.einsum("bre,br->e", Jw2, rf)
        if not joint:
            return A_ww, g_w
        Jx = (mod.field_jacobian() * sw[0, :, :, None]).reshape(-1, n)  # (R, N)
        Gx = Jx.T @ Jx + lam * torch.eye(n, dtype=_F64)
        A = torch.zeros(E + B * n, E + B * n, dtype=_F64)
        A[:E, :E] = A_ww
        g = torch.empty(E + B * n, dtype=_F64)
        g[:E] = g_w
        for b in range(B):
            sl = slice(E + b * n, E + (b + 1) * n)
            C = Jw2[b].T @ Jx  # (E, N)
            A[:E, sl], A[sl, :E], A[sl, sl] = C, C.T, Gx
            g[sl] = Jx.T @ rf[b] + lam * (xv[b] - pr[b])
        return A, g

    mod = model(w)
    if joint:
        x = fields_for(mod)
    J, r = cost(mod, x)
    history = [J]
    mu = None
    it = 0
    step = math.inf
    singular = False
    scale_w = float(w.norm()) or 1.0
    for it in range(1, max_iter + 1):
        A, g = normal(mod, x, r)
        dA = torch.diagonal(A).clamp_min(1e-300)
        if mu is None:
            mu = 1e-3 * float(dA.max())
        accepted = False
        for _ in range(30):
            try:
                d = -torch.linalg.solve(A + mu * torch.diag(dA), g)
            except RuntimeError:
                mu *= 10
                continue
            w_new = w + d[:E]
            if nonnegative:
                w_new = w_new.clamp_min(0.0)
            x_new = x + d[E:].reshape(B, n) if joint else x
            if not bool(torch.isfinite(w_new).all()):
                mu *= 10
                continue
            try:
                mod_new = model(w_new)
            except torch.linalg.LinAlgError:  # a step to weights whose L eigh cannot take:
                mu *= 10  # too long, as a step that raises J
                continue
            J_new, r_new = cost(mod_new, x_new)
            if J_new <= J:
                accepted = True
                break
            mu *= 10
        if not accepted:
            break
        rel = float((w_new - w).norm()) / (float(w.norm()) + xtol * scale_w)
        w, x, mod, J, r = w_new, x_new, mod_new, J_new, r_new
        history.append(J)
        mu = max(mu / 10, 1e-15 * float(dA.max()))
        if rel < xtol * 1e-3:
            break
    # The certificate: the full (undamped) Gauss-Newton step from the returned point.
    A, g = normal(mod, x, r)
    evals = torch.linalg.eigvalsh(A)
    singular = bool(evals[0] <= evals[-1] * 1e-13)
    if singular:
        step = math.inf
        cov = torch.full_like(A, math.inf)
    else:
        Ainv = torch.linalg.inv(A)
        d = -(Ainv @ g)
        ref = float(torch.cat([w, x.reshape(-1)]).norm()) if joint else float(w.norm())
        step = float(d.norm()) / max(ref, 1e-300)
        cov = Ainv
    n_data = B * (M + 1) * k
    p = E + (B * n if joint else 0)
    if sigma is None:
        s2h = 2.0 * J / max(1, n_data - p)  # sigma^2 h, estimated: sum_m w_m r^2 ~ sigma^2 h n_d
        sigma_used = math.sqrt(s2h / h)
    else:
        sigma_used = check_number(sigma, "sigma", strict=False)
        s2h = sigma_used ** 2 * h
    var = torch.diagonal(cov).clamp_min(0) * s2h
    std = var.sqrt()
    converged = (not singular) and step <= xtol and math.isfinite(J)
    return Calibration(
        weights=w, x0=x, std=std[:E], x0_std=std[E:].reshape(B, n) if joint else None,
        converged=bool(converged), objective=J, iterations=it, step=step, history=history,
        seconds=time.perf_counter() - t0, sigma=sigma_used,
        info={"joint": joint, "singular": singular, "mu": mu, "hessian_min_eig": float(evals[0]),
              "hessian_max_eig": float(evals[-1])})


# ----------------------------------------------------------------- observability radius
@dataclass
class ObservabilityRadius:
    """The result of :func:`observability_radius` (weights in 1/s).

    Attributes
    ----------
    radius : the smallest ``||delta||_2`` found that makes ``(L(w + delta), C)`` unobservable,
        an upper bound on the true radius (exact for a network that is already unobservable and
        where ``kind == "cut"`` meets ``lower_bound``; the cut candidates are searched exactly).
    delta : (E,) that change, per edge of ``net.edges``.
    mode : (N,) unit vector, zero at the accessible robots, an eigenvector of ``L(w + delta)``
        (to ``residual``): the mode the sensors no longer see.
    mu : its eigenvalue (1/s).
    residual : ``||(I - mode mode^T) L(w + delta) mode||`` (1/s); 0 for cuts.
    lower_bound : a certified lower bound, ``d / c``: ``d = min_mu sigma_min([L - mu I; C])`` the
        unstructured distance to unobservability (certified on a Lipschitz grid) and
        ``c >= ||L(delta)||_2 / ||delta||_2`` (``c = min(2 sqrt(deg_max), lambda_max(B B^T))``).
    kind : ``"unobservable"`` (radius 0), ``"cut"`` (links set to 0 isolate robots that hold no
        sensor) or ``"mode"`` (a weight change that makes an oscillation-free mode invisible).
    """

    radius: float
    delta: torch.Tensor
    mode: torch.Tensor
    mu: float
    residual: float
    lower_bound: float
    kind: str
    info: dict = field(default_factory=dict)

    def __repr__(self):
        return (f"ObservabilityRadius(radius={self.radius:.4g}, lower_bound={self.lower_bound:.3g}, "
                f"kind={self.kind})")


#: The relaxation weights of :func:`observability_radius`'s continuation (mean weight 1).
RHO_STAGES = (1e2, 1e4, 1e6)


def _unstructured_distance(L: np.ndarray, acc: np.ndarray, rtol: float = 1e-3, max_evals: int = 4000):
    """Certified ``min_mu sigma_min([L - mu I; C])`` over real mu (complex mu cannot do better
    for a symmetric L): returns (lower, upper, mu_at_upper, vector). ``sigma(mu)`` is 1-Lipschitz,
    so on an interval [a, b] its minimum is at least ``(s(a) + s(b) - (b - a)) / 2``; intervals are
    split until that bound is within ``rtol`` of the best value seen."""
    import heapq

    n = L.shape[0]
    CtC = np.zeros((n, n))
    CtC[acc, acc] = 1.0
    evals = np.linalg.eigvalsh(L)

    def sig(mu):
        A = L - mu * np.eye(n)
        lo, V = np.linalg.eigh(A @ A + CtC)
        return math.sqrt(max(lo[0], 0.0)), V[:, 0]

    a, b = float(evals[0]) - 1e-9, float(evals[-1]) + 1e-9
    pts = np.linspace(a, b, max(3, 4 * n + 1))
    vals = {float(p): sig(p) for p in pts}
    best_mu = min(vals, key=lambda m: vals[m][0])
    heap: list[tuple[float, float, float]] = []
    for p, q in itertools.pairwise(pts):
        lb = 0.5 * (vals[p][0] + vals[q][0] - (q - p))
        heapq.heappush(heap, (lb, float(p), float(q)))
    evals_used = len(vals)
    while heap and evals_used < max_evals:
        lb, p, q = heap[0]
        best = vals[best_mu][0]
        if lb >= best * (1 - rtol) or best == 0.0:
            break
        heapq.heappop(heap)
        mid = 0.5 * (p + q)
        vals[mid] = sig(mid)
        evals_used += 1
        if vals[mid][0] < best:
            best_mu = mid
        for u, v in ((p, mid), (mid, q)):
            heapq.heappush(heap, (0.5 * (vals[u][0] + vals[v][0] - (v - u)), u, v))
    lower = max(0.0, heap[0][0]) if heap else vals[best_mu][0]
    # Outside [lambda_min, lambda_max], sigma(mu) >= dist(mu, spectrum): no smaller value there.
    return min(lower, vals[best_mu][0]), vals[best_mu][0], best_mu, vals[best_mu][1]


def _min_cut(n, edges, w, acc):
    """The cheapest set of links (in ``sum w_e^2``) whose removal leaves robots without a
    sensor in their component: an exact minimum cut per robot (networkx), best of all."""
    import networkx as nx

    G = nx.Graph()
    G.add_nodes_from(range(n))
    for e, (i, j) in enumerate(edges.tolist()):
        G.add_edge(i, j, capacity=float(w[e]) ** 2)
    sink = "sensors"
    for a in acc.tolist():
        G.add_edge(a, sink, capacity=math.inf)
    best = (math.inf, None)
    accs = set(acc.tolist())
    for u in range(n):
        if u in accs:
            continue
        value, (S, _T) = nx.minimum_cut(G, u, sink)
        if value < best[0]:
            best = (value, S)
    value, S = best
    S = set(S) - {sink}
    cut = torch.tensor([(i in S) != (j in S) for i, j in edges.tolist()])
    return math.sqrt(value), cut, S


def _incidence_times(x, edges, n):
    """``M_x = B diag(B^T x)`` (N, E): ``L(v) x = M_x v`` for any weights v."""
    Bx = x[edges[:, 0]] - x[edges[:, 1]]
    Mx = torch.zeros(n, len(edges), dtype=x.dtype)
    ar = torch.arange(len(edges))
    Mx[edges[:, 0], ar] = Bx
    Mx[edges[:, 1], ar] = -Bx
    return Mx


def _relaxed_value(z, w, n, edges, free, rho, nonnegative):
    """``f_rho(x) = min_v ||v - w||^2 + rho ||(I - x x^T) L(v) x||^2`` at ``x = pad(z)/|z|``, and
    its gradient in z (envelope theorem: the gradient of the second term at the optimal v,
    ``2 L u - 4 mu u`` with ``u = L(v) x``, ``mu = x^T u``, projected on the sphere)."""
    zt = torch.as_tensor(z, dtype=_F64)
    nz = zt.norm()
    x = torch.zeros(n, dtype=_F64)
    x[free] = zt / nz
    Mx = _incidence_times(x, edges, n)
    Nx = Mx - x[:, None] * (x @ Mx)[None, :]
    if nonnegative:
        from scipy.optimize import lsq_linear

        A = np.vstack([np.eye(len(w)), math.sqrt(rho) * Nx.numpy()])
        bvec = np.concatenate([w.numpy(), np.zeros(n)])
        v = torch.as_tensor(lsq_linear(A, bvec, bounds=(0, np.inf), method="bvls").x)
    else:
        K = torch.eye(n, dtype=_F64) + rho * (Nx @ Nx.T)
        v = w - rho * (Nx.T @ torch.linalg.solve(K, Nx @ w))
    u = Mx @ v  # L(v) x
    mu = float(x @ u)
    res = u - mu * x
    val = float(((v - w) ** 2).sum()) + rho * float(res @ res)
    Lu = laplacian_from_weights(n, edges, v) @ u
    gx = rho * (2.0 * Lu - 4.0 * mu * u)
    gx = gx - (x @ gx) * x
    return val, (gx[free] / nz).numpy(), v


def _batched_relaxed(Z, w, n, edges, free, rho):
    """:func:`_relaxed_value` (unconstrained) for a batch of starts Z (R, d): values (R,),
    sphere gradients (R, d) and the optimal weights (R, E)."""
    R = Z.shape[0]
    x = torch.zeros(R, n, dtype=_F64)
    x[:, free] = Z
    ei, ej = edges[:, 0], edges[:, 1]
    E = len(edges)
    Bx = x[:, ei] - x[:, ej]  # (R, E)
    Mx = torch.zeros(R, n, E, dtype=_F64)
    ar = torch.arange(E)
    Mx[:, ei, ar] = Bx
    Mx[:, ej, ar] = -Bx
    Nx = Mx - x[:, :, None] * torch.einsum("rn,rne->re", x, Mx)[:, None, :]
    K = torch.eye(n, dtype=_F64) + rho * (Nx @ Nx.transpose(1, 2))
    v = w - rho * (Nx.transpose(1, 2) @ torch.linalg.solve(K, (Nx @ w)[..., None]))[..., 0]
    u = (Mx @ v[..., None])[..., 0]
    mu = (x * u).sum(1, keepdim=True)
    res = u - mu * x
    val = ((v - w) ** 2).sum(1) + rho * (res * res).sum(1)
    du = (u[:, ei] - u[:, ej]) * v  # L(v) u
    Lu = torch.zeros(R, n, dtype=_F64).index_add_(1, ei, du).index_add_(1, ej, -du)
    gx = rho * (2.0 * Lu - 4.0 * mu * u)
    gz = gx[:, free]
    gz = gz - (Z * gz).sum(1, keepdim=True) * Z
    return val, gz, v


def _descend_sphere(Z, fun, iters: int):
    """Batched Riemannian gradient descent on unit rows of Z with Barzilai-Borwein steps and a
    monotone safeguard (a step that raises a start's value is halved until it does not)."""
    Z = Z / Z.norm(dim=1, keepdim=True)
    val, g, _ = fun(Z)
    alpha = torch.full((Z.shape[0], 1), 1e-2 / max(float(g.norm(dim=1).max()), 1e-300), dtype=_F64)
    for _ in range(iters):
        for _half in range(30):
            Zn = Z - alpha * g
            Zn = Zn / Zn.norm(dim=1, keepdim=True)
            vn, gn, _ = fun(Zn)
            bad = (vn > val + 1e-12 * val.abs())[:, None]
            if not bad.any():
                break
            alpha = torch.where(bad, alpha * 0.25, alpha)
        keep = ~bad
        S, Y = Zn - Z, gn - g
        sy = (S * Y).sum(1, keepdim=True)
        bb = (S * S).sum(1, keepdim=True) / sy.clamp_min(1e-300)
        bb = torch.where(sy > 0, bb, alpha * 2)
        Z = torch.where(keep, Zn, Z)
        val = torch.where(keep[:, 0], vn, val)
        g = torch.where(keep, gn, g)
        alpha = torch.where(keep, bb.clamp(1e-12, 1e6), alpha)
        if float(g.norm(dim=1).max()) < 1e-13 or float((S * keep).norm(dim=1).max()) < 1e-11:
            break
    return Z


def _minimise_sphere(fun, z0, max_iter):
    """Local minimum of a scale-invariant ``fun(z) -> (value, gradient)`` from ``z0`` by
    torch's L-BFGS (strong Wolfe line search); returns the unit end point (numpy)."""
    z = torch.tensor(z0, dtype=_F64, requires_grad=True)
    opt = torch.optim.LBFGS([z], lr=1.0, max_iter=max_iter, history_size=20,
                            tolerance_grad=1e-12, tolerance_change=1e-15,
                            line_search_fn="strong_wolfe")

    def closure():
        val, grad = fun(z.detach().numpy())
        z.grad = torch.as_tensor(grad, dtype=_F64)
        return torch.tensor(val, dtype=_F64)

    opt.step(closure)
    out = z.detach().numpy()
    return out / np.linalg.norm(out)


def _exact_delta(x, w, n, edges, nonnegative, rtol=1e-7):
    """The weight change of least norm making ``x`` an eigenvector of ``L(w + delta)``:
    ``delta = -N_x^+ N_x w`` (small singular values of N_x below ``rtol`` dropped), or for
    ``nonnegative`` the constrained projection (SLSQP). Returns (delta, mu, residual)."""
    inc = _incidence_times(x, edges, n)
    Nx = inc - x[:, None] * (x @ inc)[None, :]
    if not nonnegative:
        delta = -torch.linalg.pinv(Nx, rtol=rtol) @ (Nx @ w)
    else:
        from scipy.optimize import minimize

        _, S, Vh = torch.linalg.svd(Nx, full_matrices=False)
        keep = S > rtol * S[0]
        R = Vh[keep].numpy()  # rows spanning N_x's row space: R v = 0 <=> N_x v = 0 (to rtol)
        wn = w.numpy()
        v0 = np.clip(wn - R.T @ (R @ wn), 0, None)
        sol = minimize(lambda v: 0.5 * float(((v - wn) ** 2).sum()), v0, jac=lambda v: v - wn,
                       constraints=[{"type": "eq", "fun": lambda v: R @ v, "jac": lambda v: R}],
                       bounds=[(0, None)] * len(wn), method="SLSQP",
                       options={"ftol": 1e-15, "maxiter": 500})
        delta = torch.as_tensor(sol.x) - w
    v = w + delta
    u = laplacian_from_weights(n, edges, v) @ x
    mu = float(x @ u)
    return delta, mu, float((u - mu * x).norm())


def _polish(v, x, mu, n, edges, acc, fixed=None, steps: int = 10):
    """Newton steps of least norm on ``L(v) x = mu x, C x = 0, |x| = 1`` from a nearly
    unobservable point: makes the mode exact (residual ~ eps) while moving v by about the
    starting residual. ``fixed`` (E,) bool: weights held (links at 0 under nonnegative)."""
    E, k = len(edges), len(acc)
    v, x, mu = v.clone(), x.clone(), float(mu)
    free_w = torch.ones(E, dtype=torch.bool) if fixed is None else ~fixed
    for _ in range(steps):
        L = laplacian_from_weights(n, edges, v)
        F = torch.cat([L @ x - mu * x, x[acc], (0.5 * (x @ x - 1.0))[None]])
        if float(F.norm()) < 1e-15 * max(1.0, float(v.abs().max())):
            break
        Jm = torch.zeros(n + k + 1, E + n + 1, dtype=_F64)
        Jm[:n, :E] = _incidence_times(x, edges, n) * free_w[None, :]
        Jm[:n, E:E + n] = L - mu * torch.eye(n, dtype=_F64)
        Jm[:n, -1] = -x
        Jm[n:n + k, E:E + n] = torch.eye(n, dtype=_F64)[acc]
        Jm[-1, E:E + n] = x
        d = -torch.linalg.pinv(Jm, rtol=1e-12) @ F
        v, x, mu = v + d[:E], x + d[E:E + n], mu + float(d[-1])
    x = x.clone()
    x[acc] = 0.0
    x = x / x.norm()
    u = laplacian_from_weights(n, edges, v) @ x
    mu = float(x @ u)
    return v, x, mu, float((u - mu * x).norm())


def observability_radius(net: Network, accessible, nonnegative: bool = False, restarts: int = 24,
                         seed: int = 0, max_iter: int = 200, residual_tol: float = 1e-8,
                         cuts: bool = True) -> ObservabilityRadius:
    """The observability radius of ``(L(w), C)`` over changes of the existing edge weights
    (Bianchin, Frasca, Gasparri & Pasqualetti, ACC 2016, arXiv 1612.06120; docs/structure.md).

    ``min ||delta||_2`` such that some unit ``x`` with ``C x = 0`` is an eigenvector of
    ``L(w + delta)``. For a fixed ``x`` the condition ``L(v) x in span(x)`` is linear in the new
    weights ``v``, so the best change is a projection, ``delta(x) = -N_x^+ N_x w`` with
    ``N_x = (I - x x^T) B diag(B^T x)`` (Bianchin et al.'s optimality conditions: the optimal
    delta lies in the row space of N_x); the radius minimises ``||delta(x)||`` over x. Two families
    of candidates are searched:

    - cuts: zeroing links so that a set of robots without a sensor is cut off (mode: its indicator,
      eigenvalue 0), found exactly by a minimum cut (capacities ``w_e^2``) per robot;
    - modes: local minimisation of the relaxed ``min_v ||v - w||^2 + rho ||(I - x x^T) L(v) x||^2``
      over x, with rho raised through :data:`RHO_STAGES` (relative to the mean weight), from ``restarts``
      starts (the eigenvectors of L least seen by the sensors, the eigenvectors of L restricted to
      the unread robots, random vectors); each end point is made exact by the projection above and
      kept only if its eigen-residual is below ``residual_tol`` (relative to the mean weight).

    ``nonnegative=True`` keeps ``w + delta >= 0`` (the weights stay a Laplacian's).
    Returns an :class:`ObservabilityRadius`; ``radius >= lower_bound`` always.
    """
    from .observer import as_accessible

    t0 = time.perf_counter()
    n, edges = net.n, net.edges
    acc = as_accessible(accessible, n)
    if acc.dim() != 1:
        raise ValueError("observability_radius takes one accessible set (k,)")
    w_raw = _check_edge_weights(net.weights, len(edges), f"the weights of {net.name}", nonnegative, edges)
    scale = float(w_raw.mean())
    w = w_raw / scale  # the problem is homogeneous in w: solve at mean weight 1
    L = laplacian_from_weights(n, edges, w).numpy()
    deg = torch.bincount(edges.reshape(-1), minlength=n)
    c = min(2.0 * math.sqrt(int(deg.max())),
            float(np.linalg.eigvalsh(laplacian_from_weights(n, edges, torch.ones(len(edges), dtype=_F64)).numpy())[-1]))
    d_lo, d_hi, mu_d, vec_d = _unstructured_distance(L, acc.numpy())
    free = torch.as_tensor(sorted(set(range(n)) - set(acc.tolist())), dtype=torch.long)
    info = {"unstructured_distance": d_hi * scale, "norm_bound_c": c}
    zero = torch.zeros(len(edges), dtype=_F64)
    if len(free) == 0:
        raise ValueError("every robot is read: the system cannot be made unobservable by the links")
    if d_hi <= 1e-10 * max(1.0, float(np.abs(L).max())):
        x = torch.as_tensor(vec_d)
        return ObservabilityRadius(0.0, zero, x / x.norm(), mu_d * scale, d_hi * scale, 0.0,
                                   "unobservable", {**info, "seconds": time.perf_counter() - t0})
    lower = d_lo / c
    cands = []
    if cuts:
        val, cut, S = _min_cut(n, edges, w, acc)
        x = torch.zeros(n, dtype=_F64)
        x[sorted(S)] = 1.0
        cands.append((val, -w * cut.to(_F64), x / x.norm(), 0.0, 0.0, "cut"))
    # Starting modes: eigenvectors of L least seen by the sensors, and those of L on the unread robots.
    _, V = torch.linalg.eigh(torch.as_tensor(L))
    seen = (V[acc] ** 2).sum(0)
    starts = [V[free, j] for j in torch.argsort(seen)[: max(1, restarts // 3)].tolist()]
    Lff = torch.as_tensor(L)[free][:, free]
    _, Vf = torch.linalg.eigh(Lff)
    starts += [Vf[:, j] for j in range(min(len(free), max(1, restarts // 3)))]
    g = torch.Generator().manual_seed(int(seed))
    while len(starts) < restarts:
        starts.append(torch.randn(len(free), generator=g, dtype=_F64))
    Z0 = torch.stack([z0 / z0.norm() for z0 in starts[:restarts]])
    if nonnegative:  # one start at a time: the inner problem is a bounded least squares
        ends = []
        for z0 in Z0:
            z = z0.numpy()
            for rho in RHO_STAGES:
                z = _minimise_sphere(lambda zz, rho=rho: _relaxed_value(zz, w, n, edges, free, rho, True)[:2],
                                     z, max_iter)
            ends.append(torch.as_tensor(z))
        Z = torch.stack(ends)
    else:  # every start at once
        Z = Z0
        for rho in RHO_STAGES:
            Z = _descend_sphere(Z, lambda Zb, rho=rho: _batched_relaxed(Zb, w, n, edges, free, rho), max_iter)
    tried = len(Z)
    for z in Z:
        x0_ = torch.zeros(n, dtype=_F64)
        x0_[free] = z
        x0_ = x0_ / x0_.norm()
        # The relaxation ends within ~rho^-1/2 of the set where N_x loses rank: try the
        # projection at several truncation levels, make each exact (Newton), keep what verifies.
        for rtol in (1e-7, 1e-5, 1e-3):
            delta, mu, res = _exact_delta(x0_, w, n, edges, nonnegative, rtol)
            x = x0_
            if res <= 1e-1:  # near the unobservable set: make it exact
                fixed = (w + delta <= 1e-12) if nonnegative else None
                v, x, mu, res = _polish(w + delta, x0_, mu, n, edges, acc, fixed)
                if nonnegative:
                    v = v.clamp_min(0.0)
                    u = laplacian_from_weights(n, edges, v) @ x
                    mu = float(x @ u)
                    res = float((u - mu * x).norm())
                delta = v - w
            if res <= residual_tol and (not nonnegative or bool((w + delta >= -1e-12).all())):
                cands.append((float(delta.norm()), delta, x, mu, res, "mode"))
    # Within a relative 1e-6 an exact candidate (a cut: residual 0) beats an approximate one.
    best = min(cands, key=lambda c_: (c_[0] * (1 + 1e-6) if c_[4] > 0 else c_[0]))
    val, delta, x, mu, res, kind = best
    if nonnegative:
        delta = torch.maximum(delta, -w)
    radius = float(delta.norm()) * scale
    info.update(candidates=[(k_, v_ * scale) for v_, _, _, _, _, k_ in cands], starts=tried,
                seconds=time.perf_counter() - t0)
    return ObservabilityRadius(radius, delta * scale, x, mu * scale, res * scale,
                               min(lower * scale, radius), kind, info)


# ---------------------------------------------------------------------- model mismatch
def series_derivative(net: Network, accessible, x0, delta, T: float = 50.0, rate: float = 10.0):
    """The first-order change of the series ``y_m = C exp(-L(w) t_m) x0`` along a weight change
    ``delta`` (E,): ``sum_e delta_e dy_m/dw_e = C V (F(t_m) o (V^T L(delta) V)) V^T x0``
    (Daleckii-Krein, module doc). ``x0`` (N,) or (B, N); returns (M+1, k) or (B, M+1, k)."""
    from .observer import as_accessible

    M = round(T * rate)
    acc = as_accessible(accessible, net.n)
    x = torch.as_tensor(np.asarray(x0, dtype=np.float64))
    one = x.dim() == 1
    if x.dim() not in (1, 2) or x.shape[-1] != net.n:
        raise ValueError(f"x0 must be (N,) or (B, N) with N = {net.n}, got shape {tuple(x.shape)}")
    x = x.reshape(-1, net.n)
    d = torch.as_tensor(np.asarray(delta, dtype=np.float64))
    if d.shape != (net.num_edges,):
        raise ValueError(f"delta must have one entry per edge, shape ({net.num_edges},), got {tuple(d.shape)}")
    mod = _Model(net.n, net.edges, net.weights.to(_F64), acc, M, 1.0 / rate)
    n = net.n
    Lm = mod.V.T @ laplacian_from_weights(n, net.edges, d) @ mod.V
    s = x @ mod.V  # (B, N)
    # (F(t) o Lm) s = e^{-lam t} o (K s) - K (e^{-lam t} o s), K = Lm / (lam_i - lam_j), for the
    # separated pairs; the close pairs and the diagonal by the stable kernel.
    factors, inv_d, io, jo, _ = _divided_plan(mod.lam, mod.t)
    E, Ed, Fc = factors[:, :n], factors[:, n:2 * n], factors[:, 2 * n:]
    K = Lm * inv_d
    K[io, jo] = 0.0
    K.fill_diagonal_(0.0)
    U = E[None] * (s @ K.T)[:, None, :] - (E[None] * s[:, None, :]) @ K.T  # (B, M+1, N)
    U += Ed[None] * (torch.diagonal(Lm) * s)[:, None, :]
    if len(io):
        U.index_add_(2, io, Fc[None] * (Lm[io, jo] * s[:, jo])[:, None, :])
    out = U @ mod.Vc.T
    return out[0] if one else out


@dataclass
class Mismatch:
    """The result of :func:`model_mismatch`: one row per (perturbation, cut) setting.

    ``rows``: dicts with ``perturbation`` (relative weight change, every link by +-p),
    ``cut`` (links set to 0), ``error`` (mean over trials of ``||x_hat - x0|| / ||x0||``, x_hat
    reconstructed with the nominal weights), ``predicted`` (the same from the first-order
    model ``x_hat ~ x*_nominal + dx*/dw delta``), ``baseline`` (the error with exact weights).
    """

    network: str
    rows: list
    info: dict = field(default_factory=dict)

    def table(self) -> str:
        head = "| perturbation | links cut | error | first-order prediction | exact-weights error |\n"
        head += "|---:|---:|---:|---:|---:|\n"
        return head + "".join(
            f"| {r['perturbation'] * 100:.1f} % | {r['cut']} | {r['error']:.3e} | {r['predicted']:.3e} "
            f"| {r['baseline']:.3e} |\n" for r in self.rows)


def model_mismatch(net: Network, accessible, x0, perturbations=(0.001, 0.01, 0.03, 0.1, 0.3),
                   cuts=(1, 3), T: float = 50.0, rate: float = 10.0, lam: float = 1e-6,
                   trials: int = 3, seed: int = 0) -> Mismatch:
    """Reconstruct with the nominal weights ``net.weights`` when the data came from other ones.

    For each relative perturbation ``p``: the true weights are ``w_e (1 + p s_e)`` with random
    signs ``s_e`` (seeded); for each entry of ``cuts``: that many links, drawn at random, are set
    to 0 (robots cut off from every sensor then hold no information in the data). The data are
    noiseless (SPEC §2) from the true weights; ``x_hat = reconstruct(nominal, y, lam)`` (SPEC §3).
    The first-order prediction is ``x*_nominal + x*(dy)``, ``dy`` the derivative of the series
    along the weight change (:func:`series_derivative`), ``x*`` linear in the data.
    ``x0`` is one field (N,). Dense (moderate N). Each cut leaves at least one link (at most
    E - 1 links cut); perturbations lie in [0, 1], so that every weight stays >= 0.
    """
    from .observer import Observer
    from .solvers import reconstruct

    x = torch.as_tensor(np.asarray(x0, dtype=np.float64))
    if x.shape != (net.n,):
        raise ValueError(f"x0 must be one field of shape ({net.n},), got {tuple(x.shape)}")
    E = net.num_edges
    for c in cuts:
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 0:
            raise ValueError(f"cuts must be counts of links (integers >= 0), got {c!r}")
        if c >= E:
            raise ValueError(f"cuts: {c} links cut of {net.name}'s {E}; at most {E - 1} (with every "
                             "link cut the data come from robots that do not communicate)")
    for p in perturbations:
        if isinstance(p, (bool, str)) or not (0.0 <= float(p) <= 1.0):
            raise ValueError(f"perturbations must be relative weight changes in [0, 1] (a link "
                             f"of weight w becomes w (1 +- p) >= 0), got {p!r}")
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    nominal = net if not net.is_lattice else from_edges(net.edges, net.n, net.weights,
                                                        net.positions, net.name)
    obs = Observer(nominal, accessible, T=T, rate=rate)
    xn = x.norm()
    base = reconstruct(obs, obs.observe(x), lam=lam).x0
    baseline = float((base - x).norm() / xn)
    g = torch.Generator().manual_seed(int(seed))
    w = nominal.weights

    def run(w_true):
        y = Observer(with_weights(nominal, w_true), accessible, T=T, rate=rate).observe(x)
        xh = reconstruct(obs, y, lam=lam, unobservable="prior").x0
        dy = series_derivative(nominal, accessible, x, w_true - w, T, rate)
        pred = base + reconstruct(obs, dy, lam=lam).x0
        return float((xh - x).norm() / xn), float((pred - x).norm() / xn)

    rows = []
    settings = [(float(p), 0) for p in perturbations] + [(0.0, int(c)) for c in cuts]
    for p, c in settings:
        errs, preds = [], []
        for _ in range(trials):
            if c == 0:
                sgn = torch.randint(0, 2, (E,), generator=g).to(_F64) * 2 - 1
                w_true = w * (1 + p * sgn)
            else:
                w_true = w.clone()
                w_true[torch.randperm(E, generator=g)[:c]] = 0.0
            a, b = run(w_true)
            errs.append(a)
            preds.append(b)
        rows.append({"perturbation": p, "cut": c, "error": float(np.mean(errs)),
                     "predicted": float(np.mean(preds)), "baseline": baseline})
    return Mismatch(net.name, rows, {"lam": lam, "T": T, "rate": rate, "trials": trials, "seed": seed})


# ---------------------------------------------------------------------- continuum limit
def heat_strip_trace(dim: int, a: float, tau: float, modes: int | None = None) -> float:
    """``tr W`` of the heat equation ``u_t = Laplacian u`` on the unit interval (dim=1) or square
    (dim=2), Neumann boundary, read on the strip ``[0, a]`` (of y in 2-D) over ``[0, tau]``
    (docs/structure.md, "Continuum limit"): with the Neumann eigenfunctions ``phi_0 = 1``,
    ``phi_j = sqrt(2) cos(j pi x)``, ``mu_j = (j pi)^2`` and ``m_j = int_0^a phi_j^2 =
    a + sin(2 j pi a) / (2 j pi)`` (``m_0 = a``),

        1-D:  sum_j m_j c(mu_j),      2-D:  sum_{p,q} m_q c(mu_p + mu_q),
        c(mu) = (1 - exp(-2 mu tau)) / (2 mu)  (c(0) = tau).

    In 1-D the series converges (terms ~ a / (2 pi^2 j^2)); ``modes`` terms (default 10^6) plus the
    tail ``a / (2 pi^2 modes)``. In 2-D it diverges like ``(a / 4 pi) ln(modes)`` (the heat kernel's
    diagonal ~ 1/(8 pi t) is not integrable at t = 0), so ``modes`` (p, q < modes) is required: the
    lattice grid(l) corresponds to ``modes = l``.
    """
    if dim not in (1, 2):
        raise ValueError(f"dim must be 1 or 2, got {dim!r}")
    if not 0 < a <= 1 or not tau > 0:
        raise ValueError(f"need 0 < a <= 1 and tau > 0, got a={a}, tau={tau}")
    if dim == 2 and modes is None:
        raise ValueError("the 2-D strip trace diverges (logarithmically): give modes (p, q < modes)")
    J = int(modes or 1_000_000)
    j = torch.arange(J, dtype=_F64)
    m = torch.where(j == 0, torch.tensor(a, dtype=_F64),
                    a + torch.sin(2 * math.pi * j * a) / (2 * math.pi * j.clamp_min(1)))
    mu = (math.pi * j) ** 2

    def c(x):
        return torch.where(x == 0, torch.tensor(tau, dtype=_F64),
                           -torch.expm1(-2 * x * tau) / (2 * x.clamp_min(1e-300)))

    if dim == 1:
        tail = a / (2 * math.pi ** 2 * J) if modes is None else 0.0
        return float((m * c(mu)).sum()) + tail
    return float((m[None, :] * c(mu[:, None] + mu[None, :])).sum())


def lattice_strip_trace(dim: int, side: int, a: float, tau: float) -> float:
    """The lattice counterpart of :func:`heat_strip_trace`: ``tr W_O(0, T) / side^2`` (SPEC §4) of
    chain(side) (dim=1) reading its first ``round(a side)`` robots, or grid(side) (dim=2) reading its
    first ``round(a side)`` rows, at ``T = tau side^2`` (spacing ``1/side``: unit weights are the
    diffusion ``1/side^2`` in the unit's coordinates)."""
    from .networks import chain, grid
    from .observability import gramian_trace

    r = max(1, round(a * side))
    net = chain(side) if dim == 1 else grid(side)
    k = r if dim == 1 else r * side
    return float(gramian_trace(net, net.first(k), T=tau * side ** 2)) / side ** 2
