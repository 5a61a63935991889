"""The posterior of SPEC §7: mean, std and covariance against dense numpy, draws, calibration,
bad input."""

import importlib

import numpy as np
import pytest
import torch
from dense_reference import sampled_gramian, sampled_rhs

import torchfield as tf
from torchfield.noise import choose_lam
from torchfield.posterior import posterior

# the module that reads COV_MAX_N, not tf.posterior (the function of the same name)
tp = importlib.import_module("torchfield.posterior.result")

F64 = torch.float64


def _dense(net, acc, T, rate, y, lam, sigma, prior=None):
    """Independent reference: mean, std, covariance from scipy expm sums and a dense inverse."""
    L = net.dense_laplacian().numpy()
    G = sampled_gramian(L, acc, T, rate)
    p = np.zeros(net.n) if prior is None else prior
    b = sampled_rhs(L, acc, T, rate, y)
    Ainv = np.linalg.inv(G + lam * np.eye(net.n))
    cov = sigma ** 2 / rate * Ainv
    return Ainv @ (b + lam * p), np.sqrt(np.diag(cov)), cov


CASES = {
    "grid_rows": (lambda: tf.grid(4, 5), lambda n: n.first(8)),       # whole rows -> "rows" form
    "grid_modal": (lambda: tf.grid(4, 3), lambda n: [0, 5, 10]),      # scattered -> "modal"
    "chain": (lambda: tf.chain(10), lambda n: [0, 1]),
    "ring_eigh": (lambda: tf.random_geometric(9, 0.6, seed=1), lambda n: [0, 4]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_mean_std_cov_match_a_dense_inverse(case):
    make, pick = CASES[case]
    net = make()
    acc = list(map(int, pick(net)))
    T, rate, lam, sigma = 3.0, 10.0, 1e-3, 0.02
    obs = tf.Observer(net, acc, T=T, rate=rate)
    gen = torch.Generator().manual_seed(5)
    x = torch.randn(3, net.n, generator=gen, dtype=F64)
    y = obs.observe(x, noise=sigma, generator=gen)
    prior = torch.linspace(0, 1, net.n, dtype=F64)
    post = posterior(obs, y, lam, sigma, prior=prior)
    assert post.std.shape == (net.n,) and post.mean.shape == (3, net.n) and post.shared
    for f in range(3):
        mean, std, cov = _dense(net, acc, T, rate, y[f].numpy(), lam, sigma, prior.numpy())
        np.testing.assert_allclose(post.mean[f].numpy(), mean, rtol=1e-8, atol=1e-10 * np.abs(mean).max())
        np.testing.assert_allclose(post.std.numpy(), std, rtol=1e-8)
        np.testing.assert_allclose(post.cov.numpy(), cov, rtol=1e-7, atol=1e-10 * np.abs(cov).max())
    lo, hi = post.interval(0.9)
    z = 1.6448536269514722
    torch.testing.assert_close(hi - post.mean, z * post.std.expand(3, -1), rtol=1e-12, atol=0)
    torch.testing.assert_close(post.mean - lo, z * post.std.expand(3, -1), rtol=1e-12, atol=0)


def _dense_moments(net, acc, T, rate):
    """G = sum_m w_m Phi_m^T Phi_m and W2 = sum_m w_m^2 Phi_m^T Phi_m from scipy expm
    (tests/dense_reference.py: one flow per network and T, shared by the tests)."""
    L = net.dense_laplacian().numpy()
    return sampled_gramian(L, acc, T, rate), sampled_gramian(L, acc, T, rate, power=2)


def _dense_iid(net, acc, T, rate, lam, sigma):
    """Independent reference for noise="iid": Cov(x* - x0) = sigma^2 A^-1 [sum_m w_m^2 Phi_m^T
    Phi_m + lam h I] A^-1 from scipy expm sums (no downdate formula), and its diagonal's root."""
    h = 1.0 / rate
    G, W2 = _dense_moments(net, acc, T, rate)
    Ainv = np.linalg.inv(G + lam * np.eye(net.n))
    cov = sigma ** 2 * Ainv @ (W2 + lam * h * np.eye(net.n)) @ Ainv
    return np.sqrt(np.diag(cov)), cov


@pytest.mark.parametrize("propagator", ["auto", "spectral", "expm", "chebyshev"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_iid_std_and_cov_match_a_dense_computation(case, propagator):
    """noise="iid": std and cov equal sigma^2 A^-1 [sum_m w_m^2 Phi_m^T Phi_m + lam h I] A^-1
    built from scipy expm, on every form (rows, modal, dense) and propagator; the mean is x*."""
    make, pick = CASES[case]
    net = make()
    acc = list(map(int, pick(net)))
    T, rate, sigma = 3.0, 10.0, 0.02
    obs = tf.Observer(net, acc, T=T, rate=rate, propagator=propagator)
    gen = torch.Generator().manual_seed(5)
    y = obs.observe(torch.randn(3, net.n, generator=gen, dtype=F64), noise=sigma, generator=gen)
    for lam in (1e-3, 1e-6):
        weighted = posterior(obs, y, lam, sigma)
        post = posterior(obs, y, lam, sigma, noise="iid")
        assert post.noise == "iid" and weighted.noise == "weighted" and post.shared
        std, cov = _dense_iid(net, acc, T, rate, lam, sigma)
        # lam = 1e-6: cond(A) ~ 1e6 costs the dense reference ~6 digits of its own
        rtol = 1e-8 if lam == 1e-3 else 1e-6
        np.testing.assert_allclose(post.std.numpy(), std, rtol=rtol)
        np.testing.assert_allclose(post.cov.numpy(), cov, rtol=rtol, atol=rtol * np.abs(cov).max())
        torch.testing.assert_close(post.mean, weighted.mean, rtol=0, atol=0)
        assert (post.std < weighted.std).all()  # Sigma is conservative for every robot
        _lo, hi = post.interval(0.9)
        torch.testing.assert_close(hi - post.mean, 1.6448536269514722 * post.std.expand(3, -1),
                                   rtol=1e-12, atol=0)


def test_iid_per_field_lam_and_topology_batch():
    """Per-field lam (not shared) and a topology batch: each field's iid std equals its own
    single-network, single-lam posterior, and the dense reference."""
    nets = [tf.chain(9), tf.grid(3)]
    obs = tf.Observer(nets, [0, 1], T=3.0, rate=10.0)
    gen = torch.Generator().manual_seed(4)
    y = obs.observe(torch.randn(2, 7, 9, generator=gen, dtype=F64), noise=0.01, generator=gen)
    lam = torch.logspace(-6, -2, 7, dtype=F64)  # > _FEW distinct values: the eigenvector route
    post = posterior(obs, y, lam, 0.01, noise="iid")
    assert post.std.shape == (2, 7, 9) and not post.shared and post.cov.shape == (2, 7, 9, 9)
    for g, net in enumerate(nets):
        one = tf.Observer(net, [0, 1], T=3.0, rate=10.0)
        for f in (0, 3, 6):
            single = posterior(one, y[g, f], float(lam[f]), 0.01, noise="iid")
            torch.testing.assert_close(post.std[g, f], single.std, rtol=1e-9, atol=0)
            torch.testing.assert_close(post.cov[g, f], single.cov, rtol=1e-9, atol=1e-18)
            std, _ = _dense_iid(net, [0, 1], 3.0, 10.0, float(lam[f]), 0.01)
            np.testing.assert_allclose(post.std[g, f].numpy(), std, rtol=1e-6)


def test_mean_equals_reconstruct():
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(10), T=5.0, rate=10.0)
    x = tf.gaussian_field(net.positions)
    y = obs.observe(x, noise=1e-3, generator=torch.Generator().manual_seed(0))
    post = posterior(obs, y, 1e-4, 1e-3)
    r = tf.reconstruct(obs, y, lam=1e-4, method="direct")
    torch.testing.assert_close(post.mean, r.x0, rtol=1e-9, atol=1e-12)


def test_per_field_lam_from_a_rule():
    net = tf.chain(12)
    obs = tf.Observer(net, [0, 1, 2], T=4.0, rate=10.0)
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(4, 12, generator=gen, dtype=F64) * 0.3
    y = obs.observe(x, noise=0.01, generator=gen)
    post = posterior(obs, y, "gcv", 0.01)
    c = choose_lam(obs, y, rule="gcv")
    torch.testing.assert_close(post.lam, c.lam, rtol=0, atol=0)
    assert post.rule == "gcv" and post.std.shape == (4, 12) and not post.shared
    for f in range(4):
        one = posterior(obs, y[f], float(c.lam[f]), 0.01)
        torch.testing.assert_close(post.std[f], one.std, rtol=1e-10, atol=0)
        # GCV picks lam ~ 2e-10 for some of these fields: cond(G + lam I) ~ 1e9 amplifies the
        # rounding of a batched vs a single product to ~1e-9 relative in the mean
        torch.testing.assert_close(post.mean[f], one.mean, rtol=1e-7, atol=0)
        torch.testing.assert_close(post.cov[f], one.cov, rtol=1e-9, atol=1e-16)
        mean, std, _ = _dense(net, [0, 1, 2], 4.0, 10.0, y[f].numpy(), float(c.lam[f]), 0.01)
        np.testing.assert_allclose(post.std[f].numpy(), std, rtol=1e-6)
        np.testing.assert_allclose(post.mean[f].numpy(), mean, rtol=1e-4,
                                   atol=1e-6 * np.abs(mean).max())
    # many distinct lam on the modal form: the squared-eigenvector route
    lam = torch.logspace(-5, -2, 8, dtype=F64)
    y8 = obs.observe(torch.randn(8, 12, generator=gen, dtype=F64), noise=0.01, generator=gen)
    post = posterior(obs, y8, lam, 0.01)
    for f in (0, 7):
        torch.testing.assert_close(post.std[f], posterior(obs, y8[f], float(lam[f]), 0.01).std,
                                   rtol=1e-9, atol=0)
        _, std, _ = _dense(net, [0, 1, 2], 4.0, 10.0, y8[f].numpy(), float(lam[f]), 0.01)
        np.testing.assert_allclose(post.std[f].numpy(), std, rtol=1e-6)


def test_topology_batch_gives_one_std_per_network():
    nets = [tf.chain(9), tf.grid(3)]
    obs = tf.Observer(nets, [0, 1], T=3.0, rate=10.0)
    y = obs.observe(torch.randn(2, 5, 9, dtype=F64), noise=0.01)
    post = posterior(obs, y, 1e-3, 0.01)
    assert post.std.shape == (2, 9) and post.mean.shape == (2, 5, 9)
    for g, net in enumerate(nets):
        _, std, _ = _dense(net, [0, 1], 3.0, 10.0, y[g, 0].numpy(), 1e-3, 0.01)
        np.testing.assert_allclose(post.std[g].numpy(), std, rtol=1e-8)
    lo, _hi = post.interval()
    assert lo.shape == (2, 5, 9)


def test_draws_have_the_posterior_mean_and_covariance():
    net = tf.grid(3, 2)
    obs = tf.Observer(net, [0], T=3.0, rate=10.0)
    y = obs.observe(torch.randn(2, 6, dtype=F64), noise=0.05)
    post = posterior(obs, y, 1e-2, 0.05)
    n = 40000
    s = post.sample(n, generator=torch.Generator().manual_seed(0))
    assert s.shape == (n, 2, 6)
    d = s[:, 1] - post.mean[1]
    emp = d.T @ d / n
    scale = float(post.cov.diagonal().max())
    # sampling error of a covariance entry ~ sqrt(2 / n) * scale = 0.007 scale: 6 of them
    assert float((emp - post.cov).abs().max()) < 0.045 * scale
    assert float(d.mean(0).abs().max()) < 6 * (scale / n) ** 0.5
    again = post.sample(n, generator=torch.Generator().manual_seed(0))
    assert torch.equal(s, again)


def test_iid_draws_have_the_iid_covariance():
    """sample() with noise="iid" draws from N(mean, Cov) exactly. M = 3 samples make the end
    samples' downdate large (Sigma exceeds Cov by 0.04 of the largest variance), well above the
    sampling error of 2 * 10^5 draws (sqrt(2 / n) = 0.003 of it)."""
    net = tf.grid(3, 2)
    obs = tf.Observer(net, [0], T=0.6, rate=5.0)
    y = obs.observe(torch.randn(2, 6, dtype=F64), noise=0.05)
    post = posterior(obs, y, 1e-2, 0.05, noise="iid")
    weighted = posterior(obs, y, 1e-2, 0.05)
    n = 200000
    s = post.sample(n, generator=torch.Generator().manual_seed(0))
    assert s.shape == (n, 2, 6)
    d = s[:, 1] - post.mean[1]
    emp = d.T @ d / n
    scale = float(post.cov.diagonal().max())
    assert float((emp - post.cov).abs().max()) < 0.015 * scale
    assert float((emp - weighted.cov).abs().max()) > 0.03 * scale  # the test tells them apart
    assert float(d.mean(0).abs().max()) < 6 * (scale / n) ** 0.5
    assert torch.equal(s, post.sample(n, generator=torch.Generator().manual_seed(0)))
    # per-field lam: draws of field f have field f's covariance
    lam = torch.tensor([1e-2, 1e-4], dtype=F64)
    per = posterior(obs, y, lam, 0.05, noise="iid")
    n = 100000
    s = per.sample(n, generator=torch.Generator().manual_seed(1))
    for f in range(2):
        d = s[:, f] - per.mean[f]
        scale = float(per.cov[f].diagonal().max())
        assert float((d.T @ d / n - per.cov[f]).abs().max()) < 0.02 * scale


def _coverage(net, acc, T, rate, sigma, lam, fields, seed, noise="weighted", se=False):
    """Fields from the prior x0 ~ N(0, sigma^2 h / lam I), i.i.d. noise sigma on every sample:
    the share of robot values inside their 95 % intervals, pooled. With ``se``, also its
    Monte Carlo standard error from the spread of the per-field shares (the fields are
    independent; the robots of one field are not)."""
    obs = tf.Observer(net, acc, T=T, rate=rate)
    gen = torch.Generator().manual_seed(seed)
    x0 = torch.randn(fields, net.n, generator=gen, dtype=F64) * (sigma ** 2 / rate / lam) ** 0.5
    y = obs.observe(x0, noise=sigma, generator=gen)
    post = posterior(obs, y, lam, sigma, noise=noise)
    lo, hi = post.interval(0.95)
    inside = ((x0 >= lo) & (x0 <= hi)).double()
    if se:
        return float(inside.mean()), float(inside.mean(1).std() / fields ** 0.5)
    return float(inside.mean())


@pytest.mark.parametrize("net, acc", [(tf.chain(16), [0, 1]), (tf.grid(4), [0, 1, 2, 3])],
                         ids=["chain16", "grid4"])
def test_95_percent_intervals_are_calibrated(net, acc):
    """>= 10^4 robot-draws (1024 fields x 16 robots): coverage within 94-96 %."""
    cov = _coverage(net, acc, 5.0, 10.0, 0.01, 1e-3, 1024, seed=11)
    assert 0.94 <= cov <= 0.96, cov
    pred = _predicted_coverage(net, acc, 5.0, 10.0, 0.01, 1e-3)
    assert abs(cov - pred) < 0.005, (cov, pred)  # binomial sd of 16384 draws: 0.0017


@pytest.mark.parametrize("net, acc", [(tf.chain(16), [0, 1]), (tf.grid(4), [0, 1, 2, 3])],
                         ids=["chain16", "grid4"])
def test_95_percent_iid_intervals_are_calibrated(net, acc):
    """noise="iid", >= 10^4 robot-draws (1024 fields x 16 robots) from the prior with i.i.d.
    noise on every sample: coverage within 94-96 % and within 3 Monte Carlo standard errors
    (~0.002 each) of 0.95, where the default intervals over-cover on the grid (96.0 %)."""
    cov, se = _coverage(net, acc, 5.0, 10.0, 0.01, 1e-3, 1024, seed=11, noise="iid", se=True)
    assert 0.94 <= cov <= 0.96, cov
    assert abs(cov - 0.95) < 3 * se, (cov, se)


def _predicted_coverage(net, acc, T, rate, sigma, lam, level_z=1.959963984540054):
    """The coverage the 95 % intervals must have against i.i.d. noise sigma on *every* sample.

    The error x* - x0 has covariance sigma^2 A^-1 [sum_m w_m^2 G_m + lam h I] A^-1 (A = G + lam I,
    G_m = Phi_m^T C^T C Phi_m), below Sigma = sigma^2 h A^-1 because w_0 = w_M = h/2 (SPEC §7).
    Returns the mean over robots of P(|error_i| <= z Sigma_ii^(1/2))."""
    from statistics import NormalDist

    h = 1.0 / rate
    G, W2 = _dense_moments(net, acc, T, rate)
    Ainv = np.linalg.inv(G + lam * np.eye(net.n))
    claimed = sigma ** 2 * h * np.diag(Ainv)
    true = sigma ** 2 * np.diag(Ainv @ (W2 + lam * h * np.eye(net.n)) @ Ainv)
    nd = NormalDist()
    return float(np.mean([2 * nd.cdf(level_z * np.sqrt(c / t)) - 1 for c, t in zip(claimed, true)]))


@pytest.mark.slow
@pytest.mark.parametrize("topology", ["grid", "chain"])
def test_calibration_on_the_papers_case(topology):
    """N = 100, k = 30, T = 50 s, 10 Hz; 1000 fields = 10^5 robot-draws per lam.

    Default (noise="weighted"): the empirical coverage equals the coverage predicted from the
    exact error covariance. At lam = 1e-3 it lies in 94-96 %. At the paper's lam = 1e-6 the
    grid's intervals cover 96.1 %: the half-weight of the first sample, which reads the
    accessible robots directly, makes Sigma conservative for them by far more than O(1/M) once
    the prior no longer dominates. noise="iid" lands on 95.0 % at both lam (within 3 Monte
    Carlo standard errors, ~0.0008 each)."""
    net = tf.grid(10) if topology == "grid" else tf.chain(100)
    acc = list(range(30))
    for lam in (1e-6, 1e-3):
        cov = _coverage(net, acc, 50.0, 10.0, 0.01, lam, 1000, seed=12)
        pred = _predicted_coverage(net, acc, 50.0, 10.0, 0.01, lam)
        assert abs(cov - pred) < 0.003, (lam, cov, pred)
        assert pred >= 0.95  # conservative, never over-confident
        if lam == 1e-3:
            assert 0.94 <= cov <= 0.96, (lam, cov)
        iid, se = _coverage(net, acc, 50.0, 10.0, 0.01, lam, 1000, seed=12, noise="iid", se=True)
        assert abs(iid - 0.95) < 3 * se, (lam, iid, se)
        if topology == "grid" and lam == 1e-6:
            assert cov - iid > 0.008, (cov, iid)  # 96.1 % -> 95.0 %


def test_bad_input_raises_clear_errors(monkeypatch):
    net = tf.chain(6)
    obs = tf.Observer(net, [0], T=2.0, rate=10.0)
    y = obs.observe(torch.randn(6, dtype=F64), noise=0.01)
    for bad in (0.0, -0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sigma"):
            posterior(obs, y, 1e-3, bad)
    with pytest.raises(ValueError, match="sigma"):
        posterior(obs, y, 1e-3, "unknown")  # None / "evidence": sigma by the evidence rule
    for bad in (0.0, -1e-3, float("nan")):
        with pytest.raises(ValueError, match="lam"):
            posterior(obs, y, bad, 0.01)
    with pytest.raises(TypeError, match="lam"):
        posterior(obs, y, True, 0.01)
    with pytest.raises(ValueError, match="unknown rule"):
        posterior(obs, y, "best", 0.01)
    with pytest.raises(TypeError, match="Observer"):
        posterior(None, y, 1e-3, 0.01)
    for bad in ("gaussian", "IID", ""):
        with pytest.raises(ValueError, match="noise model.*weighted.*iid"):
            posterior(obs, y, 1e-3, 0.01, noise=bad)
    for bad in (None, 1, True):
        with pytest.raises(TypeError, match="noise"):
            posterior(obs, y, 1e-3, 0.01, noise=bad)
    with pytest.raises(ValueError, match="unmet"):
        posterior(obs, y, 1e-3, 0.01, unmet="largest")
    # unmet reaches choose_lam: sigma 10^4 below the data's noise meets no discrepancy bound
    with pytest.raises(ValueError, match="discrepancy.*1/1 field"):
        posterior(obs, y, "discrepancy", 1e-6, unmet="error")
    post = posterior(obs, y, 1e-3, 0.01)
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="level"):
            post.interval(bad)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="draws"):
            post.sample(bad)
    monkeypatch.setattr(tp, "COV_MAX_N", 4)
    assert post.cov is None
    with pytest.raises(ValueError, match="covariance"):
        post.covariance()
    iid = posterior(obs, y, 1e-3, 0.01, noise="iid")
    assert iid.cov is None and "noise=iid" in repr(iid)
    with pytest.raises(ValueError, match="covariance"):
        iid.covariance()


# ------------------------------------------------------------------ the low-rank route
@pytest.mark.parametrize("noise", ["weighted", "iid"])
@pytest.mark.parametrize("case", ["grid", "rgg"])
def test_lowrank_route_is_within_its_stated_error(case, noise):
    if case == "grid":
        net, acc, prop = tf.grid(10), list(range(0, 100, 9)), "spectral"
    else:
        net, acc, prop = tf.random_geometric(120, 0.18, seed=4), [0, 9, 21, 33], "chebyshev"
    obs = tf.Observer(net, acc, T=20.0, rate=10.0, propagator=prop)
    gen = torch.Generator().manual_seed(2)
    y = obs.observe(torch.randn(3, net.n, generator=gen, dtype=F64), noise=0.01, generator=gen)
    lam = torch.tensor([1e-3, 1e-2, 3e-4], dtype=F64)
    exact = posterior(obs, y, lam, 0.01, noise=noise, route="exact")
    low = posterior(obs, y, lam, 0.01, noise=noise, route="lowrank")
    assert low.info["route"] == "lowrank" and low.info["rank"] < net.n
    assert low.std_error.shape == (3,) and (low.std_error > 0).all() and (low.std_error < 0.05).all()
    rel = ((low.std - exact.std).abs() / exact.std).amax(-1)
    assert (rel <= low.std_error).all()  # the bound holds, field by field
    # the mean is CG on G itself: certified, and within its bound of the exact one
    dist = (low.mean - exact.mean).norm(dim=-1) / exact.mean.norm(dim=-1)
    assert (dist <= low.info["mean_error_bound"] + 1e-13).all() and (low.info["mean_error_bound"] < 1e-6).all()
    assert exact.info["route"] == "exact"
    if obs.propagator.exact:
        assert (exact.std_error == 0).all()
    else:  # chebyshev: its products are G's to tol per unit time
        assert (exact.std_error > 0).all() and (exact.std_error < 1e-6).all()
    # covariance and draws come from the same rank-r Gramian
    C = low.covariance()
    np.testing.assert_allclose(torch.diagonal(C, dim1=-2, dim2=-1).sqrt().numpy(), low.std.numpy(), rtol=1e-10)
    rel_c = (C - exact.covariance()).abs().max() / exact.covariance().abs().max()
    assert float(rel_c) <= 2 * float(low.std_error.max())
    draws = low.sample(3000, generator=torch.Generator().manual_seed(4))
    emp = draws[:, 1].std(0)
    assert float(((emp - low.std[1]) / low.std[1]).abs().median()) < 0.03  # ~1/sqrt(2 n) Monte Carlo


def test_lowrank_route_with_a_rule_and_a_shared_lam():
    net = tf.grid(10)
    obs = tf.Observer(net, list(range(0, 100, 9)), T=20.0, rate=10.0)
    y = obs.observe(tf.gaussian_field(net.positions).expand(2, -1), noise=0.01,
                    generator=torch.Generator().manual_seed(1))
    low = posterior(obs, y, "gcv", 0.01, route="lowrank")
    assert low.choice.info["route"] == "lowrank" and low.rule == "gcv"
    exact = posterior(obs, y, low.lam, 0.01, route="exact")
    rel = ((low.std - exact.std).abs() / exact.std).amax(-1)
    assert (rel <= low.std_error).all()
    one = posterior(obs, y, 1e-3, 0.01, route="lowrank")
    assert one.shared and one.std.shape == (net.n,) and one.std_error.shape == (2,)


def test_exact_route_std_error_covers_a_polynomial_propagators_tolerance():
    net = tf.random_geometric(30, 0.35, seed=2)
    acc = [0, 7, 19]
    T, rate, lam, sigma = 20.0, 10.0, 1e-2, 0.01
    obs = tf.Observer(net, acc, T=T, rate=rate, propagator="chebyshev", tol=1e-3)
    y = obs.observe(torch.ones(net.n, dtype=F64), noise=sigma, generator=torch.Generator().manual_seed(0))
    post = posterior(obs, y, lam, sigma, route="exact")
    _, std, _ = _dense(net, acc, T, rate, y.numpy(), lam, sigma)  # the true G
    rel = np.abs(post.std.numpy() - std).max() / std.min()
    assert 0 < rel <= float(post.std_error)


def test_the_iid_downdate_slack_holds_and_is_tight():
    """The bound on the downdate's root (low-rank iid std_error) against dense numbers: it holds
    for random A, A_r = A - D (0 <= D <= gap) and E with E E^T <= (4/h) A, and for one robot
    with E at its largest it is attained to sqrt(lam / (lam + gap)) (so no smaller constant holds)."""
    from torchfield.posterior import downdate_slack

    h, lam = 0.1, 1.0
    for gap in (1e-4, 1e-2):
        A, Ar = lam + gap, lam  # G = gap, G_r = 0
        E = 2.0 * (A / h) ** 0.5  # E E^T = (4/h) A
        actual = abs(E / A - E / Ar)
        slack = float(downdate_slack(torch.tensor(gap), torch.tensor(lam), torch.tensor(1 / Ar), h))
        assert actual <= slack <= actual * 1.001 / (lam / (lam + gap)) ** 0.5
    rng = np.random.default_rng(0)
    for _ in range(20):
        n, gap = 6, 10.0 ** rng.uniform(-4, -1)
        Q = rng.standard_normal((n, n))
        G = Q @ Q.T / n
        Dq = rng.standard_normal((n, n))
        D = Dq @ Dq.T
        D *= gap / np.linalg.eigvalsh(D).max()
        A, Ar = G + lam * np.eye(n), G - D + lam * np.eye(n)
        # E with E E^T = (4/h) A scaled by a random factor <= 1
        E = np.linalg.cholesky(A) * 2 / h ** 0.5 * rng.uniform(0.1, 1.0)
        Ai, Ari = np.linalg.inv(A), np.linalg.inv(Ar)
        actual = np.linalg.norm(E.T @ (Ai - Ari), axis=0)
        slack = downdate_slack(torch.tensor(gap), torch.tensor(lam), torch.tensor(np.diag(Ari)), h).numpy()
        assert (actual <= slack * (1 + 1e-12)).all()
