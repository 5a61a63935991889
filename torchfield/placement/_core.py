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

Certificates (``bound=``): every result carries ``bound`` and ``gap = |bound - value|`` from the
convex relaxation of :mod:`torchfield.placement.relaxation` (Joshi & Boyd 2009), rigorous
whenever its solver stops; ``method="relaxation"`` rounds the relaxed weights to the k largest.
Constraints (``cost``/``budget``, ``min_distance``, ``regions``) are validated and checked for
feasibility before any search (:mod:`torchfield.placement.constraints`); the greedy adds only
robots after which they can still be met, and the swaps keep them. ``sigma``/``prior_std``
place by the Bayesian criteria of SPEC §7 (``lam = sigma^2 h / prior_std^2``); with
``prior_length`` (a squared-exponential prior on the positions) or ``prior_cov`` the white prior
becomes a prior covariance ``C`` and ``lam I`` the matrix ``Lam = sigma^2 h C^-1`` everywhere
(SPEC §8, smooth priors; :mod:`torchfield.placement.priors`): the greedy starts from
``Y = C / (sigma^2 h)`` and every candidate's gain matrices are formed once (``O(N^3 r)``).
``restarts="auto"`` (default) runs 10 random restarts of the swap search for N <= 64.

On grids and chains with N >= 200 the greedy's products with V are fast transforms (two small
Kronecker factors; a DCT), so a step costs ``O(N^2 r)`` (the Woodbury update of Y) rather than
``O(N^2 r^2)``, and K's factor comes from a thin SVD of the (N, M+1) sample matrix.

Baselines (``method=``): ``"first"`` (the paper's labels ``0..k-1``; with ``candidates``,
the lowest labels among them), ``"random"`` (uniform, seeded), ``"spread"``: chains and
rings evenly along the labels (every ``N/k``-th robot, centred); every other network a
well-spread set in the plane: farthest-point sampling on ``positions`` (from the robot
nearest the centroid, or from ``fixed``) followed by Lloyd iterations that move each chosen
robot to the candidate nearest the centroid of its Voronoi cell.
"""

from __future__ import annotations

import functools
import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..networks import Network
from ..normal.kernel import sampled_kernel
from ..observability import gramian_diagonal
from .models import (
    _CHUNK_ELEMENTS,
    _FAST_V_MIN,
    _FactorModel,
    _modal_bases,
    _Model,
    _RobotGrams,
    check_reception,
    criterion_values,
    modal_set_grams,
)
from .priors import (
    _check_cov,
    _Prior,
    _reg,
    _reg_inv,
    _reg_logdet,
    _reg_min,
    _reg_trace_inv,
    prior_covariance,
)
from .priors import _positive as _check_positive

__all__ = ["CRITERIA", "METHODS", "Placement", "place_sensors", "placement_criterion"]

_F64 = torch.float64

#: The criteria of SPEC §8 and whether larger is better.
CRITERIA = {"dopt": True, "aopt": False, "eopt": True, "trace": True}

#: Selection methods: the greedy, the rounded convex relaxation and three baselines.
METHODS = ("greedy", "relaxation", "first", "random", "spread")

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
        the greedy. For a schedule or a mask (the per-robot model) r is the largest rank kept
        of a robot's Gramian and ``truncation`` bounds each ``G_i``'s error (with eigh's
        backward error), so a k-set's ``G_S`` is within ``k * truncation``.
    lam, T, rate : the problem's Tikhonov weight, horizon (s) and sample rate (Hz); ``lam`` is
        ``nan`` with a smooth prior (``prior_length`` / ``prior_cov``: the weight is the matrix
        ``Lam = sigma^2 h C^-1``, SPEC §8).
    network : the network's name.
    bound : the certificate (same units as ``value``; SPEC §8): for dopt an upper bound on the
        best ``log det`` over every admissible k-set, for aopt a lower bound on the best trace
        of the inverse, for eopt an upper bound on the best ``lambda_min``, for trace the best
        trace; from the convex relaxation (:mod:`torchfield.placement.relaxation`), rigorous
        whenever its solver stops. ``nan`` where not computed, with the reason in
        ``info["bound_reason"]``.
    gap : ``|bound - value|`` (``nan`` without a bound): how far ``value`` can at most be from the
        best k-set. Zero only where the relaxation is tight; a positive gap does not mean the
        placement is not optimal.
    info : ``starts`` (value reached by each swap search), ``relaxation`` (the
        :class:`~torchfield.placement.Relaxation`), ``relaxed`` (its value), ``bound_seconds``,
        ``bound_iterations``, ``bound_converged``, ``bound_reason``, ``bayesian`` (sigma,
        prior_std, ``s2 = sigma^2 h``, ``prior``: ``"white"``, ``"squared-exponential"`` (with
        ``prior_length``) or ``"covariance"``), ``constraints`` (those applied), ``model``
        (``"modal"``, or ``"per-robot"`` for a schedule or a mask, SPEC §9), ``loss``.

    Examples
    --------
    >>> import torchfield as tf
    >>> p = tf.place_sensors(tf.chain(10), 2, T=5.0, method="first")
    >>> p.accessible.tolist(), p.method, p.refine, p.criterion
    ([0, 1], 'first', None, 'dopt')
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
    bound: float = math.nan
    gap: float = math.nan
    info: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        return int(self.accessible.numel())


# ============================================================================ validation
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


def _check_networks(net) -> tuple[list, bool]:
    from ..schedule import Schedule

    if isinstance(net, (Network, Schedule)):
        return [net], False
    if isinstance(net, (list, tuple)):
        if not net:
            raise ValueError("net is an empty list: give at least one network")
        bad = [type(x).__name__ for x in net if not isinstance(x, Network)]
        if bad:
            raise TypeError(f"net must be a torchfield Network, a Schedule (tf.switching) or a "
                            f"list of Networks, got {bad[0]} in the list")
        if len({x.n for x in net}) > 1:
            raise ValueError(f"a topology batch needs networks of the same N, got "
                             f"{sorted({x.n for x in net})}")
        return list(net), True
    raise TypeError(f"net must be a torchfield Network, a Schedule (tf.switching) or a list of "
                    f"Networks, got {type(net).__name__}")


def _check_swarm(nets: list, criterion: str, mask, loss, M: int):
    """``(scale, reception, per_robot)`` of a lossy or switching swarm (SPEC §9): ``scale = 1 -
    loss`` (i.i.d. loss: the expected Gramian), ``reception`` the checked (M+1, N) mask or
    None, ``per_robot`` whether each robot needs its own Gramian (a schedule or a mask)."""
    from ..schedule import Schedule

    scale = 1.0
    if loss is not None:
        if isinstance(loss, bool) or not isinstance(loss, (int, float, np.integer, np.floating)):
            raise TypeError(f"loss must be a number in [0, 1), got {loss!r}")
        if not 0.0 <= float(loss) < 1.0:
            raise ValueError(f"loss must be in [0, 1) (the fraction of samples lost), got {loss}")
        scale = 1.0 - float(loss)
    schedule = isinstance(nets[0], Schedule)
    reception = None if mask is None else check_reception(mask, M, nets[0].n)
    per_robot = schedule or reception is not None
    if criterion == "trace" and (per_robot or loss is not None):
        raise ValueError("criterion 'trace' is the continuous Gramian of one fixed network with "
                         "every sample; with a schedule, a mask or loss use 'dopt', 'aopt' or "
                         "'eopt' (the sampled Gramian of the samples received, SPEC §9)")
    if per_robot and len(nets) > 1:
        raise ValueError("mask= applies to one network or schedule, not to a topology batch: "
                         "place on each network in turn")
    return scale, reception, per_robot


def _plane(net):
    """The network whose positions and hops the constraints and priors use: a schedule's union
    graph (positions at t = 0, a hop wherever some interval has a link)."""
    return net.union() if hasattr(net, "union") else net


def _samples(T: float, rate: float) -> tuple[int, float]:
    M = round(T * rate)
    if M < 1:
        raise ValueError(f"T * rate must give at least 2 samples (M = round(T * rate) >= 1), got "
                         f"T={T}, rate={rate}")
    return M, 1.0 / rate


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


# ============================================================================ swaps
def _swap_values(model: _Model, S: list[int], i: int, others: list[int], criterion: str,
                 lam: float) -> torch.Tensor:
    """Criterion of ``S - {i} + {j}`` for every ``j`` in ``others`` (float64, (len(others),))."""
    n = model.n
    rest = [s for s in S if s != i]
    base = (model.gram(rest) if rest else torch.zeros(n, n, dtype=_F64)) + _reg(lam, n)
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
                 lam: float, max_passes: int, cons=None):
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
            if cons is not None and cons.active:
                ok = cons.swap_mask(S, i, others)
                others = [c for c, o in zip(others, ok.tolist()) if o]
                if not others:
                    continue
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
#: Problems up to this many robots run on one intra-op thread: their products are tiny, and on
#: a loaded machine thread hand-offs cost more than they save (measured 15x on grid(4x4)).
_ONE_THREAD_N = 256


def _one_thread_for_small(fn):
    import functools

    @functools.wraps(fn)
    def wrapper(net, *args, **kwargs):
        first = net[0] if isinstance(net, (list, tuple)) and net else net
        small = isinstance(getattr(first, "n", None), int) and first.n <= _ONE_THREAD_N
        before = torch.get_num_threads()
        if not small or before == 1:
            return fn(net, *args, **kwargs)
        torch.set_num_threads(1)
        try:
            return fn(net, *args, **kwargs)
        finally:
            torch.set_num_threads(before)

    return wrapper


def _check_bayes(sigma, prior_std, lam, criterion: str, h: float, prior_length=None,
                 prior_cov=None, n: int = 0):
    """``(lam, s2, prior)``: with ``sigma`` the noise variance per unit weight ``s2 = sigma^2 h``
    and either the white Bayesian weight ``lam = s2 / prior_std^2`` (SPEC §7; ``prior`` None) or,
    with ``prior_length`` / ``prior_cov``, ``lam`` None and ``prior`` the checked specification
    of the prior covariance (SPEC §8, smooth priors; built per network by :func:`_make_prior`).
    Without ``sigma``: ``(lam or 1e-6, None, None)``."""
    smooth = prior_length is not None or prior_cov is not None
    if sigma is None:
        if smooth or prior_std is not None:
            given = [name for name, v in (("prior_std", prior_std), ("prior_length", prior_length),
                                          ("prior_cov", prior_cov)) if v is not None]
            raise ValueError(f"{' and '.join(given)} need{'s' if len(given) == 1 else ''} sigma= "
                             "(the noise standard deviation per sample): a prior only enters the "
                             "Bayesian criteria (SPEC §7, §8)")
        return (1e-6 if lam is None else lam), None, None
    if criterion == "trace":
        raise ValueError("sigma= applies to the sampled-Gramian criteria 'dopt', 'aopt', 'eopt'; "
                         "'trace' (the continuous Gramian) has no noise model")
    if lam is not None:
        raise ValueError("give either lam or sigma (with prior_std), not both: with noise the "
                         "weight is lam = sigma^2 h / prior_std^2 (SPEC §7)")
    sigma = _check_positive(sigma, "noise level sigma")
    s2 = sigma**2 * h
    if prior_cov is not None:
        if prior_length is not None:
            raise ValueError("give either prior_length (the squared-exponential prior) or "
                             "prior_cov (a covariance matrix), not both")
        if prior_std is not None:
            raise ValueError("prior_std must not be given with prior_cov: the covariance "
                             "already carries the field's scale")
        return None, s2, {"kind": "covariance", "C": _check_cov(prior_cov, n)}
    prior_std = _check_positive(1.0 if prior_std is None else prior_std,
                                "prior standard deviation prior_std")
    if prior_length is not None:
        length = _check_positive(prior_length, "prior correlation length prior_length")
        return None, s2, {"kind": "squared-exponential", "length": length, "std": prior_std}
    return s2 / prior_std**2, s2, None


def _make_prior(prior: dict, s2: float, net: Network, V: torch.Tensor) -> _Prior:
    """The prior precision ``Lam = s2 C^-1`` of one network in its modal coordinates."""
    if prior["kind"] == "covariance":
        C, info = prior["C"], {"prior": "covariance"}
    else:
        C = prior_covariance(net, prior["length"], prior["std"])
        info = {"prior": "squared-exponential", "prior_length": prior["length"],
                "prior_std": prior["std"]}
    return _Prior(C, s2, V, info)


def _bayes_value(v, criterion: str, s2, n: int):
    """Criterion of ``G/s2 + I/prior_std^2`` from that of ``G + lam I`` (same set, SPEC §7)."""
    if s2 is None:
        return v
    if criterion == "dopt":
        return v - n * math.log(s2)
    if criterion == "aopt":
        return v * s2
    return v / s2


@_one_thread_for_small
def placement_criterion(net: Network, accessible, criterion: str = "dopt", T: float = 50.0,
                        rate: float = 10.0, lam: float | None = None, sigma: float | None = None,
                        prior_std: float | None = None, prior_length: float | None = None,
                        prior_cov=None, mask=None, loss: float | None = None) -> torch.Tensor:
    """The criterion of SPEC §8 on one set (k,) or a batch of sets (B, k) of accessible robots.

    Exact and dense (float64, the untruncated time kernel): ``log det(G_S + lam I)``,
    ``tr (G_S + lam I)^-1`` (1/s), ``lambda_min(G_S + lam I)`` (s) with the sampled Gramian of
    SPEC §3, or ``tr W_O(S)`` (s), the continuous Gramian of SPEC §4. ``lam`` defaults to 1e-6.
    With ``sigma`` (noise std per sample, field units) the Bayesian forms of SPEC §7 with prior
    std ``prior_std``: ``log det(G_S / s2 + I / prior_std^2)``, the total posterior variance
    ``tr (G_S / s2 + I / prior_std^2)^-1`` (field units squared), ``lambda_min`` of it;
    ``s2 = sigma^2 / rate``. With ``prior_length`` or ``prior_cov`` the prior covariance ``C``
    replaces ``prior_std^2 I`` (SPEC §8, smooth priors): ``log det(G_S / s2 + C^-1)``,
    ``tr (G_S / s2 + C^-1)^-1`` (the expected squared error of the posterior mean), and
    ``lambda_min(G_S / s2 + C^-1)``. Returns a 0-d tensor for one set, (B,) for a batch.
    ``O(B N^3)`` time, ``~4 N^2`` float64 memory, checked before anything is built
    (:class:`~torchfield.memory.MemoryLimitError` with the byte estimate).

    Parameters
    ----------
    net : Network or Schedule
        The communication network, or links that switch (:func:`~torchfield.switching`).
    accessible : index list (k,) or (B, k)
        One set of accessible robots, or a batch of sets of the same size.
    criterion : str
        ``"dopt"`` (default), ``"aopt"``, ``"eopt"`` or ``"trace"``.
    T, rate : float
        Horizon (s) and sample rate (Hz).
    lam : float, optional
        Tikhonov weight (default 1e-6); not with ``sigma``.
    sigma : float, optional
        Noise standard deviation per sample (field units): the Bayesian forms.
    prior_std : float, optional
        Prior standard deviation of the field (field units, default 1); needs ``sigma``.
    prior_length : float, optional
        With ``sigma``: the squared-exponential prior of correlation length ``prior_length``
        (position units) and standard deviation ``prior_std``
        (:func:`~torchfield.placement.prior_covariance`).
    prior_cov : (N, N) array, optional
        With ``sigma``: the prior covariance itself (symmetric positive definite, field units
        squared); not with ``prior_std`` or ``prior_length``.
    mask : (M+1, N) bool, optional
        The samples each robot's link would deliver (True = received, SPEC §9): a set's
        Gramian sums its robots' received samples only.
    loss : float, optional
        Fraction of samples lost i.i.d.: the criterion of the expected Gramian
        ``(1 - loss) G_S`` (SPEC §9).

    Returns
    -------
    Tensor
        float64, 0-d for one set, (B,) for a batch.

    Raises
    ------
    TypeError
        If an argument has the wrong type (e.g. ``net`` not a :class:`~torchfield.Network`).
    ValueError
        On bad input (criterion, robots, lam, T, rate, sigma, the prior; ``lam`` and ``sigma``
        together; a prior without ``sigma``).
    MemoryLimitError
        If the dense model would not fit in memory.

    Examples
    --------
    >>> import torchfield as tf
    >>> crit = tf.placement_criterion(tf.chain(10), [[0, 9], [3, 6]], T=5.0)
    >>> crit.shape, [round(v, 1) for v in crit.tolist()]
    (torch.Size([2]), [-54.6, -54.2])
    """
    from ..schedule import Schedule

    if not isinstance(net, (Network, Schedule)):
        raise TypeError(f"net must be a torchfield Network or a Schedule (tf.switching), got "
                        f"{type(net).__name__}")
    criterion = _check_criterion(criterion)
    T, rate = _check_positive(T, "horizon T (s)"), _check_positive(rate, "sample rate (Hz)")
    lam, s2, prior = _check_bayes(sigma, prior_std, lam, criterion, 1.0 / rate, prior_length,
                                  prior_cov, net.n)
    if prior is None:
        lam = _check_lam(lam, criterion)
    M, h = _samples(T, rate)
    scale, reception, per_robot = _check_swarm([net], criterion, mask, loss, M)
    from ..memory import check_placement_memory

    check_placement_memory([net], criterion, candidates=(),  # before V and K
                           samples=M + 1 if per_robot else None)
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
        if per_robot:  # every robot's exact Gramian from its own series
            set_grams, basis = _RobotGrams(net, M, h, reception, scale).set_grams, None
        else:
            lamv, V = _modal_bases([net])
            basis = V[0]
            set_grams = functools.partial(modal_set_grams, basis,
                                          sampled_kernel(lamv[0], lamv[0], M, h) * scale)
        if prior is not None:
            lam = _make_prior(prior, s2, _plane(net),
                              torch.eye(net.n, dtype=_F64) if basis is None else basis)
        out = _bayes_value(criterion_values(set_grams, sets, net.n, criterion, lam), criterion,
                           s2, net.n)
    return out[0] if single else out


def _check_criterion(criterion) -> str:
    if not isinstance(criterion, str) or criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; choose from {sorted(CRITERIA)}")
    return criterion


#: ``bound="auto"`` computes the relaxation bound up to these N (dopt/aopt, eopt).
_AUTO_BOUND_N = {"dopt": 1000, "aopt": 1000, "eopt": 400}
#: ``restarts="auto"``: this many random restarts of the swap search up to :data:`_AUTO_RESTART_N`.
_AUTO_RESTARTS, _AUTO_RESTART_N = 10, 64


@_one_thread_for_small
def place_sensors(net, k: int, criterion: str = "dopt", T: float = 50.0, rate: float = 10.0,
                  lam: float | None = None, method: str = "greedy", refine: str | None = "auto",
                  candidates=None, fixed=None, seed: int | None = None, lazy: bool | None = None,
                  max_passes: int = 50, restarts="auto", rank_rtol: float = 1e-15,
                  refresh: int = 0, bound="auto", bound_options: dict | None = None,
                  sigma: float | None = None, prior_std: float | None = None,
                  prior_length: float | None = None, prior_cov=None, cost=None, budget=None,
                  min_distance=None, distance: str = "euclidean", regions=None, mask=None,
                  loss: float | None = None):
    """Choose ``k`` accessible robots that optimise ``criterion`` (SPEC §8), with a certificate.

    Parameters
    ----------
    net : Network, a list of networks with the same N (a topology batch: one result each;
        their eigendecompositions and time kernels are computed together), or a
        :class:`~torchfield.schedule.Schedule` (switching links, SPEC §9).
    k : number of robots to read, ``1 <= k <= len(candidates)`` (``fixed`` counts in k).
    criterion : ``"dopt"`` (default), ``"aopt"``, ``"eopt"`` (sampled Gramian G of SPEC §3) or
        ``"trace"`` (continuous W_O of SPEC §4). See the module docstring.
    T, rate : horizon (s) and sample rate (Hz): samples ``t_m = m / rate``, ``m = 0..round(T rate)``.
    lam : Tikhonov weight (>= 0, finite; > 0 for dopt and aopt); default 1e-6, or with ``sigma``
        the Bayesian ``sigma^2 h / prior_std^2`` (then ``lam`` must not be given).
    method : ``"greedy"`` (default), ``"relaxation"`` (the relaxed weights rounded to the k
        largest, Joshi & Boyd 2009), or a baseline ``"first"``, ``"random"``, ``"spread"``.
    refine : ``"swap"`` (exchange passes to a local optimum), ``None``, or ``"auto"`` (default):
        swap after the greedy and the relaxation, nothing after a baseline. ``trace`` is never
        refined without constraints (top-k is already optimal).
    candidates : robots that may be chosen (default: all); ``fixed``: robots that are always
        read (must be candidates; counted in k).
    seed : seed of ``method="random"`` and of the restarts (default: drawn / 0).
    lazy : lazy greedy (a priority queue of stale gains) instead of the default, which keeps
        every gain current by rank-r updates. Exact for dopt (submodular); for aopt a heuristic.
        Not used by eopt and trace, nor with constraints.
    max_passes : most exchange passes of the swap refinement.
    restarts : with swap refinement, also run it from this many random (feasible) sets, seeded
        by ``seed``, and keep the best local optimum (``info["starts"]``: the value each start
        reached, the first search's first). ``"auto"`` (default): 10 for N <= 64, else 0.
    rank_rtol : eigenvalues of the time kernel K below ``rank_rtol * max`` are dropped.
    refresh : recompute ``(G_S + lam I)^-1`` exactly every ``refresh`` greedy steps (0: never;
        the Woodbury updates are kept symmetric, and ``value`` is exact regardless).
    bound : compute the certificate (``Placement.bound``, ``.gap``) from the convex relaxation:
        ``True``, ``False``, or ``"auto"`` (default: for N <= 1000 for dopt/aopt, N <= 400 for
        eopt; ``trace`` always). ``bound_options``: ``max_iter`` (200), ``tol`` (1e-6),
        ``time_limit`` (300 s with ``bound=True``, 60 s with ``"auto"``) of the relaxation
        solver; the bound is rigorous however it stops.
    sigma, prior_std : noise standard deviation per sample and prior standard deviation of the
        field (both in field units; ``prior_std`` default 1, and only with ``sigma``): place by
        the Bayesian criteria of SPEC §7 on the posterior precision
        ``G_S / (sigma^2 h) + I / prior_std^2`` (``h = 1/rate``): ``value`` and ``bound`` are
        then ``log det`` of it (dopt), the total posterior variance (aopt, field units squared)
        or its smallest eigenvalue (eopt). Reconstruct with ``lam = sigma^2 h / prior_std^2``.
    prior_length : with ``sigma``, a smooth prior instead of the white one (SPEC §8, smooth
        priors): the squared-exponential covariance ``C`` of correlation length
        ``prior_length`` (the units of ``net.positions``, the unit square) and standard
        deviation ``prior_std`` (:func:`~torchfield.placement.prior_covariance`); the posterior
        precision is ``G_S / (sigma^2 h) + C^-1``. With ``criterion="aopt"`` the value is the
        expected squared error ``E ||x_hat - x0||^2`` of the posterior mean ``x_hat`` with that
        prior, which is the reconstruction to use (docs/placement.md). ``lam`` is then ``nan``.
    prior_cov : with ``sigma``, the prior covariance ``C`` itself, (N, N) symmetric positive
        definite in field units squared (shared by a topology batch); not with ``prior_std``
        or ``prior_length``.
    cost, budget : cost per robot (N,), >= 0, and the most the chosen set may cost (fixed
        included; without ``cost`` each robot costs 1).
    min_distance, distance : every two chosen robots at least this far apart, Euclidean in the
        unit square (``distance="euclidean"``) or in graph hops (``"hops"``).
    regions : ``[(robots, count), ...]``, disjoint; exactly ``count`` chosen in each.
    mask : (M+1, N) bool, the samples each robot's link would deliver (True = received; e.g. a
        battery that dies at ``t_j``): robot i's Gramian sums only its received samples
        (SPEC §9). With a schedule or a mask every robot's Gramian comes from its own series
        (:mod:`torchfield.placement.models`, ``O(N^4)``: N up to a few hundred).
    loss : fraction of samples lost at random, i.i.d. (SPEC §9): placement on the expected
        Gramian ``E[G_S] = (1 - loss) G_S`` (with ``mask``, of the received samples). For D
        (A) this maximises an upper (minimises a lower) bound on the expected criterion
        (Jensen: ``log det`` concave, ``tr (.)^-1`` convex in G).

    With a schedule, ``min_distance`` and ``prior_length`` use the positions at t = 0 and
    ``distance="hops"`` the union graph's hops.

    Returns
    -------
    :class:`Placement` (a list of them for a list of networks).

    Raises
    ------
    TypeError / ValueError naming the argument for bad input (k, candidates, fixed,
    criterion, method, refine, lam, T, rate, sigma, prior_std, prior_length, prior_cov, the
    constraints);
    :class:`~torchfield.placement.InfeasibleConstraintError` (a ValueError) when no k-set meets
    a constraint, before any search; :class:`~torchfield.memory.MemoryLimitError` when the
    dense model cannot fit.

    Examples
    --------
    >>> import torchfield as tf
    >>> p = tf.place_sensors(tf.chain(10), 2, T=5.0)
    >>> p.accessible.tolist(), p.k, round(p.value, 2), bool(p.gap >= 0)
    ([3, 6], 2, -54.2, True)
    """
    from .constraints import Constraints
    from .relaxation import _poly_from, _relax

    nets, batched = _check_networks(net)
    n = nets[0].n
    criterion = _check_criterion(criterion)
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {list(METHODS)}")
    if method == "relaxation" and criterion == "trace":
        raise ValueError("method='relaxation' needs a sampled-Gramian criterion ('dopt', 'aopt', "
                         "'eopt'); 'trace' is modular and its greedy top-k is already optimal")
    if refine not in (None, "swap", "auto"):
        raise ValueError(f"unknown refine {refine!r}; choose from 'swap', None or 'auto'")
    T, rate = _check_positive(T, "horizon T (s)"), _check_positive(rate, "sample rate (Hz)")
    lam, s2, prior = _check_bayes(sigma, prior_std, lam, criterion, 1.0 / rate, prior_length,
                                  prior_cov, n)
    if prior is None:
        lam = _check_lam(lam, criterion)
    k = _check_k(k, n)
    M, h = _samples(T, rate)
    scale, reception, per_robot = _check_swarm(nets, criterion, mask, loss, M)
    from ..memory import check_placement_memory

    # before the candidate list and V, K (or the per-robot factors)
    check_placement_memory(nets, criterion, candidates, samples=M + 1 if per_robot else None)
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
    if restarts == "auto":
        restarts = _AUTO_RESTARTS if n <= _AUTO_RESTART_N else 0
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ValueError(f"restarts must be an integer >= 0 or 'auto', got {restarts!r}")
    if isinstance(refresh, bool) or not isinstance(refresh, int) or refresh < 0:
        raise ValueError(f"refresh must be an integer >= 0, got {refresh!r}")
    if bound not in (True, False, "auto"):
        raise ValueError(f"bound must be True, False or 'auto', got {bound!r}")
    bopts = {"max_iter": 200, "tol": 1e-6, "time_limit": 300.0 if bound is True else 60.0}
    if bound_options:
        unknown = sorted(set(bound_options) - set(bopts))
        if unknown:
            raise ValueError(f"unknown bound_options {unknown}; choose from {sorted(bopts)}")
        bopts.update(bound_options)
    cand = sorted(cand)
    # constraints: validated and checked for feasibility on every network before any search
    cons_all = [Constraints(_plane(nt), k, cand, fixed, cost=cost, budget=budget, min_distance=min_distance,
                            distance=distance, regions=regions) for nt in nets]
    constrained = cons_all[0].active
    if lazy is None:
        lazy = False
    if lazy and constrained:
        raise ValueError("lazy=True is not available with constraints (cost/budget, min_distance, "
                         "regions); use the default greedy")
    do_swap = (refine == "swap" or (refine == "auto" and method in ("greedy", "relaxation"))) and (
        criterion != "trace" or constrained)
    refine_name = "swap" if do_swap else None
    want_bound = bound is True or (bound == "auto" and (criterion == "trace"
                                                        or n <= _AUTO_BOUND_N[criterion]))

    t0 = time.perf_counter()
    need_model = criterion != "trace"
    if need_model and not per_robot:
        lamv, V = _modal_bases(nets)
        K = sampled_kernel(lamv, lamv, M, h)  # (G, N, N)
    if method == "random":
        gen = torch.Generator()
        gen.manual_seed(int(seed) if seed is not None else int(torch.randint(0, 2**62, (1,))))
    results = []
    for g, nt in enumerate(nets):
        cons = cons_all[g]
        model = None
        if need_model and per_robot:
            model = _FactorModel(_RobotGrams(nt, M, h, reception, scale), rank_rtol)
        elif need_model:
            model = _Model(lamv[g], V[g], K[g], rank_rtol, nt, M, h, scale)
        # the regulariser: lam I, or a smooth prior's Lam = s2 C^-1 in the model's coordinates
        basis = torch.eye(n, dtype=_F64) if per_robot else (V[g] if need_model else None)
        reg = _make_prior(prior, s2, _plane(nt), basis) if prior is not None else lam
        poly = _poly_from(n, k, cand, fixed, cons.regions, cons.cost, cons.budget)
        history, evaluations = [], 0
        rel, bound_reason, tb = None, "", 0.0
        if need_model and (want_bound or method == "relaxation"):
            tb0 = time.perf_counter()
            rel = _relax(model, criterion, reg, poly, **bopts)
            tb = time.perf_counter() - tb0
        free = [c for c in cand if c not in set(fixed)]
        if method == "greedy" and criterion == "trace":
            d = gramian_diagonal(nt, T)
            if constrained:
                order = _admissible_greedy(cons, fixed, sorted(free, key=lambda c: (-float(d[c]), c)))
                top = order[len(fixed):]
            else:
                fr = torch.as_tensor(free, dtype=torch.long)
                top = fr[torch.argsort(-d[fr], stable=True)[: k - len(fixed)]].tolist()
                order = list(fixed) + top
            base = float(d[torch.as_tensor(fixed, dtype=torch.long)].sum()) if fixed else 0.0
            history = (base + d[torch.as_tensor(top, dtype=torch.long)].cumsum(0)).tolist()
            evaluations = len(free)
        elif method == "greedy" and criterion == "eopt":
            order, history, evaluations = _greedy_eopt(model, k, reg, cand, fixed, cons)
        elif method == "greedy" and not lazy and not refresh and model.incremental:
            order, history, evaluations = _greedy_incremental(model, k, reg, criterion, cand, fixed,
                                                              cons)
        elif method == "greedy":
            order, history, evaluations = _greedy_lowrank(model, k, reg, criterion, cand, fixed,
                                                          lazy, refresh, cons)
        elif method == "relaxation":
            zf = rel.z[torch.as_tensor(free, dtype=torch.long)] if free else torch.zeros(0)
            by_z = [free[q] for q in torch.argsort(-zf, stable=True).tolist()]
            order = (_admissible_greedy(cons, fixed, by_z) if constrained
                     else list(fixed) + by_z[: k - len(fixed)])
        elif method == "first":
            order = list(fixed) + free[: k - len(fixed)]
        elif method == "random":
            pick = torch.randperm(len(free), generator=gen)[: k - len(fixed)].tolist()
            order = list(fixed) + [free[p] for p in pick]
        else:
            order = _spread(nt, k, cand, fixed)
        if constrained and not cons.satisfied(order):
            # a baseline that breaks a constraint: its robots in its order while admissible
            order = _admissible_greedy(cons, fixed, list(order) + free)
        swaps = passes = 0
        starts = []

        def evaluate(S, nt=nt, model=model, reg=reg):
            if criterion == "trace":
                return float(gramian_diagonal(nt, T)[torch.as_tensor(S)].sum())
            return float(model.values(torch.as_tensor([S]), criterion, reg)[0])

        if do_swap and criterion != "trace":
            new, value, swaps, passes = _swap_refine(model, order, cand, fixed, criterion, reg,
                                                     max_passes, cons)
            order = new
            starts.append(value)
            if restarts:
                rgen = torch.Generator().manual_seed(0 if seed is None else int(seed))
                better = max if CRITERIA[criterion] else min
                for _ in range(restarts):
                    if rel is not None and _certified(rel.bound, value, criterion):
                        break  # the bound proves the current set optimal
                    perm = torch.randperm(len(free), generator=rgen).tolist()
                    start = (cons.complete(list(fixed), [free[p] for p in perm]) if constrained
                             else list(fixed) + [free[p] for p in perm[: k - len(fixed)]])
                    if start is None:
                        continue
                    o2, v2, s2_, p2 = _swap_refine(model, start, cand, fixed, criterion, reg,
                                                   max_passes, cons)
                    starts.append(v2)
                    swaps, passes = swaps + s2_, passes + p2
                    if better(v2, value) == v2 and v2 != value:
                        order, value = o2, v2
        else:
            value = evaluate(order)
        # ---------------------------------------------------------------- the certificate
        if criterion == "trace":
            d = gramian_diagonal(nt, T)
            bval = poly.lin_max(d) * (1 + 1e-12) if want_bound else math.nan
            bound_reason = "" if want_bound else "not requested (bound=False)"
        elif rel is not None and want_bound:
            bval = rel.bound
        else:
            bval = math.nan
            bound_reason = ("not requested (bound=False)" if bound is False else
                            f"not computed by default above N = {_AUTO_BOUND_N[criterion]} "
                            f"(each relaxation iteration costs ~{1.3 * n**3 / 1e9:.0f} GFLOP); "
                            "pass bound=True")
        if want_bound and cons.conflict is not None:
            bound_reason = ("the bound relaxes min_distance (dropped from the relaxation), so it "
                            "may be loose")
        value_b = _bayes_value(value, criterion, s2, n)
        bval_b = _bayes_value(bval, criterion, s2, n) if math.isfinite(bval) else bval
        gap = abs(bval_b - value_b) if math.isfinite(bval_b) else math.nan
        hist = torch.as_tensor(history, dtype=_F64)
        if s2 is not None and criterion != "trace":
            hist = torch.as_tensor([_bayes_value(v, criterion, s2, n) for v in history], dtype=_F64)
        info = {"starts": [_bayes_value(v, criterion, s2, n) for v in starts]} if starts else {}
        if rel is not None:
            info["relaxation"] = rel
            info["relaxed"] = _bayes_value(rel.relaxed, criterion, s2, n)
            info["bound_seconds"] = tb
            info["bound_iterations"] = rel.iterations
            info["bound_converged"] = rel.converged
        if bound_reason:
            info["bound_reason"] = bound_reason
        if s2 is not None:
            info["bayesian"] = ({"sigma": float(sigma), "prior_std": float(prior_std or 1.0),
                                 "s2": s2, "prior": "white"} if prior is None
                                else {"sigma": float(sigma), "s2": s2, "prior_std": None,
                                      **reg.info})
        if constrained:
            info["constraints"] = cons.names()
        if need_model:
            info["model"] = "per-robot" if per_robot else "modal"
        if loss is not None:
            info["loss"] = float(loss)
        acc = torch.sort(torch.as_tensor(order, dtype=torch.long)).values
        t1 = time.perf_counter()
        results.append(Placement(
            accessible=acc, value=value_b, criterion=criterion, method=method, refine=refine_name,
            order=torch.as_tensor(order, dtype=torch.long), history=hist, seconds=t1 - t0,
            swaps=swaps, passes=passes, evaluations=evaluations, rank=model.r if model else 0,
            truncation=model.truncation if model else 0.0,
            lam=lam if prior is None else math.nan, T=T, rate=rate,
            network=nt.name, bound=bval_b, gap=gap, info=info))
        t0 = t1
    return results if batched else results[0]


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


def _certified(bound: float, value: float, criterion: str) -> bool:
    """The bound shows ``value`` optimal (to 1e-9 relative)."""
    if not math.isfinite(bound):
        return False
    return abs(bound - value) <= 1e-9 * max(1.0, abs(value))
