"""Calibration: the link weights (and optionally the fields) that fit measured series best, by
Levenberg-Marquardt on the hand-written Jacobians, with standard deviations from the
Gauss-Newton Hessian (docs/structure.md, SPEC §10)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..networks import Network
from ..observer import as_accessible, check_number
from ..observer_times import _grid_of_times
from ..sampling import Sampling, sample_count, trapezoid_weights
from ..validate import renamed_keyword
from .model import _check_edge_weights, _Model

__all__ = ["Calibration", "calibrate"]

_F64 = torch.float64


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


@renamed_keyword("net", "network")
def calibrate(network: Network, accessible, y, x0=None, T: float | None = None,
              rate: float | None = None, lam: float = 0.0, prior=None, weights0=None,
              sigma: float | None = None, max_iter: int = 100, xtol: float = 1e-7,
              nonnegative: bool = True, times=None) -> Calibration:
    """Fit the edge weights (and optionally the fields) to measured series (docs/structure.md).

    Minimises ``J(w, x0) = sum_b [1/2 sum_m w_m ||C exp(-L(w) t_m) x0_b - y_bm||^2
    + lam/2 ||x0_b - prior||^2]`` (SPEC §3 summed over fields; the lam term only when the
    fields are estimated) by Levenberg-Marquardt on the hand-written Jacobians
    (``dy/dw`` by the Daleckii-Krein kernel, ``dy/dx0 = C exp(-L t_m)``).

    Parameters
    ----------
    network : the network whose edges are calibrated; its weights are the start unless ``weights0``.
    accessible : the read robots (k,).
    y : (M+1, k) or (B, M+1, k), field units; ``M = sample_count(T, rate)``; with ``times``,
        the series on their union grid (:func:`torchfield.sampling.union_grid`: NaN, or any
        value, where a robot has no sample).
    x0 : the true fields (N,) or (B, N), or None to estimate them jointly.
    T, rate : horizon (s, default 50) and sampling rate (Hz, default 10), as for
        :class:`~torchfield.Observer`; not with ``times``.
    times : per-robot sample times (SPEC §13), as ``Observer(times=)``: k arrays of seconds;
        each sample weighs its robot's own trapezoid weight, and ``h`` in ``std`` is the mean
        interval between a robot's consecutive samples.
    lam, prior : Tikhonov weight and prior of the estimated fields (SPEC §3).
    sigma : the noise level for ``std`` (field units); None estimates it from the residual.
    max_iter : iteration limit (an integer >= 1).
    xtol : (> 0) ``converged`` means that the full Gauss-Newton step from the returned point is at most
        ``xtol`` relative to ``||(w, x0)||``; the iterations go on to ``xtol / 1000`` or until no
        step lowers J (its rounding floor).
    nonnegative : keep the weights >= 0 (a step that would cross 0 is clipped there).

    Dense: O(N^3) per iteration plus the Jacobian's O(B M E N^2); for N up to a few hundred.
    """
    t0 = time.perf_counter()
    fit = _Fit(network, accessible, y, x0, T, rate, lam, prior, xtol, max_iter, weights0, nonnegative,
               times)
    mod = fit.model(fit.w0)
    x = fit.fields_for(mod) if fit.joint else fit.x_given
    state, history, mu, it = _levenberg_marquardt(fit, mod, x, max_iter, nonnegative)
    return _certify(fit, state, history, mu, it, sigma, t0)


class _Fit:
    """One calibration problem, validated: the data, the sampling, the unknowns (weights and,
    when ``joint``, the fields) and the pieces of J and of its Gauss-Newton normal equations."""

    def __init__(self, net, accessible, y, x0, T, rate, lam, prior, xtol, max_iter, weights0,
                 nonnegative, times=None):
        per_robot = None
        if times is not None:  # the grid they amount to, or the validated per-robot times
            T, rate, per_robot = _grid_of_times(net, accessible, times, T, rate, None)
        T = check_number(50.0 if T is None else T, "observation horizon T", unit="s")
        rate = check_number(10.0 if rate is None else rate, "sampling rate", unit="Hz")
        self.lam = lam = check_number(lam, "lam", strict=False)
        self.xtol = check_number(xtol, "xtol")
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
            raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        self.h = 1.0 / rate
        if per_robot is None:
            self.M = M = sample_count(T, rate)
            self.t, W = None, trapezoid_weights(M, self.h, _F64)[:, None]
        else:
            sam = Sampling(0, self.h, len(per_robot), _F64, torch.device("cpu"), times=per_robot)
            M, self.t = sam.M, sam.t
            self.M = M
            W = sam.sample_weights().to(_F64)  # (M+1, k): each sample's own weight, 0 where none
        self.n = n = net.n
        self.edges = net.edges
        self.E = len(net.edges)
        self.acc = acc = as_accessible(accessible, n)
        if acc.dim() != 1:
            raise ValueError("calibrate takes one accessible set (k,)")
        self.k = k = len(acc)
        y = torch.as_tensor(np.asarray(y, dtype=np.float64))
        if y.dim() == 2:
            y = y[None]
        if y.dim() != 3 or y.shape[1:] != (M + 1, k):
            raise ValueError(f"y must be (M+1, k) = ({M + 1}, {k}) or (B, M+1, k) for T={T:g} s at "
                             f"{rate:g} Hz, got shape {tuple(y.shape)}")
        held = (W > 0).expand(M + 1, k)  # every cell of a grid; the samples held at per-robot times
        bad = ~torch.isfinite(y) if per_robot is None else ~torch.isfinite(y) & held
        if bad.any():
            raise ValueError("y contains NaN or inf values" + ("" if per_robot is None else
                             " where a robot has a sample (NaN is for the union grid's other times)"))
        if per_robot is not None:  # the union grid's other cells weigh 0: their values do not count
            y = torch.where(held, y, torch.zeros((), dtype=_F64))
        self.y = y
        self.n_data = int(held.sum())  # samples per field
        self.B = B = y.shape[0]
        self.joint = x0 is None
        self.x_given = None if self.joint else self._given_fields(x0)
        pr = torch.zeros(B, n, dtype=_F64)
        if prior is not None:
            p_ = torch.as_tensor(np.asarray(prior, dtype=np.float64))
            if p_.shape not in ((n,), (B, n)):
                raise ValueError(f"prior must be (N,) or (B, N) = ({B}, {n}), got shape {tuple(p_.shape)}")
            pr = p_.expand(B, n).clone()
        self.pr = pr
        self.w0 = _check_edge_weights(net.weights if weights0 is None else weights0, self.E,
                                      "weights0", nonnegative, self.edges).clone()
        self.sw = W.sqrt()[None]  # residual weights sqrt(w_m) (1, M+1, 1), per sample (1, M+1, k)

    def _given_fields(self, x0):
        B, n = self.B, self.n
        x = torch.as_tensor(np.asarray(x0, dtype=np.float64))
        if x.dim() == 1 and x.shape[0] == n:
            x = x[None].expand(B, n)
        if x.shape != (B, n):
            raise ValueError(f"x0 must be (N,) or (B, N) = ({B}, {n}) to match y, got shape "
                             f"{tuple(torch.as_tensor(np.asarray(x0)).shape)}")
        return x.clone()

    def model(self, wv):
        return _Model(self.n, self.edges, wv, self.acc, self.M, self.h, self.t)

    def fields_for(self, mod):
        """The exact minimiser of J in x0 for fixed weights (the start of a joint fit)."""
        sw, lam, n = self.sw, self.lam, self.n
        w2 = (sw[0] ** 2).expand(self.M + 1, self.k)
        G = torch.einsum("mkj,mk,mki->ji", mod.field_jacobian(), w2, mod.field_jacobian())
        b = torch.einsum("mkj,mk,bmk->bj", mod.field_jacobian(), w2, self.y) + lam * self.pr
        lam0 = max(lam, 1e-8 * float(torch.diagonal(G).mean()))  # a regularised start
        return torch.linalg.solve(G + lam0 * torch.eye(n, dtype=_F64), b.T).T

    def cost(self, mod, xv):
        """``(J, r)``: the objective and the weighted residuals (B, M+1, k)."""
        r = (mod.reads(xv) - self.y) * self.sw
        J = 0.5 * float((r * r).sum())
        if self.joint and self.lam:
            J += 0.5 * self.lam * float(((xv - self.pr) ** 2).sum())
        return J, r

    def normal(self, mod, xv, r):
        """J_r^T J_r and J_r^T r in the unknowns (w, x0_1, ..., x0_B)."""
        B, E, n, lam, sw = self.B, self.E, self.n, self.lam, self.sw
        Jw = mod.weight_jacobian(xv) * sw[..., None]  # (B, M+1, k, E)
        Jw2 = Jw.reshape(B, -1, E)
        rf = r.reshape(B, -1)
        A_ww = torch.einsum("bre,brf->ef", Jw2, Jw2)
        g_w = torch.einsum("bre,br->e", Jw2, rf)
        if not self.joint:
            return A_ww, g_w
        Jx = (mod.field_jacobian() * sw[0][:, :, None]).reshape(-1, n)  # (R, N)
        Gx = Jx.T @ Jx + lam * torch.eye(n, dtype=_F64)
        A = torch.zeros(E + B * n, E + B * n, dtype=_F64)
        A[:E, :E] = A_ww
        g = torch.empty(E + B * n, dtype=_F64)
        g[:E] = g_w
        for b in range(B):
            sl = slice(E + b * n, E + (b + 1) * n)
            C = Jw2[b].T @ Jx  # (E, N)
            A[:E, sl], A[sl, :E], A[sl, sl] = C, C.T, Gx
            g[sl] = Jx.T @ rf[b] + lam * (xv[b] - self.pr[b])
        return A, g


def _levenberg_marquardt(fit: _Fit, mod: _Model, x, max_iter: int, nonnegative: bool):
    """Damped Gauss-Newton iterations from the weights of ``mod`` and the fields ``x`` until the
    step is below ``xtol / 1000`` relative to the weights, no damped step lowers J, or
    ``max_iter``. Returns ``((w, x, model, J, r), history, mu, iterations)``."""
    w, xtol = mod.w, fit.xtol
    J, r = fit.cost(mod, x)
    state = (w, x, mod, J, r)
    history = [J]
    mu = None
    it = 0
    scale_w = float(w.norm()) or 1.0
    for it in range(1, max_iter + 1):
        w, x, mod, J, r = state
        A, g = fit.normal(mod, x, r)
        dA = torch.diagonal(A).clamp_min(1e-300)
        if mu is None:
            mu = 1e-3 * float(dA.max())
        new, mu = _damped_step(fit, A, g, dA, mu, state, nonnegative)
        if new is None:
            break
        rel = float((new[0] - w).norm()) / (float(w.norm()) + xtol * scale_w)
        state = new
        history.append(new[3])
        mu = max(mu / 10, 1e-15 * float(dA.max()))
        if rel < xtol * 1e-3:
            break
    return state, history, mu, it


def _damped_step(fit: _Fit, A, g, dA, mu: float, state, nonnegative: bool):
    """The first step ``-(A + mu diag(A))^-1 g`` that does not raise J, raising ``mu`` tenfold
    after each that does (at most 30 tries). Returns ``(new state or None, mu)``."""
    w, x, _, J, _ = state
    E, B, n = fit.E, fit.B, fit.n
    for _ in range(30):
        try:
            d = -torch.linalg.solve(A + mu * torch.diag(dA), g)
        except RuntimeError:
            mu *= 10
            continue
        w_new = w + d[:E]
        if nonnegative:
            w_new = w_new.clamp_min(0.0)
        x_new = x + d[E:].reshape(B, n) if fit.joint else x
        if not bool(torch.isfinite(w_new).all()):
            mu *= 10
            continue
        try:
            mod_new = fit.model(w_new)
        except torch.linalg.LinAlgError:  # a step to weights whose L eigh cannot take:
            mu *= 10  # too long, as a step that raises J
            continue
        J_new, r_new = fit.cost(mod_new, x_new)
        if J_new <= J:
            return (w_new, x_new, mod_new, J_new, r_new), mu
        mu *= 10
    return None, mu


def _certify(fit: _Fit, state, history, mu, it: int, sigma, t0: float) -> Calibration:
    """The certificate, the full (undamped) Gauss-Newton step from the returned point, and the
    standard deviations from the Gauss-Newton Hessian."""
    w, x, mod, J, r = state
    E, B, n, h = fit.E, fit.B, fit.n, fit.h
    A, g = fit.normal(mod, x, r)
    evals = torch.linalg.eigvalsh(A)
    singular = bool(evals[0] <= evals[-1] * 1e-13)
    if singular:
        step = math.inf
        cov = torch.full_like(A, math.inf)
    else:
        Ainv = torch.linalg.inv(A)
        d = -(Ainv @ g)
        ref = float(torch.cat([w, x.reshape(-1)]).norm()) if fit.joint else float(w.norm())
        step = float(d.norm()) / max(ref, 1e-300)
        cov = Ainv
    n_data = B * fit.n_data
    p = E + (B * n if fit.joint else 0)
    if sigma is None:
        s2h = 2.0 * J / max(1, n_data - p)  # sigma^2 h, estimated: sum_m w_m r^2 ~ sigma^2 h n_d
        sigma_used = math.sqrt(s2h / h)
    else:
        sigma_used = check_number(sigma, "sigma", strict=False)
        s2h = sigma_used ** 2 * h
    var = torch.diagonal(cov).clamp_min(0) * s2h
    std = var.sqrt()
    converged = (not singular) and step <= fit.xtol and math.isfinite(J)
    return Calibration(
        weights=w, x0=x, std=std[:E], x0_std=std[E:].reshape(B, n) if fit.joint else None,
        converged=bool(converged), objective=J, iterations=it, step=step, history=history,
        seconds=time.perf_counter() - t0, sigma=sigma_used,
        info={"joint": fit.joint, "singular": singular, "mu": mu, "hessian_min_eig": float(evals[0]),
              "hessian_max_eig": float(evals[-1])})
