"""The link-weight gradient: ``dJ/dw`` of J (SPEC §3) with respect to the edge weights ``w`` (E,)
of a network, by a hand-written adjoint in the Laplacian's eigenbasis (the Daleckii-Krein
formula; docs/structure.md, SPEC §10).

The model is ``y_m = C exp(-L(w) t_m) x0``, ``L(w) = sum_e w_e b_e b_e^T`` with ``b_e = e_i - e_j``
for edge ``e = (i, j)`` of ``net.edges`` (in that order). Weights are rates (1/s).
:meth:`Observer.weight_gradient <torchfield.observer.Observer.weight_gradient>` and
:func:`torchfield.structure.weight_gradient` call :func:`weight_gradient` here. This module sits
below the observer (it takes one duck-typed and never imports it), so that the observer can use
it without an import cycle; the dense model of calibration (:mod:`torchfield.structure`) uses
its divided-difference kernel.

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
"""

from __future__ import annotations

import torch

from .layout import received
from .propagators import EIGH_GENERAL_MAX_N, EighPropagator
from .sampling import trapezoid_weights

__all__ = ["CLOSE_GAP", "exp_derivative_kernel", "weight_gradient"]

_F64 = torch.float64

#: Eigenvalue pairs with ``|lambda_i - lambda_j| <= CLOSE_GAP * max(lambda_max, 1)`` are summed
#: sample by sample with the stable divided difference; the others by the one-GEMM route,
#: whose cancellation error is ~eps / CLOSE_GAP relative (~2e-13 in float64).
CLOSE_GAP = 1e-3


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
    P = obs.propagator
    if obs.n > EIGH_GENERAL_MAX_N:
        raise ValueError(f"the weight gradient works with the dense eigenbasis (N x N): N = {obs.n} "
                         f"exceeds {EIGH_GENERAL_MAX_N} robots")
    if not P.modal or P.dtype != _F64:
        cache = obs.cache.link_eigh
        key = tuple(id(n) for n in obs.networks)
        if key not in cache:
            cache.clear()
            cache[key] = EighPropagator(obs.networks, P.acc, P.h, _F64, obs.device)
        P = cache[key]
    if isinstance(P, EighPropagator):
        Vrows = P.V
    else:
        eye = torch.eye(obs.n, dtype=_F64, device=obs.device).expand(P.topologies, 1, obs.n, obs.n)
        Vrows = P.encode(eye.reshape(P.topologies, obs.n, obs.n))
    return P, P.mu, Vrows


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
    cache = obs.cache.link_plans
    key = (id(obs.networks[g]), obs.M, obs.rate, obs.sampling if obs.sampling.irregular else None)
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

    Lost samples (NaN in ``y``, SPEC §9) and per-robot sample times (SPEC §13) weigh each
    residual by its sample's own weight; a switching schedule is refused.

    Exact for the modal propagators (``eigh``, ``spectral``): the hand-written adjoint of the
    same model the observer evaluates. For ``expm``, ``rk4`` and ``chebyshev`` it is the
    gradient of the exact model (a float64 eigendecomposition), which those propagators
    approximate to their stated accuracy (``Propagator.product_error``): the derivative of their
    own discretisation differs from it by that order.
    """
    if not obs.plan.has_step:
        raise ValueError("weight_gradient differentiates one network's links over the series; a "
                         "switching schedule's links are those of its intervals: not supported")
    obs, y = received(obs, y)  # NaN = a lost sample (SPEC §9); per-robot times keep their own
    x3, y3, _lam, _p3, lead = obs._pair(x0, y, lam, None)
    P, lam_g, Vrows = _modal_parts(obs)
    x3, y3 = x3.to(_F64), y3.to(_F64)
    sampling = obs.sampling
    with torch.no_grad():
        s = torch.matmul(x3, Vrows)  # (G, B, N) modal field
        Vc = P.accessible_modes()  # (G, k, N)
        if sampling.irregular:  # per-robot times (SPEC §13): the union grid's times
            t = obs.t.to(_F64)
            yhat = P.time_reads(s, obs.M, times=t)
        else:
            t = torch.arange(obs.M + 1, dtype=_F64, device=obs.device) / obs.rate
            yhat = P.time_reads(s, obs.M)
        if sampling.mask is None:
            W = trapezoid_weights(obs.M, 1.0 / obs.rate, _F64, obs.device)[:, None]
        else:  # lost samples or per-robot times: each sample's own weight, 0 where none
            W = sampling.sample_weights().to(_F64)
        rw = (yhat - sampling.keep(y3)) * W  # (G, B, M+1, k)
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
        return torch.stack(out).reshape(obs.topologies, *tail, -1)
    return [o.reshape(*tail, -1) for o in out]
