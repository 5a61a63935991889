"""The kernel-SVD route of the lam rules and the posterior (torchfield.normal.svd) against the
exact dense route (eigh of the dense G): small N with r k < N, random robots."""

import warnings

import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import trapezoid

import torchfield as tf
import torchfield.plan as tfplan
from torchfield import noise
from torchfield.noise import RULES, choose_lam, resolve_route, route_reason, svd_gram
from torchfield.normal.svd import KernelSVDGram
from torchfield.posterior import posterior

F64 = torch.float64
T, RATE = 20.0, 10.0
CASES = {  # r k < N in both: the route's own territory
    "grid-spectral": (lambda: tf.grid(12), 6, "spectral"),
    "rgg-eigh": (lambda: tf.random_geometric(200, 0.13, seed=3), 5, "eigh"),
}


def _dense_gramian(L, acc, T, rate):
    """Independent sampled Gramian: sum_m w_m E^m[acc]^T E^m[acc] with E = expm(-L h) (scipy),
    one matrix exponential stepped M times."""
    M = round(T * rate)
    w = trapezoid(M, rate)
    E1 = scipy.linalg.expm(-np.asarray(L, dtype=float) / rate)
    E = np.eye(L.shape[0])
    G = np.zeros_like(E)
    for m in range(M + 1):
        R = E[acc]
        G += w[m] * R.T @ R
        E = E @ E1
    return G


def _case(name, fields=3, sigma=0.01, seed=7):
    make, k, prop = CASES[name]
    net = make()
    acc = net.random(k, seed=1)
    obs = tf.Observer(net, acc, T=T, rate=RATE, propagator=prop)
    x = tf.gaussian_field(net.positions)
    y = obs.observe(x.expand(fields, -1), noise=sigma, generator=torch.Generator().manual_seed(seed))
    return net, obs, y, sigma


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    return (request.param, *_case(request.param))


def test_gap_bounds_the_distance_to_the_dense_gramian(case):
    _name, net, obs, _y, _ = case
    r = obs.normal_equations(0.0, "kernel").rank
    assert r * obs.k < net.n, "the case must be one where B has fewer rows than G"
    G = _dense_gramian(net.dense_laplacian().numpy(), obs.accessible.numpy(), T, RATE)
    gaps = []
    for J in (3, 6, 10, r):
        s = KernelSVDGram(obs.normal_equations(0.0, "kernel"), time_rank=J)
        V, th = s.V[0].numpy(), s.theta[0].numpy()
        assert s.rank == J * obs.k and V.shape == (J * obs.k, net.n)
        np.testing.assert_allclose(V @ V.T, np.eye(s.rank), atol=1e-12)
        true = np.linalg.norm(G - V.T @ np.diag(th) @ V, 2)
        gap = float(s.gap[0])
        assert true <= gap <= max(1e-9, 100 * true), (J, true, gap)
        gaps.append(gap)
        # the data's coordinates from the reflectors equal those of the explicit eigenvectors
        b = torch.randn(1, 2, net.n, dtype=F64, generator=torch.Generator().manual_seed(J))
        c = s.coordinates(b)
        cv, perp = s._split(b)
        np.testing.assert_allclose(c[..., :-1].numpy(), cv.numpy(), atol=1e-12)
        np.testing.assert_allclose(c[..., -1].numpy(), perp.norm(dim=-1).numpy(), atol=1e-12)
    assert gaps == sorted(gaps, reverse=True) and gaps[-1] < 1e-8
    # with every time term the nonzero spectrum is G's (the other N - r k eigenvalues are ~0)
    g = np.linalg.eigvalsh(G)
    top = np.sort(s.theta[0].numpy())
    np.testing.assert_allclose(top, g[-s.rank:], atol=2 * gaps[-1])
    assert np.abs(g[:-s.rank]).max() <= gaps[-1]


@pytest.mark.parametrize("rule", RULES)
def test_rules_make_the_dense_routes_choice(case, rule):
    _name, net, obs, y, sigma = case
    sig = sigma if rule == "discrepancy" else None
    lams = np.logspace(-7, 0, 36)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # discrepancy unmet: the same fallback
        exact = choose_lam(obs, y, rule=rule, sigma=sig, lams=lams, route="exact")
        svd = choose_lam(obs, y, rule=rule, sigma=sig, lams=lams, route="svd")
        ex_r = choose_lam(obs, y, rule=rule, sigma=sig, route="exact")
        sv_r = choose_lam(obs, y, rule=rule, sigma=sig, route="kernel-svd")
    info = svd.info
    assert info["route"] == "kernel-svd" and info["route_reason"].startswith("asked for")
    assert exact.info["route"] == "exact"
    assert info["rank"] == info["time_terms"] * obs.k < net.n and info["time_terms"] <= info["time_terms_max"]
    gap, floor = float(info["gap"].max()), float(info["lam_floor"].max())
    assert floor == pytest.approx(gap / noise.LOWRANK_TOL)
    assert torch.equal(svd.index, exact.index)
    lt = torch.as_tensor(lams)
    trusted = lt >= floor
    assert trusted.sum() >= 20 and torch.isnan(svd.curve[:, ~trusted]).all()
    # the curves on the trusted candidates: those of a Gramian within gap of G, so within
    # gap / lam relative (measured: 0.003-0.03 of it; the gap is a bound), the evidence (a
    # log-likelihood) and t(lam) within N gap / lam absolute, the curvature relative to its scale
    rel = gap / lt[trusted]
    ce, cs = exact.curve[:, trusted], svd.curve[:, trusted]
    if rule == "evidence":
        assert ((cs - ce).abs() <= net.n * rel).all()
    elif rule == "lcurve":
        assert ((cs - ce).abs() <= rel * ce.abs().amax(-1, keepdim=True)).all()
    else:
        assert ((cs - ce).abs() <= rel * ce.abs()).all()
    for key in ("rho", "eta"):
        a, b = getattr(exact, key)[:, trusted], getattr(svd, key)[:, trusted]
        assert ((a - b).abs() <= rel * a.abs()).all()
    assert ((svd.dof[:, trusted] - exact.dof[:, trusted]).abs() <= net.n * rel).all()
    # refined off the grid: the same optimum to the flatness of the curve
    np.testing.assert_allclose(sv_r.lam.numpy(), ex_r.lam.numpy(), rtol=2e-2)
    assert (sv_r.lam >= sv_r.info["lam_floor"].max()).all()
    # at the floor only where the discrepancy principle is unmet (and candidates lie below it)
    unmet = sv_r.info.get("unmet", torch.zeros_like(sv_r.info["at_floor"]))
    assert not (sv_r.info["at_floor"] & ~unmet).any()


def test_every_time_term_makes_the_rules_exact():
    """With all r time terms the gap is the kernel form's own error (~1e-12 s here): the refined
    lam of every rule is the dense route's to the flatness of its curve."""
    _net, obs, y, sigma = _case("grid-spectral")
    lr = svd_gram(obs)
    lr.grow(target_gap=0.0)  # every term
    assert lr.maxed and lr.J == lr.r and float(lr.gap.max()) < 1e-10
    for rule in RULES:
        sig = sigma if rule == "discrepancy" else None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ex = choose_lam(obs, y, rule=rule, sigma=sig, route="exact")
            sv = choose_lam(obs, y, rule=rule, sigma=sig, route="svd")
        assert sv.info["time_terms"] == lr.r
        np.testing.assert_allclose(sv.lam.numpy(), ex.lam.numpy(), rtol=1e-5)


@pytest.mark.parametrize("noise_model", ["weighted", "iid"])
def test_posterior_std_is_within_its_stated_error(case, noise_model):
    _name, net, obs, y, sigma = case
    lam = torch.tensor([1e-3, 1e-2, 3e-4], dtype=F64)
    exact = posterior(obs, y, lam, sigma, noise=noise_model, route="exact")
    svd = posterior(obs, y, lam, sigma, noise=noise_model, route="svd")
    assert svd.info["route"] == "kernel-svd" and svd.info["rank"] < net.n
    assert float(svd.info["gap"].max()) <= noise.LOWRANK_TOL * float(lam.min())
    assert (svd.std_error > 0).all() and (svd.std_error < 0.05).all()
    rel = ((svd.std - exact.std).abs() / exact.std).amax(-1)
    assert (rel <= svd.std_error).all()
    dist = (svd.mean - exact.mean).norm(dim=-1) / exact.mean.norm(dim=-1)
    assert (dist <= svd.info["mean_error_bound"] + 1e-13).all()
    assert (svd.info["mean_error_bound"] < 1e-6).all()
    C, Ce = svd.covariance(), exact.covariance()
    assert float((C - Ce).abs().max() / Ce.abs().max()) <= 2 * float(svd.std_error.max())


def test_posterior_with_a_rule_reports_the_route():
    _net, obs, y, sigma = _case("grid-spectral")
    post = posterior(obs, y, "gcv", sigma, route="svd")
    assert post.choice.info["route"] == post.info["route"] == "kernel-svd"
    exact = posterior(obs, y, post.lam, sigma, route="exact")
    rel = ((post.std - exact.std).abs() / exact.std).amax(-1)
    assert (rel <= post.std_error).all()


def test_time_terms_grow_until_the_choice_leaves_the_floor():
    _net, obs, y, _ = _case("grid-spectral", sigma=1e-5, seed=3)  # tiny noise: a tiny lam
    lr = svd_gram(obs)
    start = lr.J
    c = choose_lam(obs, y, rule="gcv", route="svd")
    assert c.info["time_terms"] > start  # the first factorisation did not resolve the choice
    assert not c.info["at_floor"].any()
    assert float(c.info["gap"].max()) <= noise.LOWRANK_TOL * float(c.lam.min())


def test_auto_takes_kernel_svd_beyond_the_matrix_limit_where_r_k_is_below_n(monkeypatch):
    _net, obs, y, _ = _case("grid-spectral")
    assert resolve_route(obs) == "exact"  # N = 144 fits as a matrix
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 16)
    assert resolve_route(obs) == "kernel-svd"
    assert "r k = " in route_reason(obs) and "< N" in route_reason(obs)
    c = choose_lam(obs, y, rule="gcv")
    assert c.info["route"] == "kernel-svd" and "MATRIX_MAX_N" in c.info["route_reason"]
    assert posterior(obs, y, 1e-3, 0.01).info["route"] == "kernel-svd"
    many = tf.Observer(obs.network, obs.network.random(60, seed=0), T=T, rate=RATE,
                       propagator="spectral")  # r k >= N: B has more rows than G
    assert resolve_route(many) == "lowrank" and ">= N" in route_reason(many)
    cheb = tf.Observer(obs.network, obs.accessible, T=T, rate=RATE, propagator="chebyshev")
    assert resolve_route(cheb) == "lowrank" and "spectral propagator" in route_reason(cheb)
    with pytest.raises(ValueError, match="spectral propagator"):
        resolve_route(cheb, "svd")


def test_lost_samples_keep_the_time_series_routes(monkeypatch):
    _net, obs, y, _ = _case("grid-spectral", fields=1)
    y = y.clone()
    y[0, 5, 2] = float("nan")  # one lost sample: G is no longer the closed-form time kernel's
    with pytest.raises(ValueError, match="lost samples"):
        choose_lam(obs, y, rule="gcv", route="svd")
    with pytest.raises(ValueError, match="lost samples"):
        posterior(obs, y, 1e-3, 0.01, route="svd")
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 16)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tf.AccuracyWarning)
        c = choose_lam(obs, y, rule="gcv")
    assert c.info["route"] == "lowrank"


def test_bad_route_names_are_refused():
    _net, obs, y, _ = _case("grid-spectral", fields=1)
    with pytest.raises(ValueError, match="unknown route 'kernel_svd'"):
        choose_lam(obs, y, route="kernel_svd")
    with pytest.raises(ValueError, match="unknown route 'fast'"):
        posterior(obs, y, 1e-3, 0.01, route="fast")
    with pytest.raises(TypeError, match="route must be one of"):
        choose_lam(obs, y, route=None)
    with pytest.raises(ValueError, match="float64"):
        KernelSVDGram(obs.astype(torch.float32).normal_equations(0.0, "kernel"))


def test_one_topology_of_a_batch():
    net = tf.grid(12)
    acc = torch.stack([net.random(6, seed=1), net.random(6, seed=2)])
    obs = tf.Observer([net] * 2, acc, T=T, rate=RATE, propagator="spectral")
    y = obs.observe(torch.randn(2, net.n, dtype=F64, generator=torch.Generator().manual_seed(0)),
                    noise=0.01, generator=torch.Generator().manual_seed(1))
    both = choose_lam(obs, y, "gcv", route="svd")
    one = choose_lam(obs.select(1), y[1], "gcv", route="svd")
    exact = choose_lam(obs, y, "gcv", route="exact")
    np.testing.assert_allclose(float(one.lam), float(both.lam[1]), rtol=1e-3)
    np.testing.assert_allclose(both.lam.numpy(), exact.lam.numpy(), rtol=2e-2)
