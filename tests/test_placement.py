"""Sensor placement (SPEC §8) against independent dense numpy/scipy computations.

References: every robot's sampled Gramian share ``G_i = sum_m w_m E_m[i]^T E_m[i]`` from
``scipy.linalg.expm`` (tests/conftest.py conventions), the continuous ``W_O`` from Van Loan's
block exponential, and exhaustive search over all subsets with numpy's eigvalsh/slogdet.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import dense_gramian, trapezoid

import torchfield as tf
from torchfield.placement import Placement, place_sensors, placement_criterion

T, RATE, LAM = 50.0, 10.0, 1e-6
EPS = np.finfo(float).eps


def _nets():
    return {"grid4": tf.grid(4), "chain16": tf.chain(16),
            "rgg16": tf.random_geometric(16, 0.45, seed=1)}


_CACHE: dict = {}


def _shares(name):
    """Per-robot sampled Gramians (N, N, N) by scipy expm sums, independent of torchfield."""
    if name not in _CACHE:
        net = _nets()[name]
        L = net.dense_laplacian().numpy()
        M = round(T * RATE)
        w = trapezoid(M, RATE)
        n = L.shape[0]
        Gi = np.zeros((n, n, n))
        for m in range(M + 1):
            E = scipy.linalg.expm(-L * m / RATE)  # symmetric: row i = (E e_i)^T
            Gi += w[m] * E[:, :, None] * E[:, None, :]
        _CACHE[name] = (net, L, Gi)
    return _CACHE[name]


def _shares_eigh(L):
    """Per-robot sampled Gramians (N, N, N) from numpy's eigh of L: ``E_m = U e^{-t_m Lambda} U^T``
    (independent of torchfield's bases and closed-form kernel; faster than 501 expm calls)."""
    lam_, U = np.linalg.eigh(L)
    M = round(T * RATE)
    w = trapezoid(M, RATE)
    t = np.arange(M + 1) / RATE
    E = np.einsum("ia,ma,ja->mij", U, np.exp(-np.outer(t, lam_)), U)  # (M+1, N, N)
    return np.einsum("m,mia,mib->iab", w, E, E)


def _crit(ev, criterion):
    return {"dopt": np.log(ev).sum(-1), "aopt": (1.0 / ev).sum(-1), "eopt": ev[..., 0]}[criterion]


def _set_values(Gi, sets, criterion, lam=LAM):
    sets = np.atleast_2d(sets)
    n = Gi.shape[0]
    ind = np.zeros((len(sets), n))
    np.put_along_axis(ind, sets, 1.0, axis=1)
    GS = (ind @ Gi.reshape(n, -1)).reshape(-1, n, n) + lam * np.eye(n)
    return _crit(np.linalg.eigvalsh(GS), criterion), GS


def _tol(Gi, criterion, S, lam=LAM):
    """Rounding bound for two float64 evaluations of the criterion on the set ``S``.

    Each Gramian carries rounding ``delta = 4 n eps ||G_S||`` in the spectral norm; to first
    order it moves log det by ``delta tr(A^-1)``, tr A^-1 by ``delta tr(A^-2)`` and
    lambda_min by ``delta`` (``A = G_S + lam I``); doubled for the two evaluations.
    """
    _, GS = _set_values(Gi, np.asarray(S), criterion, lam)
    ev = np.linalg.eigvalsh(GS[0])
    delta = 4 * Gi.shape[0] * EPS * (ev[-1] - lam)
    return 2 * {"dopt": delta * (1 / ev).sum(), "aopt": delta * (1 / ev**2).sum(),
                "eopt": delta}[criterion]


def _exhaustive(Gi, k, criterion, must=()):
    n = Gi.shape[0]
    sets = np.array([s for s in itertools.combinations(range(n), k) if set(must) <= set(s)])
    v, _ = _set_values(Gi, sets, criterion)
    best = int(np.argmax(v) if criterion != "aopt" else np.argmin(v))
    return v[best], sets[best]


def _better_or_equal(a, b, criterion, tol):
    return a >= b - tol if criterion != "aopt" else a <= b + tol


def _continuous_diag(L):
    """diag of int_0^T exp(-2 L t) dt by Van Loan's block exponential (no eigendecomposition)."""
    n = L.shape[0]
    B = np.zeros((2 * n, 2 * n))
    B[:n, :n] = -2.0 * L
    B[:n, n:] = np.eye(n)
    return np.diag(scipy.linalg.expm(B * T)[:n, n:])


CASES = [(name, k) for name in ("grid4", "chain16", "rgg16") for k in (4, 6)]


# ------------------------------------------------------------------ exact values
@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
@pytest.mark.parametrize("name", ["grid4", "rgg16"])
def test_value_matches_independent_dense(name, criterion):
    net, L, Gi = _shares(name)
    p = place_sensors(net, 5, criterion=criterion, refine=None)
    acc = p.accessible.numpy()
    ref, _ = _set_values(Gi, acc, criterion)
    # and through conftest's own Gramian of the whole set
    G = dense_gramian(L, acc, T, RATE) + LAM * np.eye(net.n)
    ref2 = _crit(np.linalg.eigvalsh(G)[None], criterion)[0]
    tol = _tol(Gi, criterion, acc)
    assert abs(p.value - ref[0]) <= tol
    assert abs(p.value - ref2) <= tol
    assert abs(float(placement_criterion(net, acc, criterion, T, RATE, LAM)) - ref[0]) <= tol
    if criterion == "dopt":
        sign, logdet = np.linalg.slogdet(G)
        assert sign == 1 and abs(p.value - logdet) <= tol


def test_placement_criterion_batch_and_trace():
    net, L, Gi = _shares("rgg16")
    sets = torch.tensor([[0, 3, 7], [1, 2, 15], [4, 9, 11]])
    v = placement_criterion(net, sets, "aopt", T, RATE, LAM)
    ref, _ = _set_values(Gi, sets.numpy(), "aopt")
    assert v.shape == (3,) and v.dtype == torch.float64
    assert all(abs(a - b) <= _tol(Gi, "aopt", S) for a, b, S in zip(v.numpy(), ref, sets.numpy()))
    d = _continuous_diag(L)
    tr = placement_criterion(net, sets, "trace", T)
    np.testing.assert_allclose(tr.numpy(), d[sets.numpy()].sum(1), rtol=1e-10)


# ------------------------------------------------------------------ exhaustive search
@pytest.mark.parametrize("name,k", CASES)
def test_dopt_reaches_optimum_with_restarts(name, k):
    net, _, Gi = _shares(name)
    best, bset = _exhaustive(Gi, k, "dopt")
    p = place_sensors(net, k, criterion="dopt", restarts=10, seed=0)
    assert p.value >= best - _tol(Gi, "dopt", bset)
    assert p.info["starts"][0] <= p.value  # the greedy start is among the starts


@pytest.mark.parametrize("name,k", CASES)
def test_dopt_greedy_bound_and_swap_local_optimum(name, k):
    """Greedy: within 1 - 1/e of the best gain (submodularity); greedy+swap: no single swap
    improves (checked over every swap with numpy); the optimum is reached where true."""
    net, _, Gi = _shares(name)
    n = net.n
    best, bset = _exhaustive(Gi, k, "dopt")
    tol = _tol(Gi, "dopt", bset)
    empty = n * math.log(LAM)
    g = place_sensors(net, k, criterion="dopt", refine=None)
    assert g.value - empty >= (1 - 1 / math.e) * (best - empty)
    assert torch.all(g.history[1:] > g.history[:-1])  # monotone
    assert abs(float(g.history[-1]) - g.value) <= _tol(Gi, "dopt", g.accessible.numpy())
    s = place_sensors(net, k, criterion="dopt", restarts=0)
    assert s.value >= g.value - tol
    S = s.accessible.tolist()
    neighbours = [sorted(set(S) - {i} | {j}) for i in S for j in range(n) if j not in S]
    v, _ = _set_values(Gi, np.array(neighbours), "dopt")
    assert v.max() <= s.value + tol
    # what holds for any correct search: never above the optimum, never below the greedy's
    # 1 - 1/e guarantee, and the certificate brackets the optimum
    d = place_sensors(net, k, criterion="dopt")
    for p in (g, s, d):
        assert p.value <= best + tol
        assert p.value - empty >= (1 - 1 / math.e) * (best - empty) - tol
        assert p.bound >= best - tol and p.gap >= 0
        assert p.gap == pytest.approx(abs(p.bound - p.value), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("criterion", ["aopt", "eopt"])
@pytest.mark.parametrize("name,k", CASES)
def test_aopt_eopt_local_optimum_and_gap(name, k, criterion):
    net, _, Gi = _shares(name)
    best, bset = _exhaustive(Gi, k, criterion)
    s = place_sensors(net, k, criterion=criterion)
    tol = max(_tol(Gi, criterion, bset), _tol(Gi, criterion, s.accessible.numpy()))
    assert _better_or_equal(best, s.value, criterion, tol)  # the optimum is an optimum
    S = s.accessible.tolist()
    neighbours = [sorted(set(S) - {i} | {j}) for i in S for j in range(net.n) if j not in S]
    v, _ = _set_values(Gi, np.array(neighbours), criterion)
    nb = v.max() if criterion == "eopt" else v.min()
    assert _better_or_equal(s.value, nb, criterion, tol)  # single-swap local optimum
    r = place_sensors(net, k, criterion=criterion, restarts=10, seed=0)
    # any correct search: no better than the optimum, no worse than its own first start, and
    # the certificate on the far side of the optimum (upper for E, lower for A)
    assert _better_or_equal(best, r.value, criterion, tol)
    assert _better_or_equal(r.value, r.info["starts"][0], criterion, tol)
    for p in (s, r):
        assert _better_or_equal(p.bound, best, criterion, tol) and p.gap >= 0


# small cases: the default (greedy + swap + restarts where cheap) is exact
EXACT = [("grid4", 4, "dopt"), ("grid4", 6, "dopt"), ("grid4", 4, "aopt"),
         ("chain16", 4, "dopt"), ("chain16", 6, "dopt"), ("chain16", 4, "aopt")]


@pytest.mark.parametrize("name,k,criterion", EXACT)
def test_default_reaches_exhaustive_optimum(name, k, criterion):
    net, _, Gi = _shares(name)
    best, bset = _exhaustive(Gi, k, criterion)
    p = place_sensors(net, k, criterion=criterion)  # all defaults
    tol = max(_tol(Gi, criterion, bset), _tol(Gi, criterion, p.accessible.numpy()))
    assert _better_or_equal(p.value, best, criterion, tol)
    ref, _ = _set_values(Gi, p.accessible.numpy(), criterion)  # the value is the set's value
    assert abs(p.value - ref[0]) <= tol


@pytest.mark.parametrize("name,k", CASES)
def test_trace_topk_is_optimal(name, k):
    net, L, _ = _shares(name)
    d = _continuous_diag(L)
    sets = np.array(list(itertools.combinations(range(net.n), k)))
    best = d[sets].sum(1).max()
    p = place_sensors(net, k, criterion="trace", T=T)
    assert p.value == pytest.approx(best, rel=1e-10)
    assert p.value == pytest.approx(d[p.accessible.numpy()].sum(), rel=1e-10)
    assert p.refine is None and p.swaps == 0


# ------------------------------------------------------------- the greedy itself
def _naive_greedy(Gi, k, criterion, lam=LAM):
    """Plain greedy with a fresh dense numpy evaluation of every candidate at every step."""
    S, margins = [], []
    for _ in range(k):
        cands = [j for j in range(Gi.shape[0]) if j not in S]
        v, _ = _set_values(Gi, np.array([S + [j] for j in cands]), criterion, lam)
        v = v if criterion != "aopt" else -v
        top2 = np.sort(v)[-2:]
        margins.append((top2[1] - top2[0]) / abs(top2[1]))
        S.append(cands[int(np.argmax(v))])
    return S, min(margins)


@pytest.mark.parametrize("criterion", ["dopt", "aopt"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_lowrank_greedy_picks_what_dense_greedy_picks(criterion, seed):
    """Truncating K and the Woodbury/lazy updates never change a decision.

    Random edge weights remove the graph automorphisms (twin robots) that make exact ties."""
    g = tf.random_geometric(16, 0.45, seed=seed)
    wts = torch.from_numpy(np.random.default_rng(seed).uniform(0.5, 1.5, g.num_edges))
    net = tf.from_edges(g.edges.tolist(), 16, weights=wts, positions=g.positions)
    Gi = _shares_eigh(net.dense_laplacian().numpy())
    ref, margin = _naive_greedy(Gi, 7, criterion)
    assert margin > 1e-9  # a decision, not a tie broken by rounding
    hist = [_set_values(Gi, np.array(ref[: j + 1]), criterion)[0][0] for j in range(7)]
    tols = [_tol(Gi, criterion, ref[: j + 1]) for j in range(7)]
    # refresh = 1, 2, 3 recompute (G_S + lam I)^-1 from the set *including* the robot just
    # added; recomputing it without that robot changes the next choices and the history
    for lazy, refresh in ((True, 0), (False, 0), (False, 1), (False, 2), (False, 3), (True, 1)):
        p = place_sensors(net, 7, criterion=criterion, refine=None, lazy=lazy, refresh=refresh)
        assert p.order.tolist() == ref, (lazy, refresh)
        assert np.all(np.abs(p.history.numpy() - hist) <= tols), (lazy, refresh)


def _naive_eopt_greedy(Gi, k, lam=LAM):
    """E-optimal greedy by exhaustive enumeration of every one-robot extension (numpy eigvalsh):
    the largest lambda_min, and among candidates tied with it (every small set has
    lambda_min = lam) the largest log det. Returns (order, smallest separation seen)."""
    S, seps = [], []
    n = Gi.shape[0]
    for _ in range(k):
        cands = [j for j in range(n) if j not in S]
        lmin, GS = _set_values(Gi, np.array([S + [j] for j in cands]), "eopt", lam)
        tol = 16 * n * EPS * np.linalg.eigvalsh(GS).max()  # rounding of lambda_min
        tie = lmin >= lmin.max() - tol
        rest = lmin[~tie]
        seps.append((lmin.max() - rest.max()) / (10 * tol) if rest.size else np.inf)
        ld = np.where(tie, np.linalg.slogdet(GS)[1], -np.inf)
        if tie.sum() > 1:
            top2 = np.sort(ld[tie])[-2:]
            seps.append((top2[1] - top2[0]) / abs(top2[1]))
        S.append(cands[int(np.argmax(ld))])
    return S, min(seps)


@pytest.mark.parametrize("seed", [1, 2])
def test_eopt_greedy_choice_by_enumeration_with_dopt_tie_break(seed):
    """E-opt greedy (refine=None): each choice is the enumerated best one-robot extension, with
    ties in lambda_min (every set of fewer than ~N/r robots has lambda_min = lam) broken by the
    D-optimal gain; the lowest-label choice among the ties would differ."""
    g = tf.random_geometric(16, 0.45, seed=seed)
    wts = torch.from_numpy(np.random.default_rng(seed).uniform(0.5, 1.5, g.num_edges))
    net = tf.from_edges(g.edges.tolist(), 16, weights=wts, positions=g.positions)
    Gi = _shares_eigh(net.dense_laplacian().numpy())
    # k = 1: every single robot has lambda_min = lam (G_i has rank r < N), so the choice is the
    # tie-break alone: the D-optimal robot, enumerated here; lowest label would give robot 0
    ld = np.array([np.linalg.slogdet(Gi[i] + LAM * np.eye(16))[1] for i in range(16)])
    top2 = np.sort(ld)[-2:]
    assert (top2[1] - top2[0]) / abs(top2[1]) > 1e-9 and int(np.argmax(ld)) != 0
    one = place_sensors(net, 1, criterion="eopt", refine=None)
    assert one.accessible.tolist() == [int(np.argmax(ld))]
    # k = 6: every choice is the enumerated best one-robot extension under the same rule
    ref, _ = _naive_eopt_greedy(Gi, 6)
    p = place_sensors(net, 6, criterion="eopt", refine=None)
    assert p.order.tolist() == ref
    v, _ = _set_values(Gi, np.array(ref), "eopt")
    assert abs(p.value - v[0]) <= _tol(Gi, "eopt", ref)


def test_lazy_saves_evaluations_and_truncation_is_tiny():
    net = tf.chain(100)
    lazy = place_sensors(net, 30, refine=None, lazy=True)
    full = place_sensors(net, 30, refine=None)  # every gain, kept current by rank-r updates
    assert lazy.order.tolist() == full.order.tolist()
    assert lazy.evaluations < full.evaluations / 2
    # the dropped part of K moves G_S by at most 1e-6 lam in the spectral norm
    assert 10 <= lazy.rank <= 30 and lazy.truncation < 1e-6 * LAM


# -------------------------------------------------------------------- baselines
def test_baselines():
    ch = tf.chain(100)
    first = place_sensors(ch, 30, method="first")
    assert first.accessible.tolist() == list(range(30)) and first.refine is None
    sp = place_sensors(ch, 30, method="spread").accessible
    assert set(torch.diff(sp).tolist()) <= {3, 4} and sp[0] <= 2 and sp[-1] >= 97
    r1 = place_sensors(ch, 30, method="random", seed=5)
    r2 = place_sensors(ch, 30, method="random", seed=5)
    assert r1.accessible.tolist() == r2.accessible.tolist()
    assert len(set(r1.accessible.tolist())) == 30
    # grid: farthest-point + Lloyd covers the square better than the first rows or a random set
    g = tf.grid(10)
    X = g.positions.numpy()

    def cover(acc):
        return np.sqrt(((X[:, None] - X[acc][None]) ** 2).sum(-1)).min(1).max()

    spread = place_sensors(g, 30, method="spread").accessible.numpy()
    assert cover(spread) < 0.5 * cover(np.arange(30))
    assert cover(spread) <= min(cover(g.random(30, seed=s).numpy()) for s in range(5))
    assert cover(spread) <= 0.2


def test_candidates_and_fixed():
    net, _, Gi = _shares("rgg16")
    cand = [0, 2, 3, 5, 7, 8, 11, 13, 14, 15]
    for crit in ("dopt", "aopt", "eopt", "trace"):
        for method in ("greedy", "first", "random", "spread"):
            p = place_sensors(net, 5, criterion=crit, method=method, candidates=cand,
                              fixed=[13, 2], seed=1)
            assert set(p.accessible.tolist()) <= set(cand)
            assert {2, 13} <= set(p.accessible.tolist()) and p.k == 5
            assert p.order[:2].tolist() == [13, 2]
    # with restarts, fixed + candidates reach the constrained optimum
    sets = [s for s in itertools.combinations(cand, 5) if {2, 13} <= set(s)]
    v, _ = _set_values(Gi, np.array(sets), "dopt")
    p = place_sensors(net, 5, candidates=cand, fixed=[13, 2], restarts=5, seed=0)
    tol = _tol(Gi, "dopt", sets[int(np.argmax(v))])
    assert abs(p.value - v.max()) <= tol


def test_topology_batch_matches_single_calls():
    nets = [tf.random_geometric(20, 0.4, seed=s) for s in range(3)] + [tf.grid(4, 5), tf.chain(20)]
    batch = place_sensors(nets, 5, criterion="dopt")
    assert isinstance(batch, list) and len(batch) == 5 and all(isinstance(b, Placement) for b in batch)
    for net, b in zip(nets, batch):
        one = place_sensors(net, 5, criterion="dopt")
        assert b.accessible.tolist() == one.accessible.tolist()
        assert b.value == pytest.approx(one.value, rel=1e-12)
        assert b.network == net.name


def test_lam_zero_allowed_for_eopt_and_trace():
    net = tf.grid(4)
    p = place_sensors(net, 6, criterion="eopt", lam=0.0, refine=None)
    _, _, Gi = _shares("grid4")
    ref, _ = _set_values(Gi, p.accessible.numpy(), "eopt", lam=0.0)
    assert abs(p.value - float(ref[0])) <= _tol(Gi, "eopt", p.accessible.numpy(), lam=0.0)
    assert place_sensors(net, 6, criterion="trace", lam=0.0).value > 0


# ------------------------------------------------------------------- does it matter
def test_placed_sensors_reconstruct_the_paper_case():
    """Paper's case, noiseless: the first 30 robots of the chain give ~68 % error, D-optimal
    robots <= 1 % on both topologies (reconstructed with an independent dense numpy solve)."""
    for net in (tf.chain(100), tf.grid(10)):
        x0 = tf.gaussian_field(net.positions).numpy()
        L = net.dense_laplacian().numpy()
        lam_, V = np.linalg.eigh(L)
        M = round(T * RATE)
        w = trapezoid(M, RATE)
        E = np.exp(-np.outer(np.arange(M + 1) / RATE, lam_))  # (M+1, N) modal decays

        def err(acc):
            VS = V[acc]  # y_m = V_S diag(E_m) V^T x0;  G = sum_m w_m V diag(E_m) V_S^T V_S diag(E_m) V^T
            c = V.T @ x0
            Y = (E * c) @ VS.T  # (M+1, k)
            K = (w[:, None, None] * E[:, :, None] * E[:, None, :]).sum(0)
            G = V @ ((VS.T @ VS) * K) @ V.T
            b = V @ ((w[:, None] * E * (Y @ VS)).sum(0))
            x = np.linalg.solve(G + LAM * np.eye(net.n), b)
            return np.linalg.norm(x - x0) / np.linalg.norm(x0)

        p = place_sensors(net, 30, criterion="dopt", T=T, rate=RATE, lam=LAM)
        assert err(p.accessible.numpy()) <= 0.01
        if net.kind == "chain":
            assert err(np.arange(30)) > 0.5


# -------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs,exc,match", [
    ({"k": 0}, ValueError, "k must satisfy"),
    ({"k": 17}, ValueError, "k must satisfy"),
    ({"k": 2.5}, TypeError, "k must be an integer"),
    ({"k": 5, "candidates": [0, 1, 2]}, ValueError, "exceeds the number of candidates"),
    ({"k": 3, "candidates": [0, 1, 1, 4]}, ValueError, "candidates has duplicate"),
    ({"k": 3, "candidates": [0, 1, 16]}, ValueError, "candidates has out-of-range"),
    ({"k": 3, "candidates": [-1, 1, 2]}, ValueError, "candidates has out-of-range"),
    ({"k": 3, "fixed": [2, 2]}, ValueError, "fixed has duplicate"),
    ({"k": 3, "fixed": [20]}, ValueError, "fixed has out-of-range"),
    ({"k": 2, "fixed": [0, 1, 2]}, ValueError, "more than k"),
    ({"k": 3, "candidates": [0, 1, 2, 3], "fixed": [5]}, ValueError, "not among the candidates"),
    ({"k": 3, "criterion": "bopt"}, ValueError, "unknown criterion"),
    ({"k": 3, "method": "best"}, ValueError, "unknown method"),
    ({"k": 3, "refine": "2swap"}, ValueError, "unknown refine"),
    ({"k": 3, "lam": -1e-6}, ValueError, "lam must be a finite number >= 0"),
    ({"k": 3, "lam": float("nan")}, ValueError, "lam must be a finite number >= 0"),
    ({"k": 3, "lam": float("inf")}, ValueError, "lam must be a finite number >= 0"),
    ({"k": 3, "lam": 0.0}, ValueError, "needs lam > 0"),
    ({"k": 3, "lam": 0.0, "criterion": "aopt"}, ValueError, "needs lam > 0"),
    ({"k": 3, "lam": "1e-6"}, TypeError, "lam must be a number"),
    ({"k": 3, "T": 0.0}, ValueError, "horizon T"),
    ({"k": 3, "rate": float("nan")}, ValueError, "sample rate"),
    ({"k": 3, "T": 0.01, "rate": 10.0}, ValueError, "at least 2 samples"),
    ({"k": 3, "candidates": [True, False, True]}, TypeError, "boolean mask"),
    ({"k": 3, "restarts": -1}, ValueError, "restarts must be"),
    ({"k": 3, "bound": "yes"}, ValueError, "bound must be"),
    ({"k": 3, "bound_options": {"iters": 3}}, ValueError, "unknown bound_options"),
    ({"k": 3, "method": "relaxation", "criterion": "trace"}, ValueError, "needs a sampled"),
    ({"k": 3, "sigma": 0.01, "lam": 1e-6}, ValueError, "either lam or sigma"),
    ({"k": 3, "sigma": -0.01}, ValueError, "noise level sigma"),
    ({"k": 3, "sigma": 0.01, "prior_std": 0.0}, ValueError, "prior_std"),
    ({"k": 3, "sigma": 0.01, "criterion": "trace"}, ValueError, "no noise model"),
])
def test_bad_input(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        place_sensors(tf.grid(4), **kwargs)


def test_placement_criterion_refuses_too_big_at_once():
    """The dense model's byte estimate is checked before V and K are built."""
    import time

    from torchfield.memory import MemoryLimitError

    t0 = time.perf_counter()
    with pytest.raises(MemoryLimitError, match="would need about"):
        placement_criterion(tf.grid(100000), [0, 1, 2], "dopt")
    with pytest.raises(MemoryLimitError, match="would need about"):
        placement_criterion(tf.chain(200000), torch.tensor([[0, 1], [2, 3]]), "aopt")
    assert time.perf_counter() - t0 < 1.0


def test_bad_networks():
    with pytest.raises(TypeError, match="Network"):
        place_sensors("grid", 3)
    with pytest.raises(ValueError, match="same N"):
        place_sensors([tf.grid(4), tf.chain(10)], 3)
    with pytest.raises(ValueError, match="empty list"):
        place_sensors([], 3)
    with pytest.raises(ValueError, match="accessible has duplicate"):
        placement_criterion(tf.grid(4), [1, 1, 2])
