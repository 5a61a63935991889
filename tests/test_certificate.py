"""The certificate of :func:`torchfield.reconstruct` against an independent dense x*: early-stopped
solves from far starts, and fields in the dtype's subnormal range.

``error_bound`` claims ``||x0 - x*|| / ||x*||``; here x* is a float64 numpy solve of
``(G + lam I) x = b`` with G and b summed from scipy's expm (tests/dense_reference.py).
"""

import os
import warnings
from functools import lru_cache

import numpy as np
import pytest
import torch
from dense_reference import chain_minimiser, sampled_gramian, sampled_rhs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchfield as tf

settings.register_profile("certificate", max_examples=25, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("certificate-slow", max_examples=300, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
_PROFILE = "certificate-slow" if os.environ.get("HYPOTHESIS_PROFILE") == "slow" else "certificate"

NETWORKS = {"chain30": (lambda: tf.chain(30), [0]), "grid5": (lambda: tf.grid(5), [0, 1, 2, 3, 4])}
T, RATE = 5.0, 10.0


@lru_cache(maxsize=None)
def _case(name, dtype=torch.float64):
    """(observer, y) of a Gaussian field on ``name``, and the scipy G and b of that very y."""
    make, acc = NETWORKS[name]
    net = make()
    obs = tf.Observer(net, acc, T=T, rate=RATE, dtype=dtype)
    y = obs.observe(tf.gaussian_field(net.positions).to(dtype))
    L = net.dense_laplacian().numpy()
    G = sampled_gramian(L, np.asarray(acc), T, RATE)
    b = sampled_rhs(L, np.asarray(acc), T, RATE, y.double().numpy())
    return obs, y, G, b


def _xstar(G, b, lam):
    return np.linalg.solve(G + lam * np.eye(len(G)), b)


def _far_start_holds(name, method, scale, max_iter, lam, seed, dtype=torch.float64):
    """Run one early-stopped solve from ``scale * randn``; return (true distance, bound)."""
    obs, y, G, b = _case(name, dtype)
    xstar = _xstar(G, b, lam)
    start = scale * torch.randn(obs.n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tf.AccuracyWarning)
        res = tf.reconstruct(obs, y, lam, method=method, x_init=start.to(dtype), max_iter=max_iter)
    dist = np.linalg.norm(res.x0.double().numpy() - xstar) / np.linalg.norm(xstar)
    bound = float(res.error_bound)
    assert bound >= dist or bound == np.inf, (name, method, scale, max_iter, lam, dist, bound)
    if dist > 1e-3:
        assert not res.converged.item()
    return dist, bound


@pytest.mark.parametrize("scale", [1.0, 10.0, 100.0, 1e3, 1e4])
@pytest.mark.parametrize("method", ["cg", "lbfgs", "adam"])
def test_an_early_stopped_solve_from_a_far_start_never_claims_too_little(method, scale):
    """Stopped after 1-10 iterations from ``scale * randn`` (x* is of order 1): the iterate is up
    to ~1e4 x* away, its norm far above ||x*||, and the bound must still cover the distance; the
    relative bound divides by ``||x|| - dist`` (a lower bound on ||x*||), not by ||x||."""
    finite = 0
    for name in NETWORKS:
        for lam in (1e-6, 1e-2):
            for max_iter in (1, 3, 10):
                _, bound = _far_start_holds(name, method, scale, max_iter, lam, seed=max_iter)
                finite += np.isfinite(bound)
    if method == "cg" and scale == 1.0:
        assert finite  # some bounds are finite, so the test sees more than inf


@settings(parent=settings.get_profile(_PROFILE))
@given(name=st.sampled_from(sorted(NETWORKS)), method=st.sampled_from(["cg", "lbfgs", "adam"]),
       scale=st.sampled_from([1.0, 10.0, 100.0, 1e3, 1e4]), max_iter=st.integers(1, 12),
       lam=st.sampled_from([1e-6, 1e-3, 1e-1]), seed=st.integers(0, 2**16),
       dtype=st.sampled_from([torch.float64, torch.float32]))
def test_far_starts_tell_the_truth_property(name, method, scale, max_iter, lam, seed, dtype):
    _far_start_holds(name, method, scale, max_iter, lam, seed, dtype)


# ------------------------------------------------------------------ the subnormal range
def _subnormal_case(dtype, factor):
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(8), T=T, rate=RATE, dtype=dtype)
    y = obs.observe(tf.gaussian_field(net.positions).to(dtype)) * factor
    L = net.dense_laplacian().numpy()
    acc = obs.accessible.numpy()
    # x* of that very y, in float64: exact powers of two keep numpy away from its own subnormals
    up = 2.0 ** 200 if dtype == torch.float32 else 2.0 ** 1000
    yu = y.double().numpy() * up
    xstar = _xstar(sampled_gramian(L, acc, T, RATE), sampled_rhs(L, acc, T, RATE, yu), 1e-6)
    return obs, y, xstar, up


@pytest.mark.parametrize("method", ["auto", "cg"])
def test_float32_data_in_the_subnormal_range_are_not_certified_beyond_their_precision(method):
    """float32 data ~1e-43 (subnormal: a few significant bits): the minimiser of that very y has
    no float32 representation closer than ~1e-3 relative, so ``converged`` may not be True and the
    bound must cover the distance (it said 5e-7 and converged while 1.4e-3 away)."""
    obs, y, xstar, up = _subnormal_case(torch.float32, 1e-42)
    assert bool((y.abs() < torch.finfo(torch.float32).tiny).all())
    with pytest.warns(tf.AccuracyWarning, match="subnormal"):
        res = tf.reconstruct(obs, y, lam=1e-6, method=method)
    assert res.info["refine"] or method == "auto"
    dist = np.linalg.norm(res.x0.double().numpy() * up - xstar) / np.linalg.norm(xstar)
    assert dist > 1e-3  # float32 cannot hold this x* any closer ...
    assert float(res.error_bound) >= dist and not res.converged.item()  # ... and it says so
    # the same field in float64 units holds it: certified, to the solve's own accuracy
    res64 = tf.reconstruct(obs.astype(torch.float64), y.double(), lam=1e-6, method=method)
    d64 = np.linalg.norm(res64.x0.numpy() * up - xstar) / np.linalg.norm(xstar)
    assert res64.converged.item() and d64 <= float(res64.error_bound) <= 1e-6


@pytest.mark.parametrize("factor", [1e-310, 1e-318, 1e-322])
def test_float64_fields_in_the_subnormal_range_keep_a_true_bound(factor):
    """The same for float64 (below 2.2e-308): the bound covers the rounding of x0 to subnormals."""
    obs, y, xstar, up = _subnormal_case(torch.float64, factor)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tf.AccuracyWarning)
        res = tf.reconstruct(obs, y, lam=1e-6)
    dist = np.linalg.norm(res.x0.numpy() * up - xstar) / np.linalg.norm(xstar)
    assert float(res.error_bound) >= dist
    assert res.converged.item() == (float(res.error_bound) <= 1e-3)
    if factor == 1e-322:
        assert dist > 1e-3 and not res.converged.item()


def test_float64_data_for_a_float32_observer_are_scaled_before_the_cast():
    """float64 data ~1e-43 given to a float32 observer: scaled by a power of two before the cast
    (which would round them to subnormals of a few bits), so the bound holds against the exact
    minimiser of the float64 data themselves; a field of ordinary size in the same batch is
    certified as it would be alone, and data beyond float32's range say so instead of being
    called NaN/inf."""
    obs, _, _, _ = _subnormal_case(torch.float32, 1.0)
    y64 = obs.astype(torch.float64).observe(tf.gaussian_field(obs.network.positions))
    L, acc = obs.network.dense_laplacian().numpy(), obs.accessible.numpy()
    G = sampled_gramian(L, acc, T, RATE)
    for factor, up in ((1e-42, 2.0 ** 140), (1e-300, 2.0 ** 997)):
        y = torch.stack([y64 * factor, y64])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tf.AccuracyWarning)
            res = tf.reconstruct(obs, y, lam=1e-6)
        for b, u in enumerate((up, 1.0)):
            xstar = _xstar(G, sampled_rhs(L, acc, T, RATE, y[b].numpy() * u), 1e-6)
            dist = np.linalg.norm(res.x0[b].double().numpy() * u - xstar) / np.linalg.norm(xstar)
            assert float(res.error_bound[b]) >= dist, (factor, b, dist, float(res.error_bound[b]))
        assert not res.converged[0] and res.converged[1] and float(res.error_bound[1]) < 1e-6
    with pytest.warns(tf.AccuracyWarning, match="exceeds the range of float32"):
        res = tf.reconstruct(obs, y64 * 1e39, lam=1e-6)
    assert not res.converged.item() and float(res.error_bound) == np.inf


@pytest.mark.parametrize("dtype, factor", [(torch.float32, 1e-44), (torch.float32, 1e-40),
                                           (torch.float32, 1e-38), (torch.float32, 1e37),
                                           (torch.float64, 1e-320), (torch.float64, 1e-312),
                                           (torch.float64, 1e307)])
def test_every_method_keeps_a_true_bound_at_the_edges_of_the_range(dtype, factor):
    """Data near the under- and overflow of their own dtype, every method (float32 with and
    without refinement): the bound covers the distance to the exact minimiser of that very y,
    and ``converged`` never stands for more than ``max_error_bound``."""
    obs, y, xstar, up = _subnormal_case(dtype, 1.0)
    y = y * factor
    e = -int(np.floor(np.log2(factor)))  # the data in units of 2^-e: exact
    L, acc = obs.network.dense_laplacian().numpy(), obs.accessible.numpy()
    xstar = _xstar(sampled_gramian(L, acc, T, RATE),
                   sampled_rhs(L, acc, T, RATE, np.ldexp(y.double().numpy(), e)), 1e-6)
    runs = [("auto", None), ("cg", None), ("direct", None), ("lbfgs", None), ("adam", None)]
    if dtype == torch.float32:
        runs += [("auto", False), ("cg", False)]
    for method, refine in runs:
        opts = {"max_iter": 300} if method == "adam" else {"max_iter": 100} if method == "lbfgs" else {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tf.AccuracyWarning)
            res = tf.reconstruct(obs, y, lam=1e-6, method=method, refine=refine, **opts)
        bound = float(res.error_bound)
        if not torch.isfinite(res.x0).all():
            assert bound == np.inf and not res.converged.item()
            continue
        dist = np.linalg.norm(np.ldexp(res.x0.double().numpy(), e) - xstar) / np.linalg.norm(xstar)
        assert bound >= dist, (method, refine, dist, bound)
        assert not res.converged.item() or (bound <= 1e-3 and dist <= 1e-3)


@pytest.mark.parametrize("lam", [50.0, 1000.0])
def test_a_hundred_thousand_samples_keep_a_true_bound(lam):
    # the data term sums 1e5 samples: in one float64 GEMM it was off by more than the bound
    n, acc, rate, T = 3, [0], 1000.0, 100.0
    obs = tf.Observer(tf.chain(n), acc, T=T, rate=rate)
    rng = np.random.default_rng(1)
    y = obs.observe(torch.from_numpy(1.0 + 0.01 * rng.standard_normal(n)))
    y = y + 0.3 * torch.from_numpy(rng.standard_normal(tuple(y.shape)))
    t = np.arange(obs.M + 1) / rate
    xs = chain_minimiser(n, acc, [t], [y[:, 0].numpy()], lam)
    res = tf.reconstruct(obs, y, lam=lam)
    assert bool(res.converged)
    assert np.linalg.norm(res.x0.numpy() - xs) / np.linalg.norm(xs) <= float(res.error_bound)


@pytest.mark.parametrize("lam", [50.0, 200.0])
def test_long_per_robot_runs_keep_a_true_bound(lam):
    # per-robot times (SPEC §13): 20 000 and 12 000 samples, the Gramian and b summed over them
    n, acc = 4, [0, 3]
    times = [np.arange(20001) / 250.0, np.arange(1, 12001) / 150.0 + 1e-4]
    obs = tf.Observer(tf.chain(n), acc, times=times)
    rng = np.random.default_rng(1)
    y = obs.observe(torch.from_numpy(1.0 + 0.01 * rng.standard_normal(n)))
    y = torch.where(torch.isnan(y), y, y + 0.3 * torch.from_numpy(rng.standard_normal(tuple(y.shape))))
    rows = [y[np.searchsorted(obs.times.numpy(), t), a].numpy() for a, t in enumerate(times)]
    xs = chain_minimiser(n, acc, times, rows, lam)
    res = tf.reconstruct(obs, y, lam=lam)
    assert bool(res.converged)
    assert np.linalg.norm(res.x0.numpy() - xs) / np.linalg.norm(xs) <= float(res.error_bound)


def test_a_stepping_propagator_counts_the_rounding_of_every_step():
    # expm steps 1e5 samples: each product rounds, and the flow carries every rounding on
    n, acc, rate, T, lam = 4, [0, 3], 500.0, 200.0, 1000.0
    obs = tf.Observer(tf.chain(n), acc, T=T, rate=rate, propagator="expm")
    rng = np.random.default_rng(1)
    y = obs.observe(torch.from_numpy(1.0 + 0.01 * rng.standard_normal(n)))
    y = y + 0.3 * torch.from_numpy(rng.standard_normal(tuple(y.shape)))
    t = np.arange(obs.M + 1) / rate
    xs = chain_minimiser(n, acc, [t, t], [y[:, 0].numpy(), y[:, 1].numpy()], lam)
    res = tf.reconstruct(obs, y, lam=lam)
    assert np.linalg.norm(res.x0.numpy() - xs) / np.linalg.norm(xs) <= float(res.error_bound)
