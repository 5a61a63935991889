"""The greedy searches of placement (SPEC §8): D- and A-optimal on the low-rank factors of the
time kernel, E-optimal densely, and the greedy over a given order under the constraints.

How the greedy works. With ``L = V diag(lambda) V^T`` every robot's share of the Gramian is,
in modal coordinates, ``G_i = (v_i v_i^T) o K`` (``v_i`` the i-th row of ``V``, ``K`` the
closed-form time kernel of :func:`~torchfield.timekernel.sampled_kernel`). ``K`` is
positive semidefinite and numerically of low rank (r = 17-23 measured at N = 100..2500), so
``K = Z Z^T`` (``Z`` of shape (N, r), eigenvalues of ``K`` below ``rank_rtol * max`` dropped)
and ``G_i = Z_i Z_i^T`` with ``Z_i = diag(v_i) Z``: one factorisation serves every robot.
The greedy keeps ``Y = (G_S + lam I)^-1`` by Woodbury (rank r) updates and, for every
candidate, the r x r matrix ``M_i = Z_i^T Y Z_i`` (A-opt also ``Z_i^T Y^2 Z_i``), kept current
by rank-r corrections from one (N_c, N) x (N, r^2) product per step: ``O(N^2 r^2)`` per step,
and the gains ``log det(I + M_i)`` (D) and ``tr((I + M_i)^-1 Z_i^T Y^2 Z_i)`` (A) are exact for
every candidate at every step (ties: lowest label). ``lazy=True`` instead keeps a priority
queue of stale gains, exact for D-optimality (monotone submodular: gains only fall as the set
grows) and re-evaluates the top few with ``O(N^2 r)`` each; on these networks every robot's gain
falls at once, so it re-evaluates more than r candidates per step and is slower.
E-optimality's greedy evaluates ``lambda_min`` of every candidate densely and breaks ties
(every set of fewer than about ``N / r`` robots has ``lambda_min = lam``) by the D-optimal gain.

The truncation of ``K`` changes ``G_S`` by at most the largest dropped eigenvalue of ``K`` in
the spectral norm (Schur product theorem: the diagonal of ``V_S^T V_S`` is at most 1), which
is reported as ``Placement.truncation``; the reported ``value`` is always recomputed on the
final set from the untruncated ``K`` (dense, float64).

On grids and chains with N >= 200 the greedy's products with V are fast transforms (two small
Kronecker factors; a DCT), so a step costs ``O(N^2 r)`` (the Woodbury update of Y) rather than
``O(N^2 r^2)``, and K's factor comes from a thin SVD of the (N, M+1) sample matrix.
"""

from __future__ import annotations

import heapq
import math

import torch

from ._common import _F64
from .models import _CHUNK_ELEMENTS, _FAST_V_MIN, _Model
from .priors import _Prior, _reg, _reg_inv, _reg_logdet, _reg_min, _reg_trace_inv


def _woodbury_add(Y: torch.Tensor, P: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """``(A + Z Z^T)^-1 = Y - P H^-1 P^T`` with ``P = Y Z``, ``H = R R^T = I + Z^T P``."""
    Y = Y - P @ torch.cholesky_solve(P.T, R)
    return 0.5 * (Y + Y.T)


def _inverse(A: torch.Tensor) -> torch.Tensor:
    R, info = torch.linalg.cholesky_ex(A)
    if int(info) != 0:
        raise FloatingPointError("G_S + lam I is not positive definite to rounding; increase lam")
    return torch.cholesky_inverse(R)


# ============================================================================ the greedy
def _greedy_lowrank(model: _Model, k: int, lam: float, criterion: str, cand: list[int],
                    fixed: list[int], lazy: bool, refresh: int, cons=None):
    """Greedy for dopt / aopt on the low-rank factors. Returns (order, history, evaluations)."""
    n = model.n
    Y = _reg_inv(lam, n)  # (G_S + lam I)^-1 of the empty set (or C / s2 for a prior, SPEC §8)
    S = []
    run = _reg_logdet(lam, n) if criterion == "dopt" else _reg_trace_inv(lam, n)  # empty set
    for j in fixed:
        g, kept = model.gains(Y, [j], criterion, keep=True)
        Y = _woodbury_add(Y, *kept[0])
        run += float(g[0]) if criterion == "dopt" else -float(g[0])
        S.append(j)
    free = [c for c in cand if c not in set(fixed)]
    history, evaluations = [], 0

    def accept(j, P, R):
        nonlocal Y, run
        Y = _woodbury_add(Y, P, R)
        S.append(j)
        if refresh and (len(S) - len(fixed)) % refresh == 0:
            Y = _inverse(model.gram(S) + _reg(lam, n))
        if criterion == "dopt":
            run = run + gain_of[j]
        else:  # tr Y is more accurate than n / lam minus the gains (exact after a refresh)
            run = float(Y.diagonal().sum())
        history.append(run)

    gain_of: dict[int, float] = {}
    if lazy:
        if fixed or isinstance(lam, _Prior):
            b, _ = model.gains(Y, free, criterion)
        else:
            b = model.singleton_gains(lam, criterion)[torch.as_tensor(free)]
        evaluations += len(free)
        # max-heap of (-gain bound, robot, step at which it was exact); ties: lowest label
        heap = [(-g, c, 0) for c, g in zip(free, b.tolist())]
        heapq.heapify(heap)
        for step in range(k - len(fixed)):
            kept_step: dict[int, tuple] = {}
            while heap[0][2] != step:
                # re-evaluate the top few stale entries together (one GEMM)
                batch = []
                while heap and heap[0][2] != step and len(batch) < 4:
                    batch.append(heapq.heappop(heap)[1])
                g, kept = model.gains(Y, batch, criterion, keep=True)
                evaluations += len(batch)
                for cc, gg, kk in zip(batch, g.tolist(), kept):
                    kept_step[cc] = kk
                    heapq.heappush(heap, (-gg, cc, step))
            negb, c, _ = heapq.heappop(heap)
            gain_of[c] = -negb
            if c not in kept_step:
                _, kept = model.gains(Y, [c], criterion, keep=True)
                kept_step[c] = kept[0]
            accept(c, *kept_step[c])
        return S, history, evaluations

    remaining = list(free)
    for step in range(k - len(fixed)):
        g, _ = model.gains(Y, remaining, criterion)
        evaluations += len(remaining)
        best = _pick(g, remaining, S, cons)  # first maximum: lowest label among exact ties
        j = remaining.pop(best)
        gain_of[j] = float(g[best])
        _, kept = model.gains(Y, [j], criterion, keep=True)
        accept(j, *kept[0])
    return S, history, evaluations


def _argbest(g: torch.Tensor) -> int:
    """Index of the largest entry; among entries within ``1e-12`` (relative) of it, the first
    (lowest label), so that exact ties broken by rounding pick the same robot on every path."""
    top = float(g.max())
    tol = 1e-12 * max(1.0, abs(top))
    return int(torch.nonzero(g >= top - tol)[0, 0])


def _pick(g: torch.Tensor, cand: list[int], S: list[int], cons) -> int:
    """The best entry of ``g`` (over ``cand``) whose robot keeps the constraints satisfiable."""
    if cons is None or not cons.active:
        return _argbest(g)
    g = g.clone()
    while True:
        if not bool(torch.isfinite(g).any()):
            raise FloatingPointError("no admissible robot left: the constraints cannot be met")
        q = _argbest(g)
        if cons.admissible(S, cand[q]):
            return q
        g[q] = -math.inf


def _greedy_incremental(model: _Model, k: int, lam: float, criterion: str, cand: list[int],
                        fixed: list[int], cons=None):
    """Exact greedy for dopt / aopt keeping every candidate's r x r gain matrix up to date.

    ``M_i = Z_i^T Y Z_i`` (and for aopt ``Q_i = Z_i^T Y^2 Z_i``) for all candidates; adding
    robot j with ``P = Y Z_j``, ``H = I + Z_j^T P`` changes them by rank-r terms built from
    ``C_i = Z_i^T P``, all of which come from one (n_c, N) x (N, r^2) product:
    ``O(N^2 r^2)`` per step against ``O(N^3 r)`` for evaluating every gain afresh.
    Returns (order, history, evaluations).
    """
    n, r = model.n, model.r
    Z, V = model.Z, model.V
    idx = torch.as_tensor(cand, dtype=torch.long)
    every = len(cand) == n
    fast = n >= _FAST_V_MIN  # fused in-place updates (rounding-level differences only)
    if model.structure is None:
        Vc = V[idx]  # (n_c, N)

        def rows(X):  # V_c X
            return Vc @ X
    else:
        def rows(X):
            Y = model.apply_V(X)
            return Y if every else Y[idx]
    if isinstance(lam, _Prior):
        # Y = (G_S + Lam)^-1 of the empty set is C / s2 (modal): M_i = Z_i^T Y Z_i and
        # Q_i = Z_i^T Y^2 Z_i = P_i^T P_i (P_i = Y Z_i) for every candidate
        Y = _reg_inv(lam, n)
        Mm, Q = _gain_matrices(model, Y, cand, criterion == "aopt")
    else:
        zz = (Z[:, :, None] * Z[:, None, :]).reshape(n, r * r)
        V2 = model.apply_V2(zz)
        Mm = (V2 if every else V2[idx]).reshape(-1, r, r) / lam  # Z_i^T Z_i / lam
        del V2
        Q = Mm / lam if criterion == "aopt" else None
        Y = torch.eye(n, dtype=_F64) / lam
    eye = torch.eye(r, dtype=_F64)
    alive = torch.ones(len(cand), dtype=torch.bool)
    pos = {c: q for q, c in enumerate(cand)}
    run = _reg_logdet(lam, n) if criterion == "dopt" else _reg_trace_inv(lam, n)
    S, history, evaluations = [], [], 0
    for step in range(k):
        if step < len(fixed):
            q = pos[fixed[step]]
            H = eye + Mm[q]
            R = torch.linalg.cholesky(0.5 * (H + H.T))
            g = (2.0 * R.diagonal().log().sum() if criterion == "dopt"
                 else torch.cholesky_solve(Q[q], R).diagonal().sum())
        else:
            H = eye + Mm
            # (at large N the lower triangle alone: cholesky reads only that)
            R, info = torch.linalg.cholesky_ex(H if fast else 0.5 * (H + H.transpose(1, 2)))
            if bool((info[alive] != 0).any()):
                raise FloatingPointError("lost positive definiteness in a rank update; increase lam")
            if criterion == "dopt":
                gains = 2.0 * R.diagonal(dim1=1, dim2=2).log().sum(-1)
            else:
                gains = torch.cholesky_solve(Q, R).diagonal(dim1=1, dim2=2).sum(-1)
            gains = gains.masked_fill(~alive, -math.inf)
            evaluations += int(alive.sum())
            q = _pick(gains, cand, S, cons)  # first maximum: lowest label among exact ties
            g, R = gains[q], R[q]
        j = cand[q]
        alive[q] = False
        S.append(j)
        run = run + float(g) if criterion == "dopt" else run - float(g)
        if step == k - 1 and criterion == "dopt":
            if step >= len(fixed):
                history.append(run)
            break
        Zj = V[j][:, None] * Z  # (N, r)
        P = Y @ Zj
        Hx = eye + Zj.T @ P
        Rx = torch.linalg.cholesky(0.5 * (Hx + Hx.T))
        if step == k - 1:  # aopt: only the running value is still needed
            history.append(float(_woodbury_add(Y, P, Rx).diagonal().sum()))
            break
        # every candidate's M_i <- M_i - C_i H^-1 C_i^T with C_i = Z_i^T P (one (n_c, N) x
        # (N, r^2) product), and Y <- Y - P H^-1 P^T
        if fast:
            # the same with Pt = P Rx^-T (H = Rx Rx^T): M_i <- M_i - Ct_i Ct_i^T, Ct_i = Z_i^T Pt,
            # fused and in place; Y is re-symmetrised every 16 steps (an N^2 pass)
            Pt = torch.linalg.solve_triangular(Rx, P.T, upper=False).T  # (N, r)
            Ct = rows((Z[:, :, None] * Pt[:, None, :]).reshape(n, r * r)).reshape(-1, r, r)
            if criterion == "aopt":
                YPt = Y @ Pt
                Et = rows((Z[:, :, None] * YPt[:, None, :]).reshape(n, r * r)).reshape(-1, r, r)
                EC = Et @ Ct.transpose(1, 2)
                Q = Q - EC - EC.transpose(1, 2) + Ct @ (Pt.T @ Pt) @ Ct.transpose(1, 2)
            Mm.baddbmm_(Ct, Ct.transpose(1, 2), alpha=-1.0)
            Y.addmm_(Pt, Pt.T, alpha=-1.0)
            if (step + 1) % 16 == 0:
                Y = 0.5 * (Y + Y.T)
                Mm = 0.5 * (Mm + Mm.transpose(1, 2))
        else:
            C = rows((Z[:, :, None] * P[:, None, :]).reshape(n, r * r)).reshape(-1, r, r)  # Z_i^T P
            X = torch.cholesky_solve(C.transpose(1, 2), Rx)  # H^-1 C_i^T
            if criterion == "aopt":
                YP = Y @ P
                E = rows((Z[:, :, None] * YP[:, None, :]).reshape(n, r * r)).reshape(-1, r, r)
                EX = E @ X
                Q = Q - EX - EX.transpose(1, 2) + X.transpose(1, 2) @ (P.T @ P) @ X
            Mm = Mm - C @ X
            Mm = 0.5 * (Mm + Mm.transpose(1, 2))
            Y = _woodbury_add(Y, P, Rx)
        if criterion == "aopt":  # tr Y is more accurate than n / lam minus the gains
            run = float(Y.diagonal().sum())
        if step >= len(fixed):
            history.append(run)
    return S, history, evaluations


def _gain_matrices(model: _Model, Y: torch.Tensor, cand: list[int], want_q: bool):
    """``M_i = Z_i^T Y Z_i`` (n_c, r, r) and, with ``want_q``, ``Q_i = Z_i^T Y^2 Z_i`` for the
    robots ``cand`` (``Y`` symmetric): ``O(N^2 r)`` per robot, in chunks."""
    n, r = model.n, model.r
    Ms, Qs = [], []
    chunk = max(1, _CHUNK_ELEMENTS // (n * r))
    for s in range(0, len(cand), chunk):
        part = cand[s:s + chunk]
        Zc = model.factors(part)  # (N, b r)
        P = (Y @ Zc).reshape(n, len(part), r).permute(1, 0, 2)  # (b, N, r)
        Zb = Zc.reshape(n, len(part), r).permute(1, 0, 2)
        Mb = Zb.transpose(1, 2) @ P
        Ms.append(0.5 * (Mb + Mb.transpose(1, 2)))
        if want_q:
            Qs.append(P.transpose(1, 2) @ P)
    return torch.cat(Ms).contiguous(), (torch.cat(Qs).contiguous() if want_q else None)


def _eopt_scores(model: _Model, base: torch.Tensor, idx: list[int]) -> torch.Tensor:
    """``lambda_min(base + G_i)`` for each robot of ``idx`` (dense, exact): (b,)."""
    n = model.n
    out = torch.empty(len(idx), dtype=_F64)
    chunk = max(1, _CHUNK_ELEMENTS // (n * n))
    for s in range(0, len(idx), chunk):
        A = base + model.single_grams(idx[s:s + chunk])
        out[s:s + chunk] = torch.linalg.eigvalsh(A)[:, 0]
    return out


def _eopt_pick(model: _Model, base: torch.Tensor, idx: list[int], lam: float):
    """Best candidate for eopt: largest lambda_min; near-ties broken by the D-optimal gain."""
    if not idx:
        raise FloatingPointError("no admissible robot left: the constraints cannot be met")
    scores = _eopt_scores(model, base, idx)
    top = float(scores.max())
    norm = float(torch.linalg.eigvalsh(base)[-1]) + model.single_norm()
    tol = 16 * model.n * torch.finfo(_F64).eps * norm
    tied = [c for c, s in zip(idx, scores.tolist()) if s >= top - tol]
    if len(tied) > 1 and _reg_min(lam) > 0:
        d, _ = model.gains(_inverse(base), tied, "dopt")
        j = tied[int(torch.argmax(d))]
    else:
        j = tied[0]
    return j, float(scores[idx.index(j)])


def _greedy_eopt(model: _Model, k: int, lam: float, cand: list[int], fixed: list[int], cons=None):
    n = model.n
    S = list(fixed)
    free = [c for c in cand if c not in set(fixed)]
    eye = _reg(lam, n)
    history, evaluations = [], 0
    for _ in range(k - len(fixed)):
        base = (model.gram(S) if S else torch.zeros(n, n, dtype=_F64)) + eye
        pool = free if cons is None or not cons.active else [c for c in free if cons.admissible(S, c)]
        j, s = _eopt_pick(model, base, pool, lam)
        evaluations += len(free)
        free.remove(j)
        S.append(j)
        history.append(s)
    return S, history, evaluations



def _admissible_greedy(cons, fixed: list[int], order: list[int]) -> list[int]:
    """``fixed``, then the robots of ``order`` in turn while each keeps the constraints
    satisfiable (so the set always completes: the feasibility check found a completion)."""
    S = list(fixed)
    for j in order:
        if len(S) == cons.k:
            break
        if j not in S and cons.admissible(S, j):
            S.append(j)
    if len(S) < cons.k:
        S = cons.complete(S) or cons.complete(list(fixed))
    return S


def _greedy_trace(d: torch.Tensor, k: int, fixed: list[int], free: list[int], cons,
                  constrained: bool):
    """The optimal set for the modular ``trace`` criterion: ``fixed`` and the top of the
    Gramian's diagonal ``d`` (N,) (ties: lowest label), or with constraints the greedy over that
    order. Returns (order, history, evaluations)."""
    if constrained:
        order = _admissible_greedy(cons, fixed, sorted(free, key=lambda c: (-float(d[c]), c)))
        top = order[len(fixed):]
    else:
        fr = torch.as_tensor(free, dtype=torch.long)
        top = fr[torch.argsort(-d[fr], stable=True)[: k - len(fixed)]].tolist()
        order = list(fixed) + top
    base = float(d[torch.as_tensor(fixed, dtype=torch.long)].sum()) if fixed else 0.0
    history = (base + d[torch.as_tensor(top, dtype=torch.long)].cumsum(0)).tolist()
    return order, history, len(free)
