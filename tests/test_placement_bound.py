"""Certificates of sensor placement (SPEC §8): the relaxation bound against exhaustive search.

Every reference is independent of torchfield: per-robot Gramians ``G_i`` by scipy ``expm``
sums (tests/test_placement.py), the best k-set by enumerating all of them with numpy, the
relaxed criterion at fractional weights by numpy ``slogdet`` / ``inv`` / ``eigvalsh``, and
(only if installed) cvxpy's solution of the relaxation.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from test_placement import EPS, LAM, RATE, T, _exhaustive, _shares, _tol

import torchfield as tf
from torchfield.placement import Relaxation, place_sensors, placement_criterion, relaxation_bound

CASES = [(name, k) for name in ("grid4", "chain16", "rgg16") for k in (4, 6)]


def _relaxed(Gi, z, criterion, lam=LAM):
    """The relaxed criterion at weights z (numpy): log det / tr inverse / lambda_min."""
    A = np.tensordot(z, Gi, axes=1) + lam * np.eye(Gi.shape[0])
    ev = np.linalg.eigvalsh(A)
    return {"dopt": np.log(ev).sum(), "aopt": (1 / ev).sum(), "eopt": ev[0]}[criterion]


def _random_feasible(n, k, rng, count):
    """Fractional points of {sum z = k, 0 <= z <= 1}: convex combinations of random k-sets."""
    out = []
    for _ in range(count):
        w = rng.dirichlet(np.ones(4))
        z = np.zeros(n)
        for wj in w:
            z[rng.choice(n, k, replace=False)] += wj
        out.append(z)
    return out


@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
@pytest.mark.parametrize("name,k", CASES)
def test_bound_brackets_exhaustive_optimum(name, k, criterion):
    net, _, Gi = _shares(name)
    best, bset = _exhaustive(Gi, k, criterion)
    p = place_sensors(net, k, criterion=criterion, bound=True)
    tol = max(_tol(Gi, criterion, bset), _tol(Gi, criterion, p.accessible.numpy()))
    assert math.isfinite(p.bound) and p.gap >= 0
    assert p.gap == pytest.approx(abs(p.bound - p.value), rel=1e-12, abs=1e-300)
    if criterion == "aopt":
        assert p.bound <= best + tol and p.value >= best - tol
    else:
        assert p.bound >= best - tol and p.value <= best + tol
    rel = p.info["relaxation"]
    assert isinstance(rel, Relaxation) and rel.z.shape == (net.n,)
    z = rel.z.numpy()
    assert abs(z.sum() - k) <= 1e-9 and z.min() >= -1e-12 and z.max() <= 1 + 1e-12
    # the relaxed value at z, recomputed with numpy; the bound is on the far side of it
    ref = _relaxed(Gi, z, criterion)
    assert rel.relaxed == pytest.approx(ref, rel=1e-8)
    if criterion == "aopt":
        assert p.bound <= ref * (1 + 1e-9)
    else:
        assert p.bound >= ref - 1e-9 * abs(ref)


@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
def test_bound_holds_over_the_whole_relaxation(criterion):
    """The bound is above (D, E) / below (A) the relaxed criterion at any feasible fractional z,
    and stays valid when the solver is stopped after one iteration."""
    net, _, Gi = _shares("grid4")
    k = 5
    rng = np.random.default_rng(0)
    pts = _random_feasible(16, k, rng, 40)
    vals = np.array([_relaxed(Gi, z, criterion) for z in pts])
    for opts in ({}, {"max_iter": 1}, {"max_iter": 0}):
        p = place_sensors(net, k, criterion=criterion, bound=True, bound_options=opts, restarts=0)
        if criterion == "aopt":
            assert p.bound <= vals.min() * (1 + 1e-9)
        else:
            assert p.bound >= vals.max() - 1e-9 * abs(vals.max())
    full = place_sensors(net, k, criterion=criterion, bound=True, restarts=0)
    early = place_sensors(net, k, criterion=criterion, bound=True, restarts=0,
                          bound_options={"max_iter": 1})
    # more iterations never loosen it (the bound is the best over the iterates)
    slack = 1e-12 * abs(early.bound)
    assert (full.bound <= early.bound + slack if criterion != "aopt"
            else full.bound >= early.bound - slack)


def test_relaxation_method_and_public_bound():
    net, _, Gi = _shares("rgg16")
    k = 6
    best, bset = _exhaustive(Gi, k, "dopt")
    r = place_sensors(net, k, method="relaxation", refine=None, restarts=0)
    assert r.method == "relaxation" and r.k == k and r.refine is None
    z = r.info["relaxation"].z
    # rounding = the k largest weights
    assert set(r.accessible.tolist()) == set(np.argsort(-z.numpy(), kind="stable")[:k].tolist())
    tol = _tol(Gi, "dopt", bset)
    assert r.value <= best + tol and r.bound >= best - tol
    rs = place_sensors(net, k, method="relaxation")  # + swap + restarts
    assert rs.value >= r.value - tol and rs.value <= best + tol
    b = relaxation_bound(net, k, "dopt", T, RATE, LAM)
    assert isinstance(b, Relaxation) and b.bound == pytest.approx(r.bound, rel=1e-9)
    assert b.bound >= best - tol


def test_trace_bound_is_the_optimum_and_bound_off():
    net, _, _ = _shares("chain16")
    p = place_sensors(net, 5, criterion="trace")
    sets = np.array(list(itertools.combinations(range(16), 5)))
    tr = placement_criterion(net, sets, "trace", T).numpy()
    assert p.bound == pytest.approx(tr.max(), rel=1e-10) and p.gap <= 1e-9 * p.value
    q = place_sensors(net, 5, bound=False)
    assert math.isnan(q.bound) and math.isnan(q.gap) and "bound=False" in q.info["bound_reason"]


def test_bound_agrees_with_cvxpy_if_installed():
    cp = pytest.importorskip("cvxpy")
    net, _, Gi = _shares("grid4")
    k = 4
    z = cp.Variable(16)
    A = sum(z[i] * Gi[i] for i in range(16)) + LAM * np.eye(16)
    prob = cp.Problem(cp.Maximize(cp.log_det(A)), [cp.sum(z) == k, z >= 0, z <= 1])
    prob.solve()
    p = place_sensors(net, k, bound=True, bound_options={"tol": 1e-9, "max_iter": 2000})
    assert p.bound >= prob.value - 1e-5 * abs(prob.value)
    assert p.info["relaxed"] <= prob.value + 1e-5 * abs(prob.value)


# ------------------------------------------------------------------ noise-aware (SPEC §7)
@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
def test_bayesian_criteria(criterion):
    """With sigma: the posterior precision G_S / (sigma^2 h) + I / prior_std^2, checked with
    numpy; the same robots as lam = sigma^2 h / prior_std^2."""
    net, _, Gi = _shares("rgg16")
    sigma, tau, k = 0.01, 0.5, 5
    h = 1.0 / RATE
    s2 = sigma**2 * h
    p = place_sensors(net, k, criterion=criterion, sigma=sigma, prior_std=tau)
    q = place_sensors(net, k, criterion=criterion, lam=s2 / tau**2)
    assert p.accessible.tolist() == q.accessible.tolist() and p.lam == pytest.approx(s2 / tau**2)
    ind = np.zeros(16)
    ind[p.accessible.numpy()] = 1
    Pm = np.tensordot(ind, Gi, axes=1) / s2 + np.eye(16) / tau**2
    ev = np.linalg.eigvalsh(Pm)
    ref = {"dopt": np.log(ev).sum(), "aopt": (1 / ev).sum(), "eopt": ev[0]}[criterion]
    # rounding: that of G_S + lam I, carried through the exact rescaling
    tol = {"dopt": 1.0, "aopt": s2, "eopt": 1 / s2}[criterion] * _tol(Gi, criterion,
                                                                      p.accessible.numpy(),
                                                                      lam=s2 / tau**2)
    assert abs(p.value - ref) <= tol + 64 * EPS * abs(ref)
    v = placement_criterion(net, p.accessible, criterion, T, RATE, sigma=sigma, prior_std=tau)
    assert abs(float(v) - ref) <= tol + 64 * EPS * abs(ref)
    assert p.info["bayesian"]["s2"] == pytest.approx(s2)
    # the certificate is in the same units and on the right side
    assert (p.bound <= p.value if criterion == "aopt" else p.bound >= p.value)


def test_bound_not_computed_by_default_for_large_n(monkeypatch):
    import torchfield.placement.problem as core

    monkeypatch.setitem(core._AUTO_BOUND_N, "dopt", 10)  # as if N = 16 were large
    p = place_sensors(tf.grid(4), 3, restarts=0)
    assert math.isnan(p.bound) and "bound=True" in p.info["bound_reason"]
