"""The i.i.d. noise model of the posterior (SPEC §7, §13; :mod:`torchfield.posterior`): the end
samples' rows and the downdate of ``Sigma`` they give on the grid, its error bound on the
kernel-SVD and low-rank routes, and with per-robot sample times the covariance from the Gramian
of the squared weights."""

from __future__ import annotations

import torch

from ..memory import check_memory, estimate_bytes
from ..normal.lowrank import std_factor
from ..observer import Observer

_F64 = torch.float64
#: Elements of the (G, fields, 2k, N) temporaries of the iid downdate formed at once.
_CHUNK = 1 << 24


def _end_sample_rows(obs: Observer) -> torch.Tensor:
    """``E^T = [Phi_0; Phi_M]`` (G, 2k, N) at the robots: rows ``C^T e_j`` and ``exp(-L T) C^T e_j``.

    ``exp(-L T) C^T`` is the state of ``C^T`` after M steps of the forward sweep (L symmetric),
    advanced a block at a time by the propagator: k states, no reads kept."""
    P = obs.propagator
    if obs.sampling.irregular:
        raise ValueError("the end-sample rows belong to the grid t_m = m / rate (its trapezoid "
                         "weights h/2 at t_0 and t_M); per-robot sample times have weights of "
                         "their own (SPEC §13)")
    if not obs.plan.closed_form_time:
        # Lost samples, switching networks: the rows of the received end samples only, as
        # adjoint sums of unit series (Phi(T)^T C^T e_a is the reversed product for a schedule).
        k, M = obs.k, obs.M
        R = torch.zeros(obs.topologies, 2 * k, M + 1, k, dtype=obs.dtype, device=obs.device)
        j = torch.arange(k)
        R[:, j, 0, j] = 1.0
        R[:, k + j, M, j] = 1.0
        if obs.mask is not None:
            got = obs.mask[:, 0].to(obs.dtype)  # (Gm, M+1, k)
            R = R * torch.cat([got[:, 0], got[:, M]], -1)[:, :, None, None]
        return obs.adjoint(R).to(_F64)
    eye = torch.eye(obs.k, dtype=obs.dtype, device=obs.device).expand(obs.topologies, -1, -1).clone()
    s0 = s = P.scatter(eye)  # (G, k, N) in the propagator's state coordinates
    if P.exact:  # exp(-L T) in one step (modal: elementwise), not M steps of k states
        s = P.step_by(s0, float(obs.times[-1]))
    else:
        c, m = P.block_size(obs.k), 0
        while m < obs.M:
            step = min(c, obs.M - m)
            _, s = P.forward_block(s, step)
            m += step
    return torch.cat([P.decode(s0), P.decode(s)], 1).to(_F64)


def _solve_end_rows(ne, g, Ec, lam_s) -> torch.Tensor:
    """Rows of ``A^-1 E`` at the robots, (G, b, 2k, N), for lam_s (G, b); Ec = (U^T E)^T, the end
    samples' rows in G's eigenbasis (G, 2k, N)."""
    Z = Ec[:, None] / (g[:, None, None, :] + lam_s[..., None, None])  # (G, b, 2k, N)
    G, b, r, n = Z.shape
    return ne.unproject(Z.reshape(G, b * r, n).to(ne.dtype)).to(_F64).reshape(G, b, r, -1)


def _downdate_diagonal(ne, g, Ec, lam_s) -> torch.Tensor:
    """``diag(A^-1 E E^T A^-1)`` (G, b, N) for lam_s (G, b), a chunk of fields at a time."""
    G, b = lam_s.shape
    r, n = Ec.shape[1:]
    step = max(1, _CHUNK // max(1, G * r * n))
    parts = [(_solve_end_rows(ne, g, Ec, lam_s[:, lo:lo + step]) ** 2).sum(-2)
             for lo in range(0, b, step)]
    return torch.cat(parts, 1)


def _squared_weight_gramian(obs: Observer, ne) -> torch.Tensor:
    """``sum_s w_s^2 r_s r_s^T`` (G, n, n) float64 in ``ne``'s coordinates: the sampled Gramian
    with each sample's weight squared (per-robot sample times, SPEC §13), by the same route as G."""
    rows = obs._sample_rows()
    if rows is not None:  # the samples' modal rows (distinct pair sums where cheaper)
        R, _, _, w = rows
        return R.gram(w * w).to(_F64)
    W = obs.sampling.sample_weights()
    if ne.form == "modal":
        return obs.propagator.masked_modal_gramian(obs.M, obs.sampling.mask, W * W,
                                                    obs.times).to(_F64)
    n, G = obs.n, obs.topologies  # robot coordinates: the reads of the unit fields
    check_memory(estimate_bytes(G, n, obs.M + 1, obs.k, copies=2),
                 f"the reads of the {n} unit fields for noise='iid'", hint="noise='weighted'")
    eye = torch.eye(n, dtype=obs.dtype, device=obs.device).expand(G, n, n)
    Z = (obs.forward(eye) * W).reshape(G, n, -1).to(_F64)  # 0 where a robot has no sample
    return Z @ Z.transpose(-1, -2)


def _iid_variances(obs: Observer, ne, g, lam_s, h: float):
    """``(var (G, b, N), B (G, b, n, n))`` of the i.i.d. noise model with per-robot times:
    ``Cov = sigma^2 h U B U^T``, ``B = D (U^T G2 U / h + lam I) D``, ``D = (g + lam)^-1``,
    ``G2 = sum_s w_s^2 r_s r_s^T`` (SPEC §7: ``Cov = sigma^2 A^-1 [G2 + lam h I] A^-1``; on a
    grid ``G2 = h G - (h^2 / 4) E E^T``, the end-sample downdate)."""
    _, U = ne.eigh()
    U0 = U[:, 0].to(_F64)  # (G, n, n): eigenvectors in the form's coordinates, as columns
    G2 = U0.transpose(-1, -2) @ _squared_weight_gramian(obs, ne) @ U0
    d = 1.0 / (g[:, None, :] + lam_s[..., None])  # (G, b, n)
    eye = torch.eye(g.shape[-1], dtype=_F64, device=g.device)
    B = d[..., :, None] * (G2[:, None] / h + lam_s[..., None, None] * eye) * d[..., None, :]
    B = 0.5 * (B + B.transpose(-1, -2))
    E = ne.decode(U0.transpose(-1, -2).to(ne.dtype)).to(_F64)  # (G, n, N): eigenvector j at the robots
    var = ((B @ E[:, None]) * E[:, None]).sum(-2)
    return var, B


def _psd_root(B: torch.Tensor) -> torch.Tensor:
    """``B^(1/2)`` of symmetric positive semidefinite matrices (..., n, n), by eigh."""
    w, V = torch.linalg.eigh(B)
    return (V * w.clamp_min(0.0).sqrt()[..., None, :]) @ V.transpose(-1, -2)


def downdate_slack(gap, lam, var_r, h):
    """How far the iid downdate's root ``||E^T A^-1 e_i||`` may lie from G_r's
    ``||E^T A_r^-1 e_i||`` (broadcasting tensors): ``(2 / h^(1/2)) (gap / lam) d_r^(1/2)``.

    ``||E^T (A^-1 - A_r^-1) e_i|| <= ||E^T A^-1/2|| ||A^-1/2|| gap ||A_r^-1 e_i||`` with
    ``E E^T <= (4/h) A`` (the iid covariance is positive semidefinite), ``||A^-1/2|| <=
    lam^-1/2`` and ``||A_r^-1 e_i||^2 <= d_r / lam``; tight for one robot read at both ends
    with ``gap << lam`` (tests/test_posterior.py)."""
    return (2.0 / h ** 0.5) * (gap / lam) * var_r.sqrt()


def _iid_std_error(lr, var_r, down_r, lam_s, h):
    """A rigorous relative bound on the iid std from G_r (G, b): ``d_i = diag(A^-1)`` within a
    factor s^2 of ``d_r`` (:func:`~torchfield.normal.lowrank.std_factor`), and the downdate's
    root within ``(2 / h^(1/2)) (gap / lam) d_r^(1/2)`` of G_r's."""
    s = std_factor(lr.gap[:, None], lam_s)[..., None]  # (G, b, 1)
    root = down_r.clamp_min(0.0).sqrt()
    slack = downdate_slack(lr.gap[:, None, None], lam_s[..., None], var_r, h)
    cov = h * var_r - (h * h / 4) * down_r
    hi = h * var_r * s * s - (h * h / 4) * (root - slack).clamp_min(0.0) ** 2
    lo = h * var_r / (s * s) - (h * h / 4) * (root + slack) ** 2
    cov = cov.clamp_min(torch.finfo(_F64).tiny)
    up = (hi.clamp_min(0.0) / cov).sqrt() - 1.0
    dn = 1.0 - (lo.clamp_min(0.0) / cov).sqrt()
    return torch.maximum(up, dn).amax(-1)
