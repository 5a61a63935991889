"""Noise-aware placement with a smooth prior (SPEC §8, "Smooth priors") against dense numpy.

References, independent of torchfield's modal bases, time kernel and low-rank factors: every
robot's sampled Gramian share ``G_i = sum_m w_m E_m[i]^T E_m[i]`` from numpy's eigh of L
(``E_m = U exp(-t_m Lambda) U^T``), the squared-exponential covariance written out from the
positions, the posterior precision ``G_S / s2 + C^-1`` (``s2 = sigma^2 / rate``) with numpy's
inverse and eigvalsh, and exhaustive enumeration of every k-set.
"""

from __future__ import annotations

import doctest
import itertools

import numpy as np
import pytest
import torch
from conftest import trapezoid

import torchfield as tf
from torchfield.placement import place_sensors, placement_criterion, prior_covariance

T, RATE = 50.0, 10.0
SIGMA, TAU, ELL = 0.05, 0.5, 0.3
S2 = SIGMA**2 / RATE
EPS = np.finfo(float).eps
BAYES = {"sigma": SIGMA, "prior_std": TAU, "prior_length": ELL}


def _nets():
    # rgg(9): no symmetry, so the optimum is unique; grid(3) and chain(9) have exact ties
    return {"rgg9": tf.random_geometric(9, 0.5, seed=2), "grid3": tf.grid(3), "chain9": tf.chain(9)}


_CACHE: dict = {}


def _model(name):
    """(net, G_i (N, N, N), C (N, N)) by numpy alone."""
    if name not in _CACHE:
        net = _nets()[name]
        L = net.dense_laplacian().numpy()
        lam_, U = np.linalg.eigh(L)
        M = round(T * RATE)
        w = trapezoid(M, RATE)
        t = np.arange(M + 1) / RATE
        E = np.einsum("ia,ma,ja->mij", U, np.exp(-np.outer(t, np.clip(lam_, 0, None))), U)
        Gi = np.einsum("m,mia,mib->iab", w, E, E)
        P = net.positions.numpy()
        d2 = ((P[:, None, :] - P[None, :, :]) ** 2).sum(-1)
        C = TAU**2 * (np.exp(-d2 / (2 * ELL**2)) + 1e-6 * np.eye(net.n))
        _CACHE[name] = (net, Gi, C)
    return _CACHE[name]


def _precision(Gi, C, S):
    return Gi[list(S)].sum(0) / S2 + np.linalg.inv(C)


def _crit(Pm, criterion):
    ev = np.linalg.eigvalsh(Pm)
    return {"dopt": np.log(ev).sum(), "aopt": (1.0 / ev).sum(), "eopt": ev[0]}[criterion]


def _tol(Gi, C, S, criterion):
    """Rounding bound for two float64 evaluations of the criterion on ``S``.

    The posterior precision carries rounding ``delta = 16 N eps (||G_S|| / s2 + cond(C) ||C^-1||)``
    in the spectral norm (the Gramian's sums, and the inverse of C); to first order it moves
    log det by ``delta tr P^-1``, tr P^-1 by ``delta tr P^-2`` and lambda_min by ``delta``.
    """
    n = C.shape[0]
    Pm = _precision(Gi, C, S)
    Ci = np.linalg.inv(C)
    delta = 16 * n * EPS * (np.linalg.norm(Gi[list(S)].sum(0), 2) / S2
                            + np.linalg.cond(C) * np.linalg.norm(Ci, 2))
    ev = np.linalg.eigvalsh(Pm)
    first = {"dopt": (1 / ev).sum(), "aopt": (1 / ev**2).sum(), "eopt": 1.0}[criterion]
    return 2 * delta * first + 64 * EPS * abs(_crit(Pm, criterion))


def _exhaustive(Gi, C, k, criterion):
    subs = list(itertools.combinations(range(C.shape[0]), k))
    vals = np.array([_crit(_precision(Gi, C, S), criterion) for S in subs])
    best = int(np.argmin(vals) if criterion == "aopt" else np.argmax(vals))
    return subs, vals, best


# ------------------------------------------------------------------------- the prior
def test_prior_covariance_is_the_squared_exponential_with_jitter():
    net, _, C = _model("rgg9")
    got = prior_covariance(net, ELL, TAU).numpy()
    np.testing.assert_allclose(got, C, rtol=4 * EPS, atol=0)
    assert np.allclose(got, got.T) and np.linalg.eigvalsh(got)[0] > 0


def test_priors_docstring_examples_run():
    from torchfield.placement import priors

    res = doctest.testmod(priors, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.failed == 0 and res.attempted > 0


# ------------------------------------------------------------------ criterion values
@pytest.mark.parametrize("name", ["rgg9", "grid3"])
@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
def test_criterion_equals_dense_numpy(name, criterion):
    """placement_criterion with prior_length = the criterion of G_S / s2 + C^-1 (numpy), on
    every 3-set; and a placement's value is that of its set."""
    net, Gi, C = _model(name)
    subs = list(itertools.combinations(range(net.n), 3))
    got = placement_criterion(net, torch.tensor(subs), criterion, T, RATE, **BAYES).numpy()
    for S, v in zip(subs, got):
        ref = _crit(_precision(Gi, C, S), criterion)
        assert abs(v - ref) <= _tol(Gi, C, S, criterion), (S, v, ref)
    p = place_sensors(net, 3, criterion=criterion, T=T, rate=RATE, **BAYES)
    S = p.accessible.tolist()
    assert abs(p.value - _crit(_precision(Gi, C, S), criterion)) <= _tol(Gi, C, S, criterion)
    assert np.isnan(p.lam) and p.info["bayesian"]["prior"] == "squared-exponential"
    assert p.info["bayesian"]["prior_length"] == ELL and p.info["bayesian"]["s2"] == pytest.approx(S2)


@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
def test_prior_cov_is_the_same_prior(criterion):
    """prior_cov=C gives what prior_length gives for that C; prior_cov = tau^2 I gives the white
    Bayesian criteria of SPEC §7 (the same values)."""
    net, _, C = _model("rgg9")
    a = place_sensors(net, 3, criterion=criterion, **BAYES)
    b = place_sensors(net, 3, criterion=criterion, sigma=SIGMA, prior_cov=C)
    assert a.accessible.tolist() == b.accessible.tolist()
    assert b.value == pytest.approx(a.value, rel=1e-10) and b.info["bayesian"]["prior"] == "covariance"
    w = place_sensors(net, 3, criterion=criterion, sigma=SIGMA, prior_std=TAU)
    c = place_sensors(net, 3, criterion=criterion, sigma=SIGMA, prior_cov=TAU**2 * np.eye(net.n))
    # (white A-optimal values of different sets can agree to rounding here: compare values)
    assert c.value == pytest.approx(w.value, rel=1e-10)
    assert float(placement_criterion(net, w.accessible, criterion, T, RATE, sigma=SIGMA,
                                     prior_cov=TAU**2 * np.eye(net.n))) == pytest.approx(w.value,
                                                                                        rel=1e-10)


def test_aopt_value_is_the_expected_squared_error_of_the_posterior_mean():
    """x_hat = (G + Lam)^-1 (b + Lam x_prior), Lam = s2 C^-1, b = G x0 + e with Cov e = s2 G
    (SPEC §7's Bayesian reading): E ||x_hat - x0||^2 over x0 ~ N(x_prior, C) and the noise is
    tr((A^-1 Lam) C (A^-1 Lam)^T) + s2 tr(A^-1 G A^-1), and equals the aopt value."""
    net, Gi, C = _model("rgg9")
    S = [1, 4, 7]
    G = Gi[S].sum(0)
    Lam = S2 * np.linalg.inv(C)
    Ai = np.linalg.inv(G + Lam)
    bias = Ai @ Lam
    mse = np.trace(bias @ C @ bias.T) + S2 * np.trace(Ai @ G @ Ai)
    v = float(placement_criterion(net, S, "aopt", T, RATE, **BAYES))
    assert v == pytest.approx(mse, rel=1e-9)


# --------------------------------------------------------------- greedy vs enumeration
@pytest.mark.parametrize("name", ["rgg9", "grid3", "chain9"])
@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
def test_greedy_steps_are_the_best_augmentations(name, criterion):
    """Each greedy step (refine=None) adds a robot whose criterion is the best over every
    augmentation of the previous set, by enumeration in numpy (ties: any of the tied)."""
    net, Gi, C = _model(name)
    p = place_sensors(net, 3, criterion=criterion, refine=None, bound=False, **BAYES)
    order = p.order.tolist()
    for t in range(3):
        prev = order[:t]
        vals = {j: _crit(_precision(Gi, C, prev + [j]), criterion) for j in range(net.n)
                if j not in prev}
        best = min(vals.values()) if criterion == "aopt" else max(vals.values())
        tol = _tol(Gi, C, order[:t + 1], criterion)
        assert abs(vals[order[t]] - best) <= tol, (t, order, vals[order[t]], best)
        # the greedy's running value (history) is the criterion of its prefix
        assert abs(float(p.history[t]) - vals[order[t]]) <= tol


@pytest.mark.parametrize("k", [2, 3])
def test_d_greedy_finds_the_exhaustive_optimum(k):
    """rgg(9) (no ties): the D-optimal greedy alone gives the best k-set over all C(9, k)."""
    net, Gi, C = _model("rgg9")
    subs, _, best = _exhaustive(Gi, C, k, "dopt")
    p = place_sensors(net, k, criterion="dopt", refine=None, bound=False, **BAYES)
    assert tuple(p.accessible.tolist()) == subs[best]


@pytest.mark.parametrize("name", ["rgg9", "grid3", "chain9"])
@pytest.mark.parametrize("k", [2, 3])
@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
def test_default_reaches_the_exhaustive_optimum_and_the_bound_brackets_it(name, k, criterion):
    net, Gi, C = _model(name)
    subs, vals, best = _exhaustive(Gi, C, k, criterion)
    p = place_sensors(net, k, criterion=criterion, bound=True, **BAYES)
    S = tuple(p.accessible.tolist())
    tol = _tol(Gi, C, S, criterion)
    assert abs(vals[subs.index(S)] - vals[best]) <= tol + _tol(Gi, C, subs[best], criterion)
    if criterion == "aopt":
        assert p.bound <= vals[best] + tol
    else:
        assert p.bound >= vals[best] - tol
    assert p.gap >= 0


# -------------------------------------------------------------------- the search paths
@pytest.mark.parametrize("criterion", ["dopt", "aopt"])
def test_lazy_refresh_and_incremental_agree(criterion):
    net = tf.random_geometric(16, 0.45, seed=1)
    kw = dict(criterion=criterion, refine=None, bound=False, **BAYES)
    a = place_sensors(net, 5, **kw)
    b = place_sensors(net, 5, lazy=True, **kw)
    c = place_sensors(net, 5, refresh=1, **kw)
    for q in (b, c):
        assert q.value == pytest.approx(a.value, rel=1e-10)
        assert q.accessible.tolist() == a.accessible.tolist()
    f = place_sensors(net, 5, fixed=[3], candidates=list(range(3, 16)), **kw)
    assert f.order[0] == 3 and min(f.accessible.tolist()) >= 3
    assert f.value == pytest.approx(float(placement_criterion(net, f.accessible, criterion, T, RATE,
                                                              **BAYES)), rel=1e-10)


def test_fast_transform_path_agrees_with_dense_gains():
    """chain(256) (N >= 200: products with V by the DCT) against the lazy greedy's dense gains."""
    net = tf.chain(256)
    prior = {"sigma": 0.01, "prior_std": 0.3, "prior_length": 0.1}
    a = place_sensors(net, 3, criterion="aopt", refine=None, bound=False, **prior)
    b = place_sensors(net, 3, criterion="aopt", refine=None, bound=False, lazy=True, **prior)
    assert a.value == pytest.approx(b.value, rel=1e-9)  # (mirror-image ties may swap robots)
    exact = float(placement_criterion(net, a.accessible, "aopt", T, RATE, **prior))
    assert a.value == pytest.approx(exact, rel=1e-9)


def test_topology_batch_uses_each_networks_positions():
    nets = [tf.random_geometric(16, 0.45, seed=s) for s in (1, 2)]
    batch = place_sensors(nets, 4, criterion="aopt", refine=None, bound=False, **BAYES)
    for net, p in zip(nets, batch):
        q = place_sensors(net, 4, criterion="aopt", refine=None, bound=False, **BAYES)
        assert p.accessible.tolist() == q.accessible.tolist()
        assert p.value == pytest.approx(q.value, rel=1e-10)


def test_constraints_hold_with_a_prior():
    net = tf.grid(4)
    p = place_sensors(net, 3, criterion="aopt", min_distance=0.5, **BAYES)
    pos = net.positions[p.accessible]
    assert float(torch.pdist(pos).min()) >= 0.5 - 1e-12


# --------------------------------------------------------------------------- bad input
_BAD = [
    ({"prior_length": 0.2}, ValueError, "only enters the Bayesian"),
    ({"prior_cov": np.eye(9)}, ValueError, "only enters the Bayesian"),
    ({"prior_std": 0.3}, ValueError, "only enters the Bayesian"),
    ({"sigma": 0.01, "prior_length": 0.0}, ValueError, "prior_length"),
    ({"sigma": 0.01, "prior_length": float("nan")}, ValueError, "prior_length"),
    ({"sigma": 0.01, "prior_length": "0.2"}, TypeError, "prior_length"),
    ({"sigma": 0.01, "prior_length": 0.2, "prior_std": -1.0}, ValueError, "prior_std"),
    ({"sigma": 0.01, "prior_length": 0.2, "prior_cov": np.eye(9)}, ValueError, "not both"),
    ({"sigma": 0.01, "prior_cov": np.eye(9), "prior_std": 0.3}, ValueError, "already carries"),
    ({"sigma": 0.01, "prior_cov": np.eye(8)}, ValueError, "shape"),
    ({"sigma": 0.01, "prior_cov": np.triu(np.ones((9, 9)))}, ValueError, "symmetric"),
    ({"sigma": 0.01, "prior_cov": -np.eye(9)}, ValueError, "positive definite"),
    ({"sigma": 0.01, "prior_cov": np.full((9, 9), np.nan)}, ValueError, "non-finite"),
    ({"sigma": 0.01, "prior_cov": "identity"}, TypeError, "prior_cov"),
    ({"sigma": 0.01, "prior_length": 0.2, "lam": 1e-3}, ValueError, "either lam or sigma"),
    ({"sigma": 0.01, "prior_length": 0.2, "criterion": "trace"}, ValueError, "no noise model"),
]


@pytest.mark.parametrize("kwargs, exc, match", _BAD)
def test_bad_input(kwargs, exc, match):
    net = tf.grid(3)
    with pytest.raises(exc, match=match):
        place_sensors(net, 2, **kwargs)
    crit = kwargs.pop("criterion", "dopt")
    with pytest.raises(exc, match=match):
        placement_criterion(net, [0, 1], crit, **kwargs)


def test_prior_covariance_bad_input():
    with pytest.raises(TypeError, match="Network"):
        prior_covariance(np.zeros((3, 2)), 0.2)
    with pytest.raises(ValueError, match="prior_length"):
        prior_covariance(tf.grid(3), -0.2)
    with pytest.raises(ValueError, match="prior_std"):
        prior_covariance(tf.grid(3), 0.2, std=0.0)
