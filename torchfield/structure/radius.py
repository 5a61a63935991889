"""The observability radius: the smallest change of the link weights that makes ``(L(w), C)``
unobservable, with a certified lower bound (Bianchin, Frasca, Gasparri & Pasqualetti, ACC 2016;
docs/structure.md, SPEC §10)."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..networks import Network
from ..observer import as_accessible
from ..spectra import laplacian_eigh
from ..validate import renamed_keyword
from .model import _check_edge_weights, laplacian_from_weights

__all__ = ["RHO_STAGES", "ObservabilityRadius", "observability_radius"]

_F64 = torch.float64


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


@renamed_keyword("net", "network")
def observability_radius(network: Network, accessible, nonnegative: bool = False, restarts: int = 24,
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
    t0 = time.perf_counter()
    n, edges = network.n, network.edges
    acc = as_accessible(accessible, n)
    if acc.dim() != 1:
        raise ValueError("observability_radius takes one accessible set (k,)")
    w_raw = _check_edge_weights(network.weights, len(edges), f"the weights of {network.name}",
                                nonnegative, edges)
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
    _, V, _ = laplacian_eigh(torch.as_tensor(L))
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
