"""Choosing which robots to read: sensor placement on the sampled Gramian (SPEC §8).

:func:`place_sensors` picks ``k`` accessible robots that optimise one of four criteria
(SPEC §8) and returns a :class:`Placement`; :func:`placement_criterion` evaluates a criterion
exactly on given sets.

Criteria (``lam`` is the Tikhonov weight of SPEC §3; ``G_S`` the *sampled* Gramian of SPEC §3,
trapezoid weights on ``t_m = m / rate``, ``m = 0..M``, ``M = round(T * rate)``):

``dopt``   maximise ``log det(G_S + lam I)``;
``aopt``   minimise ``tr (G_S + lam I)^-1`` (the posterior's total variance, SPEC §7, up to
           ``sigma^2 h``);
``eopt``   maximise ``lambda_min(G_S + lam I)``;
``trace``  maximise ``tr W_O(S)``, the *continuous* Gramian of SPEC §4 (the paper's degree of
           observability); modular, so the top-k of
           :func:`~torchfield.observability.gramian_diagonal` is optimal (``O(N log N)`` on
           chains and grids).

How the greedy works. With ``L = V diag(lambda) V^T`` every robot's share of the Gramian is,
in modal coordinates, ``G_i = (v_i v_i^T) o K`` (``v_i`` the i-th row of ``V``, ``K`` the
closed-form time kernel of :func:`~torchfield.normal.kernel.sampled_kernel`). ``K`` is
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

``refine="swap"``: exchange passes. For each chosen robot in turn, the best replacement among
the unchosen candidates is found; a swap is made when it improves the criterion (checked by
an exact dense evaluation), and passes repeat until a whole pass makes no swap. The result
is a local optimum under single exchanges.

Baselines (``method=``): ``"first"`` (the paper's labels ``0..k-1``; with ``candidates``,
the lowest labels among them), ``"random"`` (uniform, seeded), ``"spread"``: chains and
rings evenly along the labels (every ``N/k``-th robot, centred); every other network a
well-spread set in the plane: farthest-point sampling on ``positions`` (from the robot
nearest the centroid, or from ``fixed``) followed by Lloyd iterations that move each chosen
robot to the candidate nearest the centroid of its Voronoi cell.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .dct import dct_basis
from .networks import Network
from .normal.kernel import sampled_kernel
from .observability import gramian_diagonal

__all__ = ["CRITERIA", "METHODS", "Placement", "place_sensors", "placement_criterion"]

_F64 = torch.float64

#: The criteria of SPEC §8 and whether larger is better.
CRITERIA = {"dopt": True, "aopt": False, "eopt": True, "trace": True}

#: Selection methods: the greedy and three baselines.
METHODS = ("greedy", "first", "random", "spread")

# Elements of a (chunk, N, N) or (N, chunk * r) temporary held at once.
_CHUNK_ELEMENTS = 1 << 22


@dataclass
class Placement:
    """The result of :func:`place_sensors` for one network (SPEC §8).

    Attributes
    ----------
    accessible : LongTensor (k,), the chosen robots, sorted.
    value : float, the criterion on ``accessible``, exact (dense float64, untruncated kernel):
        ``log det(G_S + lam I)`` (dopt), ``tr (G_S + lam I)^-1`` in seconds^-1 (aopt),
        ``lambda_min(G_S + lam I)`` in seconds (eopt), ``tr W_O(S)`` in seconds (trace).
        Not negated: ``aopt`` is to be minimised, the others maximised.
    criterion, method : what was asked for; ``refine`` is ``"swap"`` or ``None``.
    order : LongTensor (k,), the robots in the order they were chosen (``fixed`` first;
        after swaps, a swapped-in robot takes the place of the one it replaced).
    history : float64 tensor (k - len(fixed),), the criterion after each greedy step (the
        greedy's own running value, before any swap); empty for the baselines.
    seconds : wall-clock time of the whole call for this network (a topology batch shares
        the setup, which is counted in the first network's time).
    swaps : number of exchanges made by the refinement; ``passes`` the exchange passes run.
    evaluations : candidate gains evaluated by the greedy (N per step without laziness).
    rank : r, the rank kept of the time kernel K; ``truncation``: the largest dropped
        eigenvalue of K (seconds), a bound on the spectral-norm error of every ``G_S`` used by
        the greedy.
    lam, T, rate : the problem's Tikhonov weight, horizon (s) and sample rate (Hz).
    network : the network's name.
    """

    accessible: torch.Tensor
    value: float
    criterion: str
    method: str
    refine: str | None
    order: torch.Tensor
    history: torch.Tensor
    seconds: float
    swaps: int = 0
    passes: int = 0
    evaluations: int = 0
    rank: int = 0
    truncation: float = 0.0
    lam: float = 0.0
    T: float = 50.0
    rate: float = 10.0
    network: str = ""
    info: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        return int(self.accessible.numel())


# ============================================================================ validation
def _check_positive(x, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{what} must be a number, got {x!r}")
    x = float(x)
    if not (x > 0 and math.isfinite(x)):
        raise ValueError(f"{what} must be a finite number > 0, got {x}")
    return x


def _check_lam(lam, criterion: str) -> float:
    if isinstance(lam, bool) or not isinstance(lam, (int, float, np.integer, np.floating)):
        raise TypeError(f"regularisation lam must be a number, got {lam!r}")
    lam = float(lam)
    if not (lam >= 0 and math.isfinite(lam)):
        raise ValueError(f"regularisation lam must be a finite number >= 0, got {lam}")
    if lam == 0 and criterion in ("dopt", "aopt"):
        raise ValueError(f"criterion {criterion!r} needs lam > 0: with lam = 0 the Gramian of a "
                         "small set is singular (log det = -inf, tr inverse = inf); lam = 0 is "
                         "allowed for 'eopt' and 'trace'")
    return lam


def _check_k(k, n: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"number of accessible robots k must be an integer, got {k!r}")
    k = int(k)
    if not 1 <= k <= n:
        raise ValueError(f"number of accessible robots k must satisfy 1 <= k <= N={n}, got {k}")
    return k


def _index_list(x, n: int, what: str) -> list[int]:
    t = torch.as_tensor(x) if not isinstance(x, torch.Tensor) else x
    if t.dtype == torch.bool:
        raise TypeError(f"{what} must be a list of robot indices, not a boolean mask")
    if (t.is_floating_point() or t.is_complex()) and not (
            torch.isfinite(t).all() and torch.equal(t, t.round())):
        raise TypeError(f"{what} must be integer robot indices, got {x!r}")
    if t.dim() > 1:
        raise ValueError(f"{what} must be a 1-D list of robot indices, got shape {tuple(t.shape)}")
    vals = [int(v) for v in t.reshape(-1).tolist()]
    bad = [v for v in vals if not 0 <= v < n]
    if bad:
        raise ValueError(f"{what} has out-of-range robot indices {bad[:10]} (robots are 0..{n - 1})")
    if len(set(vals)) != len(vals):
        dup = sorted({v for v in vals if vals.count(v) > 1})
        raise ValueError(f"{what} has duplicate robot indices {dup[:10]}")
    return vals


def _check_networks(net) -> tuple[list[Network], bool]:
    if isinstance(net, Network):
        return [net], False
    if isinstance(net, (list, tuple)):
        if not net:
            raise ValueError("net is an empty list: give at least one network")
        bad = [type(x).__name__ for x in net if not isinstance(x, Network)]
        if bad:
            raise TypeError(f"net must be a torchfield Network or a list of them, got {bad[0]}")
        if len({x.n for x in net}) > 1:
            raise ValueError(f"a topology batch needs networks of the same N, got "
                             f"{sorted({x.n for x in net})}")
        return list(net), True
    raise TypeError(f"net must be a torchfield Network or a list of them, got {type(net).__name__}")


def _samples(T: float, rate: float) -> tuple[int, float]:
    M = round(T * rate)
    if M < 1:
        raise ValueError(f"T * rate must give at least 2 samples (M = round(T * rate) >= 1), got "
                         f"T={T}, rate={rate}")
    return M, 1.0 / rate


# ============================================================================ modal model
def _modal_bases(nets: list[Network]) -> tuple[torch.Tensor, torch.Tensor]:
    """Eigenvalues (G, N) and eigenvectors V (G, N, N), rows = robots, in float64.

    Chains and grids use the analytic DCT-II basis (SPEC §4); other graphs a (batched) dense
    ``eigh`` of the Laplacian.
    """
    lams, Vs = [None] * len(nets), [None] * len(nets)
    general = []
    cache = {}
    for g, net in enumerate(nets):
        if net.kind in ("chain", "grid") and not net.is_weighted:
            key = (net.kind, net.shape)
            if key not in cache:
                if net.kind == "chain":
                    V = dct_basis(net.n)
                else:
                    l1, l2 = net.shape
                    V = torch.kron(dct_basis(l2), dct_basis(l1))  # robot r*l1+c, mode b*l1+a
                cache[key] = (net.analytic_eigenvalues(), V)
            lams[g], Vs[g] = cache[key]
        else:
            general.append(g)
    if general:
        L = torch.stack([nets[g].dense_laplacian(_F64) for g in general])
        lam, V = torch.linalg.eigh(L)
        for j, g in enumerate(general):
            lams[g], Vs[g] = lam[j].clamp_min(0.0), V[j]
    return torch.stack(lams), torch.stack(Vs)


class _Model:
    """One topology: ``V`` (N, N), time kernel ``K`` (N, N) and its factor ``Z`` (N, r)."""

    def __init__(self, lam: torch.Tensor, V: torch.Tensor, K: torch.Tensor, rank_rtol: float):
        self.n = V.shape[0]
        self.lam, self.V, self.K = lam, V, K
        e, U = torch.linalg.eigh(K)
        keep = e > rank_rtol * e[-1]
        self.Z = U[:, keep] * e[keep].sqrt()
        self.r = int(keep.sum())
        dropped = e[~keep]
        self.truncation = float(dropped.abs().max()) if dropped.numel() else 0.0

    # ---------------------------------------------------------------- exact evaluation
    def gram(self, S) -> torch.Tensor:
        """Modal sampled Gramian ``(V_S^T V_S) o K`` (N, N) of one set."""
        VS = self.V[torch.as_tensor(S, dtype=torch.long)]
        return (VS.T @ VS) * self.K

    def values(self, sets: torch.Tensor, criterion: str, lam: float) -> torch.Tensor:
        """Exact criterion of each row of ``sets`` (B, k) -> (B,) float64 (dense eigvalsh)."""
        n = self.n
        out = torch.empty(sets.shape[0], dtype=_F64)
        chunk = max(1, _CHUNK_ELEMENTS // (n * n))
        eye = lam * torch.eye(n, dtype=_F64)
        for s in range(0, sets.shape[0], chunk):
            VS = self.V[sets[s:s + chunk]]  # (b, k, N)
            A = (VS.transpose(1, 2) @ VS) * self.K + eye
            out[s:s + chunk] = _spectrum_value(torch.linalg.eigvalsh(A), criterion)
        return out

    # ------------------------------------------------------------------ low-rank gains
    def factors(self, idx) -> torch.Tensor:
        """``Z_i = diag(v_i) Z`` for the robots ``idx`` as one (N, b * r) matrix."""
        idx = torch.as_tensor(idx, dtype=torch.long)
        return (self.V[idx].T[:, :, None] * self.Z[:, None, :]).reshape(self.n, -1)

    def gains(self, Y: torch.Tensor, idx, criterion: str, keep: bool = False):
        """Gains of adding each robot of ``idx`` to the set whose ``(G_S + lam I)^-1`` is ``Y``.

        dopt: ``log det(I + Z_i^T Y Z_i)``; aopt: the fall of ``tr Y``,
        ``tr(H_i^-1 P_i^T P_i)`` with ``P_i = Y Z_i``, ``H_i = I + Z_i^T P_i``. Returns
        (gains (b,), and with ``keep`` the list of (P_i, chol H_i)).
        """
        idx = list(idx)
        r, n = self.r, self.n
        out, kept = [], []
        chunk = max(1, _CHUNK_ELEMENTS // (n * r))
        eye = torch.eye(r, dtype=_F64)
        for s in range(0, len(idx), chunk):
            part = idx[s:s + chunk]
            Zc = self.factors(part)  # (N, b r)
            P = (Y @ Zc).reshape(n, len(part), r).permute(1, 0, 2)  # (b, N, r)
            Zb = Zc.reshape(n, len(part), r).permute(1, 0, 2)
            H = eye + Zb.transpose(1, 2) @ P
            H = 0.5 * (H + H.transpose(1, 2))
            R, info = torch.linalg.cholesky_ex(H)
            if bool((info != 0).any()):
                raise FloatingPointError("lost positive definiteness in a rank update; "
                                         "increase lam")
            if criterion == "aopt":
                X = torch.cholesky_solve(P.transpose(1, 2) @ P, R)
                g = X.diagonal(dim1=1, dim2=2).sum(-1)
            else:
                g = 2.0 * R.diagonal(dim1=1, dim2=2).log().sum(-1)
            out.append(g)
            if keep:
                kept.extend(zip(P, R))
        return torch.cat(out), kept

    def singleton_gains(self, lam: float, criterion: str) -> torch.Tensor:
        """Gains of every robot added to the empty set (``Y = I / lam``), in O(N^2 r^2)."""
        n, r = self.n, self.r
        zz = (self.Z[:, :, None] * self.Z[:, None, :]).reshape(n, r * r)
        out = torch.empty(n, dtype=_F64)
        step = max(1, _CHUNK_ELEMENTS // (r * r * 4))
        eye = torch.eye(r, dtype=_F64)
        for s in range(0, n, step):
            Gm = ((self.V[s:s + step] ** 2) @ zz).reshape(-1, r, r)  # Z_i^T Z_i
            H = eye + Gm / lam
            R = torch.linalg.cholesky(0.5 * (H + H.transpose(1, 2)))
            if criterion == "aopt":
                X = torch.cholesky_solve(Gm / lam**2, R)
                out[s:s + step] = X.diagonal(dim1=1, dim2=2).sum(-1)
            else:
                out[s:s + step] = 2.0 * R.diagonal(dim1=1, dim2=2).log().sum(-1)
        return out


def _spectrum_value(ev: torch.Tensor, criterion: str) -> torch.Tensor:
    """Criterion from the ascending eigenvalues (..., N) of ``G_S + lam I``."""
    if criterion == "dopt":
        return ev.log().sum(-1)
    if criterion == "aopt":
        return (1.0 / ev).sum(-1)
    return ev[..., 0]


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
                    fixed: list[int], lazy: bool, refresh: int):
    """Greedy for dopt / aopt on the low-rank factors. Returns (order, history, evaluations)."""
    n = model.n
    Y = torch.eye(n, dtype=_F64) / lam
    S = []
    run = n * math.log(lam) if criterion == "dopt" else n / lam  # value of the empty set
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
            Y = _inverse(model.gram(S) + lam * torch.eye(n, dtype=_F64))
        if criterion == "dopt":
            run = run + gain_of[j]
        else:
            run = run - gain_of[j]
        history.append(run)

    gain_of: dict[int, float] = {}
    if lazy:
        if fixed:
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
        best = int(torch.argmax(g))  # first maximum: lowest label among exact ties
        j = remaining.pop(best)
        gain_of[j] = float(g[best])
        _, kept = model.gains(Y, [j], criterion, keep=True)
        accept(j, *kept[0])
    return S, history, evaluations


def _greedy_incremental(model: _Model, k: int, lam: float, criterion: str, cand: list[int],
                        fixed: list[int]):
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
    Vc = V[idx]  # (n_c, N)
    zz = (Z[:, :, None] * Z[:, None, :]).reshape(n, r * r)
    Mm = ((Vc**2) @ zz).reshape(-1, r, r) / lam  # Z_i^T Z_i / lam
    Q = Mm / lam if criterion == "aopt" else None
    Y = torch.eye(n, dtype=_F64) / lam
    eye = torch.eye(r, dtype=_F64)
    alive = torch.ones(len(cand), dtype=torch.bool)
    pos = {c: q for q, c in enumerate(cand)}
    run = n * math.log(lam) if criterion == "dopt" else n / lam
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
            R, info = torch.linalg.cholesky_ex(0.5 * (H + H.transpose(1, 2)))
            if bool((info[alive] != 0).any()):
                raise FloatingPointError("lost positive definiteness in a rank update; increase lam")
            if criterion == "dopt":
                gains = 2.0 * R.diagonal(dim1=1, dim2=2).log().sum(-1)
            else:
                gains = torch.cholesky_solve(Q, R).diagonal(dim1=1, dim2=2).sum(-1)
            gains = gains.masked_fill(~alive, -math.inf)
            evaluations += int(alive.sum())
            q = int(torch.argmax(gains))  # first maximum: lowest label among exact ties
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
        C = (Vc @ (Z[:, :, None] * P[:, None, :]).reshape(n, r * r)).reshape(-1, r, r)  # Z_i^T P
        X = torch.cholesky_solve(C.transpose(1, 2), Rx)  # H^-1 C_i^T
        if criterion == "aopt":
            YP = Y @ P
            E = (Vc @ (Z[:, :, None] * YP[:, None, :]).reshape(n, r * r)).reshape(-1, r, r)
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


def _eopt_scores(model: _Model, base: torch.Tensor, idx: list[int]) -> torch.Tensor:
    """``lambda_min(base + G_i)`` for each robot of ``idx`` (dense, exact): (b,)."""
    n = model.n
    out = torch.empty(len(idx), dtype=_F64)
    chunk = max(1, _CHUNK_ELEMENTS // (n * n))
    for s in range(0, len(idx), chunk):
        v = model.V[torch.as_tensor(idx[s:s + chunk])]  # (b, N)
        A = base + (v[:, :, None] * v[:, None, :]) * model.K
        out[s:s + chunk] = torch.linalg.eigvalsh(A)[:, 0]
    return out


def _eopt_pick(model: _Model, base: torch.Tensor, idx: list[int], lam: float):
    """Best candidate for eopt: largest lambda_min; near-ties broken by the D-optimal gain."""
    scores = _eopt_scores(model, base, idx)
    top = float(scores.max())
    norm = float(torch.linalg.eigvalsh(base)[-1]) + float(model.K.diagonal().max())
    tol = 16 * model.n * torch.finfo(_F64).eps * norm
    tied = [c for c, s in zip(idx, scores.tolist()) if s >= top - tol]
    if len(tied) > 1 and lam > 0:
        d, _ = model.gains(_inverse(base), tied, "dopt")
        j = tied[int(torch.argmax(d))]
    else:
        j = tied[0]
    return j, float(scores[idx.index(j)])


def _greedy_eopt(model: _Model, k: int, lam: float, cand: list[int], fixed: list[int]):
    n = model.n
    S = list(fixed)
    free = [c for c in cand if c not in set(fixed)]
    eye = lam * torch.eye(n, dtype=_F64)
    history, evaluations = [], 0
    for _ in range(k - len(fixed)):
        base = (model.gram(S) if S else torch.zeros(n, n, dtype=_F64)) + eye
        j, s = _eopt_pick(model, base, free, lam)
        evaluations += len(free)
        free.remove(j)
        S.append(j)
        history.append(s)
    return S, history, evaluations


# ============================================================================ swaps
def _swap_values(model: _Model, S: list[int], i: int, others: list[int], criterion: str,
                 lam: float) -> torch.Tensor:
    """Criterion of ``S - {i} + {j}`` for every ``j`` in ``others`` (float64, (len(others),))."""
    n = model.n
    rest = [s for s in S if s != i]
    base = (model.gram(rest) if rest else torch.zeros(n, n, dtype=_F64)) + lam * torch.eye(n, dtype=_F64)
    if criterion == "eopt":
        return _eopt_scores(model, base, others)
    R, info = torch.linalg.cholesky_ex(base)
    if int(info) != 0:
        raise FloatingPointError("G_S + lam I is not positive definite to rounding; increase lam")
    Y = torch.cholesky_inverse(R)
    g, _ = model.gains(Y, others, criterion)
    if criterion == "dopt":
        return 2.0 * R.diagonal().log().sum() + g
    return Y.diagonal().sum() - g


def _swap_refine(model: _Model, S: list[int], cand: list[int], fixed: list[int], criterion: str,
                 lam: float, max_passes: int):
    """Exchange passes until no single swap improves. Returns (S, value, swaps, passes)."""
    maximise = CRITERIA[criterion]
    S = list(S)
    value = float(model.values(torch.as_tensor([S]), criterion, lam)[0])
    fixed_set = set(fixed)
    swaps = passes = 0
    while passes < max_passes:
        passes += 1
        changed = False
        for pos in range(len(S)):
            i = S[pos]
            if i in fixed_set:
                continue
            inside = set(S)
            others = [c for c in cand if c not in inside]
            if not others:
                return S, value, swaps, passes
            vals = _swap_values(model, S, i, others, criterion, lam)
            b = int(torch.argmax(vals) if maximise else torch.argmin(vals))
            tol = 1e-12 * max(1.0, abs(value))
            if (float(vals[b]) - value if maximise else value - float(vals[b])) <= tol:
                continue
            trial = S[:pos] + [others[b]] + S[pos + 1:]
            exact = float(model.values(torch.as_tensor([trial]), criterion, lam)[0])
            if (exact - value if maximise else value - exact) > tol:
                S, value = trial, exact
                swaps += 1
                changed = True
        if not changed:
            break
    return S, value, swaps, passes


# ============================================================================ baselines
def _spread(net: Network, k: int, cand: list[int], fixed: list[int], iters: int = 20) -> list[int]:
    free = [c for c in cand if c not in set(fixed)]
    m = k - len(fixed)
    if m == 0:
        return list(fixed)
    if net.kind in ("chain", "ring"):
        # evenly along the labels of the free candidates (centred in each of m equal runs)
        pos = np.floor((np.arange(m) + 0.5) * len(free) / m).astype(int)
        return list(fixed) + [free[p] for p in pos]
    X = net.positions.numpy()
    C = X[cand]
    chosen = list(fixed)
    if not chosen:
        chosen = [free[int(np.argmin(((X[free] - X.mean(0)) ** 2).sum(1)))]]
    d = np.min(((X[free][:, None] - X[chosen][None]) ** 2).sum(-1), axis=1)
    while len(chosen) < k:
        j = free[int(np.argmax(d))]
        chosen.append(j)
        d = np.minimum(d, ((X[free] - X[j]) ** 2).sum(1))
    # Lloyd: each free chosen robot moves to the candidate nearest its Voronoi cell's centroid
    nf = len(fixed)
    for _ in range(iters):
        owner = np.argmin(((C[:, None] - X[chosen][None]) ** 2).sum(-1), axis=1)
        new = list(chosen)
        taken = set(chosen[:nf])
        for q in range(nf, len(chosen)):
            cell = C[owner == q]
            target = cell.mean(0) if len(cell) else X[chosen[q]]
            order = np.argsort(((X[free] - target) ** 2).sum(1), kind="stable")
            for o in order:
                if free[o] not in taken:
                    new[q] = free[o]
                    taken.add(free[o])
                    break
        if new == chosen:
            break
        chosen = new
    return chosen


# ============================================================================ public API
def placement_criterion(net: Network, accessible, criterion: str = "dopt", T: float = 50.0,
                        rate: float = 10.0, lam: float = 1e-6) -> torch.Tensor:
    """The criterion of SPEC §8 on one set (k,) or a batch of sets (B, k) of accessible robots.

    Exact and dense (float64, the untruncated time kernel): ``log det(G_S + lam I)``,
    ``tr (G_S + lam I)^-1`` (1/s), ``lambda_min(G_S + lam I)`` (s) with the sampled Gramian of
    SPEC §3, or ``tr W_O(S)`` (s), the continuous Gramian of SPEC §4. Returns a 0-d tensor
    for one set, (B,) for a batch. ``O(B N^3)``: moderate N.
    """
    if not isinstance(net, Network):
        raise TypeError(f"net must be a torchfield Network, got {type(net).__name__}")
    criterion = _check_criterion(criterion)
    T, rate = _check_positive(T, "horizon T (s)"), _check_positive(rate, "sample rate (Hz)")
    lam = _check_lam(lam, criterion)
    t = torch.as_tensor(accessible)
    single = t.dim() == 1
    sets = t.reshape(1, -1) if single else t
    if sets.dim() != 2 or sets.shape[1] < 1:
        raise ValueError(f"accessible must be (k,) or (B, k) robot indices, got shape {tuple(t.shape)}")
    for row in sets:
        _index_list(row, net.n, "accessible")
    sets = sets.long()
    if criterion == "trace":
        out = gramian_diagonal(net, T)[sets].sum(-1)
    else:
        M, h = _samples(T, rate)
        lamv, V = _modal_bases([net])
        K = sampled_kernel(lamv[0], lamv[0], M, h)
        model = object.__new__(_Model)
        model.n, model.lam, model.V, model.K = net.n, lamv[0], V[0], K
        out = model.values(sets, criterion, lam)
    return out[0] if single else out


def _check_criterion(criterion) -> str:
    if not isinstance(criterion, str) or criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; choose from {sorted(CRITERIA)}")
    return criterion


def place_sensors(net, k: int, criterion: str = "dopt", T: float = 50.0, rate: float = 10.0,
                  lam: float = 1e-6, method: str = "greedy", refine: str | None = "auto",
                  candidates=None, fixed=None, seed: int | None = None, lazy: bool | None = None,
                  max_passes: int = 50, restarts: int = 0, rank_rtol: float = 1e-15,
                  refresh: int = 0):
    """Choose ``k`` accessible robots that optimise ``criterion`` (SPEC §8).

    Parameters
    ----------
    net : Network, or a list of networks with the same N (a topology batch: one result each;
        their eigendecompositions and time kernels are computed together).
    k : number of robots to read, ``1 <= k <= len(candidates)`` (``fixed`` counts in k).
    criterion : ``"dopt"`` (default), ``"aopt"``, ``"eopt"`` (sampled Gramian G of SPEC §3) or
        ``"trace"`` (continuous W_O of SPEC §4). See the module docstring.
    T, rate : horizon (s) and sample rate (Hz): samples ``t_m = m / rate``, ``m = 0..round(T rate)``.
    lam : Tikhonov weight (>= 0, finite; > 0 for dopt and aopt).
    method : ``"greedy"`` (default), or a baseline ``"first"``, ``"random"``, ``"spread"``.
    refine : ``"swap"`` (exchange passes to a local optimum), ``None``, or ``"auto"`` (default):
        swap after the greedy, nothing after a baseline. ``trace`` is never refined (top-k is
        already optimal).
    candidates : robots that may be chosen (default: all); ``fixed``: robots that are always
        read (must be candidates; counted in k).
    seed : seed of ``method="random"`` (default: drawn from torch's global generator).
    lazy : lazy greedy (a priority queue of stale gains) instead of the default, which keeps
        every gain current by rank-r updates. Exact for dopt (submodular); for aopt a heuristic.
        Not used by eopt and trace.
    max_passes : most exchange passes of the swap refinement.
    restarts : with swap refinement, also run it from this many random sets (seeded by
        ``seed``, default 0) and keep the best local optimum (``info["starts"]``: the value
        each start reached, the greedy's first).
    rank_rtol : eigenvalues of the time kernel K below ``rank_rtol * max`` are dropped.
    refresh : recompute ``(G_S + lam I)^-1`` exactly every ``refresh`` greedy steps (0: never;
        the Woodbury updates are kept symmetric, and ``value`` is exact regardless).

    Returns
    -------
    :class:`Placement` (a list of them for a list of networks).

    Raises
    ------
    TypeError / ValueError naming the argument for bad input (k, candidates, fixed,
    criterion, method, refine, lam, T, rate).
    """
    nets, batched = _check_networks(net)
    n = nets[0].n
    criterion = _check_criterion(criterion)
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {list(METHODS)}")
    if refine not in (None, "swap", "auto"):
        raise ValueError(f"unknown refine {refine!r}; choose from 'swap', None or 'auto'")
    T, rate = _check_positive(T, "horizon T (s)"), _check_positive(rate, "sample rate (Hz)")
    lam = _check_lam(lam, criterion)
    k = _check_k(k, n)
    from .memory import check_placement_memory

    check_placement_memory(nets, criterion, candidates)  # before the candidate list and V, K
    cand = list(range(n)) if candidates is None else _index_list(candidates, n, "candidates")
    if not cand:
        raise ValueError("candidates is empty: give at least k robots")
    if k > len(cand):
        raise ValueError(f"k={k} exceeds the number of candidates ({len(cand)})")
    fixed = [] if fixed is None else _index_list(fixed, n, "fixed")
    if len(fixed) > k:
        raise ValueError(f"fixed has {len(fixed)} robots, more than k={k}")
    missing = sorted(set(fixed) - set(cand))
    if missing:
        raise ValueError(f"fixed robots {missing[:10]} are not among the candidates")
    if isinstance(max_passes, bool) or not isinstance(max_passes, int) or max_passes < 0:
        raise ValueError(f"max_passes must be an integer >= 0, got {max_passes!r}")
    if not (isinstance(rank_rtol, float) and 0 <= rank_rtol < 1e-6):
        raise ValueError(f"rank_rtol must be a float in [0, 1e-6), got {rank_rtol!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ValueError(f"restarts must be an integer >= 0, got {restarts!r}")
    if isinstance(refresh, bool) or not isinstance(refresh, int) or refresh < 0:
        raise ValueError(f"refresh must be an integer >= 0, got {refresh!r}")
    if lazy is None:
        lazy = False
    cand = sorted(cand)
    do_swap = (refine == "swap" or (refine == "auto" and method == "greedy")) and criterion != "trace"
    refine_name = "swap" if do_swap else None

    t0 = time.perf_counter()
    M, h = _samples(T, rate)
    need_model = criterion != "trace"
    if need_model:
        lamv, V = _modal_bases(nets)
        K = sampled_kernel(lamv, lamv, M, h)  # (G, N, N)
    if method == "random":
        gen = torch.Generator()
        gen.manual_seed(int(seed) if seed is not None else int(torch.randint(0, 2**62, (1,))))
    results = []
    for g, nt in enumerate(nets):
        model = _Model(lamv[g], V[g], K[g], rank_rtol) if need_model else None
        history, evaluations = [], 0
        if method == "greedy" and criterion == "trace":
            d = gramian_diagonal(nt, T)
            free = torch.as_tensor([c for c in cand if c not in set(fixed)], dtype=torch.long)
            top = free[torch.argsort(-d[free], stable=True)[: k - len(fixed)]].tolist()
            order = list(fixed) + top
            base = float(d[torch.as_tensor(fixed, dtype=torch.long)].sum()) if fixed else 0.0
            history = (base + d[torch.as_tensor(top, dtype=torch.long)].cumsum(0)).tolist()
            evaluations = len(free)
        elif method == "greedy" and criterion == "eopt":
            order, history, evaluations = _greedy_eopt(model, k, lam, cand, fixed)
        elif method == "greedy" and not lazy and not refresh:
            order, history, evaluations = _greedy_incremental(model, k, lam, criterion, cand, fixed)
        elif method == "greedy":
            order, history, evaluations = _greedy_lowrank(model, k, lam, criterion, cand, fixed,
                                                          lazy, refresh)
        elif method == "first":
            order = list(fixed) + [c for c in cand if c not in set(fixed)][: k - len(fixed)]
        elif method == "random":
            free = [c for c in cand if c not in set(fixed)]
            pick = torch.randperm(len(free), generator=gen)[: k - len(fixed)].tolist()
            order = list(fixed) + [free[p] for p in pick]
        else:
            order = _spread(nt, k, cand, fixed)
        swaps = passes = 0
        starts = []
        if do_swap:
            new, value, swaps, passes = _swap_refine(model, order, cand, fixed, criterion, lam,
                                                     max_passes)
            order = new
            starts.append(value)
            if restarts:
                rgen = torch.Generator().manual_seed(0 if seed is None else int(seed))
                free = [c for c in cand if c not in set(fixed)]
                better = max if CRITERIA[criterion] else min
                for _ in range(restarts):
                    pick = torch.randperm(len(free), generator=rgen)[: k - len(fixed)].tolist()
                    o2, v2, s2, p2 = _swap_refine(model, list(fixed) + [free[p] for p in pick], cand,
                                                  fixed, criterion, lam, max_passes)
                    starts.append(v2)
                    swaps, passes = swaps + s2, passes + p2
                    if better(v2, value) == v2 and v2 != value:
                        order, value = o2, v2
        elif criterion == "trace":
            value = float(gramian_diagonal(nt, T)[torch.as_tensor(order)].sum())
        else:
            value = float(model.values(torch.as_tensor([order]), criterion, lam)[0])
        acc = torch.sort(torch.as_tensor(order, dtype=torch.long)).values
        t1 = time.perf_counter()
        results.append(Placement(
            accessible=acc, value=value, criterion=criterion, method=method, refine=refine_name,
            order=torch.as_tensor(order, dtype=torch.long),
            history=torch.as_tensor(history, dtype=_F64), seconds=t1 - t0, swaps=swaps,
            passes=passes, evaluations=evaluations, rank=model.r if model else 0,
            truncation=model.truncation if model else 0.0, lam=lam, T=T, rate=rate,
            network=nt.name, info={"starts": starts} if starts else {}))
        t0 = t1
    return results if batched else results[0]
