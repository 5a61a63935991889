"""A Gaussian prior covariance in the estimator (SPEC §8, "Smooth priors"): ``reconstruct`` and
``posterior`` with ``prior_cov=C`` against a dense numpy/scipy reference (G summed from scipy's
expm with trapezoid weights), honest certificates, the white prior ``C = tau^2 I`` against
``lam = sigma^2 h / tau^2``, float32, and bad input."""

import warnings

import numpy as np
import pytest
import torch
from dense_reference import gramian, model

import torchfield as tf
from torchfield.errors import AccuracyWarning
from torchfield.normal import PriorPrecision

F64 = torch.float64
T, RATE, SIGMA = 3.0, 10.0, 0.02
H = 1.0 / RATE

# (network, accessible robots, propagator, solve routes expected)
CASES = {
    "grid_modal": (lambda: tf.grid(4, 5), [0, 7, 13], "auto"),
    "grid_rows": (lambda: tf.grid(4, 5), list(range(8)), "auto"),  # auto/matrix would be 'rows'
    "chain_dense": (lambda: tf.chain(12), [0, 5], "expm"),          # no closed form: dense G
}


def _problem(case, fields=3, seed=1):
    make, acc, prop = CASES[case]
    net = make()
    obs = tf.Observer(net, acc, T=T, rate=RATE, propagator=prop)
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(fields, net.n, generator=gen, dtype=F64)
    y = obs.observe(x, noise=SIGMA, generator=gen)
    C = tf.placement.prior_covariance(net, 0.3, 0.5)
    return net, acc, obs, y, C


def _dense(net, acc, y, C, prior=None, mask=None):
    """Independent reference: G and b from scipy's expm per sample (tests/dense_reference.py),
    Lam = sigma^2 h C^-1, the mean (G + Lam)^-1 (b + Lam p), the covariance sigma^2 h (G + Lam)^-1,
    and the iid covariance sigma^2 A^-1 (sum_m W_m^2 R_m^T R_m + h Lam) A^-1."""
    M = round(T * RATE)
    R, W = model([net.dense_laplacian().numpy()], [0.0], acc, M, H, mask)
    G = gramian(R, W)
    y = np.nan_to_num(np.asarray(y, dtype=float))
    b = np.einsum("mak,ma,...ma->...k", R, W, y)
    Lam = SIGMA ** 2 * H * np.linalg.inv(np.asarray(C, dtype=float))
    A = G + Lam
    p = np.zeros(net.n) if prior is None else np.asarray(prior, dtype=float)
    mean = np.linalg.solve(A, (b + Lam @ p).T).T
    Ainv = np.linalg.inv(A)
    cov = SIGMA ** 2 * H * Ainv
    noise = np.einsum("mak,ma,mal->kl", R, W * W, R)
    iid = SIGMA ** 2 * Ainv @ (noise + H * Lam) @ Ainv
    return mean, cov, iid


def _rel(a, b):
    return np.linalg.norm(np.asarray(a) - b, axis=-1) / np.linalg.norm(b, axis=-1)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("method,options", [("auto", {}), ("direct", {}),
                                            ("cg", {"operator": "sweep"}),
                                            ("cg", {"operator": "gramian"})])
def test_reconstruct_is_the_dense_posterior_mean_and_certified(case, method, options):
    net, acc, obs, y, C = _problem(case)
    prior = torch.linspace(-0.5, 0.5, net.n, dtype=F64)
    res = tf.reconstruct(obs, y, method=method, prior=prior, prior_cov=C, sigma=SIGMA, **options)
    mean, _, _ = _dense(net, acc, y.numpy(), C.numpy(), prior.numpy())
    err = _rel(res.x0.numpy(), mean)
    assert err.max() < 1e-9
    assert res.converged.all() and (res.residual < 1e-10).all()
    assert (res.error_bound.numpy() >= err).all() and (res.error_bound < 1e-6).all()
    assert res.lam.isnan().all() and res.info["prior_cov"]
    assert res.route.split("/")[1] != "rows" or method == "cg"  # solves never on the rows form
    # J includes 1/2 (x - p)^T Lam (x - p)
    Lam = SIGMA ** 2 * H * np.linalg.inv(C.numpy())
    d = res.x0.numpy() - prior.numpy()
    r = obs.observe(res.x0) - y
    w = np.full(y.shape[-2], H)
    w[0] = w[-1] = H / 2
    J = 0.5 * np.einsum("m,fmk->f", w, r.numpy() ** 2) + 0.5 * np.einsum("fi,ij,fj->f", d, Lam, d)
    np.testing.assert_allclose(res.objective.numpy(), J, rtol=1e-9)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("noise", ["weighted", "iid"])
def test_posterior_mean_std_cov_match_the_dense_reference(case, noise):
    net, acc, obs, y, C = _problem(case)
    prior = torch.linspace(0.0, 1.0, net.n, dtype=F64)
    post = tf.posterior(obs, y, sigma=SIGMA, prior=prior, prior_cov=C, noise=noise)
    mean, cov, iid = _dense(net, acc, y.numpy(), C.numpy(), prior.numpy())
    ref = cov if noise == "weighted" else iid
    np.testing.assert_allclose(post.mean.numpy(), mean, rtol=1e-9, atol=1e-11 * np.abs(mean).max())
    assert post.std.shape == (net.n,) and post.shared
    np.testing.assert_allclose(post.std.numpy(), np.sqrt(np.diag(ref)), rtol=1e-9)
    np.testing.assert_allclose(post.cov.numpy(), ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max())
    assert post.lam.isnan().all() and post.info["prior_cov"] and post.info["route"] == "exact"
    assert post.info["form"] in ("dense", "modal")
    assert (post.std_error >= 0).all() and (post.std_error < 1e-6).all()
    draws = post.sample(4000, torch.Generator().manual_seed(3))
    emp = torch.cov((draws[:, 0] - post.mean[0]).T).numpy()
    assert np.abs(emp - ref).max() < 0.1 * np.abs(ref).max()  # draws have that covariance
    lo, hi = post.interval(0.9)
    assert (lo < post.mean).all() and (post.mean < hi).all()


def test_std_is_below_the_prior_and_matches_the_placement_aopt_value():
    net = tf.chain(12)
    p = tf.place_sensors(net, 2, criterion="aopt", T=T, rate=RATE, sigma=SIGMA, prior_std=0.5,
                         prior_length=0.3)
    obs = tf.Observer(net, p.accessible, T=T, rate=RATE)
    y = obs.observe(tf.gaussian_field(net.positions), noise=SIGMA)
    C = tf.placement.prior_covariance(net, 0.3, 0.5)
    post = tf.posterior(obs, y, sigma=SIGMA, prior="consensus", prior_cov=C)
    assert (post.std < 0.5).all()
    # aopt = sigma^2 h tr (G_S + Lam)^-1, the total posterior variance
    assert abs(float((post.std ** 2).sum()) / p.value - 1) < 1e-6


def test_white_prior_covariance_reproduces_lam():
    net, _, obs, y, _ = _problem("grid_modal")
    tau = 0.3
    C = tau ** 2 * torch.eye(net.n, dtype=F64)
    lam = SIGMA ** 2 * H / tau ** 2
    for method, options in [("auto", {}), ("direct", {}), ("cg", {"operator": "sweep"})]:
        a = tf.reconstruct(obs, y, method=method, prior_cov=C, sigma=SIGMA, **options)
        b = tf.reconstruct(obs, y, lam=lam, method=method, **options)
        assert _rel(a.x0.numpy(), b.x0.numpy()).max() < 1e-10
        assert (a.error_bound >= 0).all() and a.converged.all()
    for noise in ("weighted", "iid"):
        pa = tf.posterior(obs, y, sigma=SIGMA, prior_cov=C, noise=noise)
        pb = tf.posterior(obs, y, lam, SIGMA, noise=noise)
        np.testing.assert_allclose(pa.mean.numpy(), pb.mean.numpy(), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(pa.std.numpy(), pb.std.numpy(), rtol=1e-10)


def test_error_bound_is_a_true_bound_when_cg_stops_early():
    net, acc, obs, y, C = _problem("grid_modal")
    mean, _, _ = _dense(net, acc, y.numpy(), C.numpy())
    for it in (2, 5, 10):
        with pytest.warns(AccuracyWarning):
            res = tf.reconstruct(obs, y, method="cg", operator="sweep", max_iter=it,
                                 prior_cov=C, sigma=SIGMA)
        err = _rel(res.x0.numpy(), mean)
        assert (res.error_bound.numpy() >= err).all() and not res.converged.any()


def test_lower_bound_is_that_of_the_prior_precision():
    net, _, obs, _, C = _problem("grid_modal")
    s2 = SIGMA ** 2 * H
    P = PriorPrecision(C, s2, net.n)
    ev = np.linalg.eigvalsh(C.numpy())
    assert P.min <= s2 / ev[-1] and abs(P.min / (s2 / ev[-1]) - 1) < 1e-10
    assert P.norm >= s2 / ev[0]
    ne = tf.normal_equations(obs, 0.0, "dense").with_prior(P)
    A = ne.matvec(torch.eye(net.n, dtype=F64)[None])[0]
    true_min = float(torch.linalg.eigvalsh(A)[0])
    assert float(ne.lower_bound()) <= true_min
    ne.shift(0.0).eigh()  # G's spectrum known: the bound rises, and stays below
    assert P.min <= float(ne.lower_bound()) <= true_min
    v = torch.randn(2, 1, net.n, dtype=F64)
    np.testing.assert_allclose(ne.solve(ne.matvec(v)).numpy(), v.numpy(), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(ne.inverse_diagonal()[0].numpy(),
                               torch.linalg.inv(A).diagonal().numpy(), rtol=1e-9)
    assert abs(float(ne.logdet()) - float(torch.linalg.slogdet(A)[1])) < 1e-8


def test_lost_samples_with_a_prior_covariance():
    net, acc, obs, y, C = _problem("grid_modal")
    y = y.clone()
    y[:, 4, 1] = float("nan")
    y[:, 11, 0] = float("nan")
    mask = ~torch.isnan(y[0]).numpy()
    mean, cov, _ = _dense(net, acc, y.numpy(), C.numpy(), mask=mask)
    for method in ("auto", "cg"):
        res = tf.reconstruct(obs, y, method=method, prior_cov=C, sigma=SIGMA)
        assert _rel(res.x0.numpy(), mean).max() < 1e-9 and res.converged.all()
    post = tf.posterior(obs, y, sigma=SIGMA, prior_cov=C)
    np.testing.assert_allclose(post.std.numpy(), np.sqrt(np.diag(cov)), rtol=1e-9)


def test_unobservable_robots_get_their_conditional_prior_mean():
    # two chains of 4, sensors on the first only: the second is pulled along through C
    edges = [(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (6, 7)]
    pos = torch.tensor([[0.1 * i, 0.5] for i in range(8)], dtype=F64)
    net = tf.from_edges(edges, 8, positions=pos)
    obs = tf.Observer(net, [0], T=T, rate=RATE, propagator="expm")
    y = obs.observe(torch.linspace(1, 2, 8, dtype=F64))
    C = tf.placement.prior_covariance(net, 0.3, 0.5)
    with pytest.raises(ValueError, match="cannot be reconstructed"):
        tf.reconstruct(obs, y, prior_cov=C, sigma=SIGMA)
    res = tf.reconstruct(obs, y, prior_cov=C, sigma=SIGMA, unobservable="prior")
    mean, _, _ = _dense(net, [0], y.numpy(), C.numpy())
    assert _rel(res.x0.numpy(), mean) < 1e-9 and res.unobservable[4:].all()
    assert (res.x0[4:].abs() > 1e-3).all()  # not the prior mean 0: coupled through C


def test_float32_refined_and_unrefined_are_honest():
    net, acc, _, y, C = _problem("grid_modal", fields=2)
    y = y.float()  # the certificate is for the data the solver is given
    mean, _, _ = _dense(net, acc, y.double().numpy(), C.numpy())
    obs32 = tf.Observer(net, acc, T=T, rate=RATE, dtype=torch.float32)
    for method in ("auto", "direct", "cg"):
        res = tf.reconstruct(obs32, y, method=method, prior_cov=C, sigma=SIGMA)
        assert res.x0.dtype == torch.float32 and "+refine" in res.route
        err = _rel(res.x0.double().numpy(), mean)
        assert res.converged.all() and err.max() < 1e-6 and (res.error_bound.numpy() >= err).all()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AccuracyWarning)
            raw = tf.reconstruct(obs32, y, method=method, prior_cov=C, sigma=SIGMA,
                                 refine=False)
        err = _rel(raw.x0.double().numpy(), mean)
        assert (raw.error_bound.numpy() >= err).all()
    post = tf.posterior(obs32, y, sigma=SIGMA, prior_cov=C)  # float64 inside
    assert post.mean.dtype == torch.float32
    np.testing.assert_allclose(post.mean.double().numpy(), mean, rtol=1e-5, atol=1e-6)


def test_bad_input_is_refused_clearly():
    net, _, obs, y, C = _problem("grid_modal", fields=1)
    n = net.n
    rec = lambda **kw: tf.reconstruct(obs, y, **{"prior_cov": C, "sigma": SIGMA, **kw})
    post = lambda **kw: tf.posterior(obs, y, **{"prior_cov": C, "sigma": SIGMA, **kw})
    bad_sym = C.clone()
    bad_sym[0, 1] += 0.1
    nan = C.clone()
    nan[2, 3] = nan[3, 2] = float("nan")
    indefinite = C - 2 * float(torch.linalg.eigvalsh(C)[-1]) * torch.eye(n, dtype=F64)
    singular = torch.ones(n, n, dtype=F64)
    for f in (rec, post):
        with pytest.raises(ValueError, match=r"shape \(N, N\)"):
            f(prior_cov=C[:-1, :-1])
        with pytest.raises(ValueError, match="symmetric"):
            f(prior_cov=bad_sym)
        with pytest.raises(ValueError, match="non-finite"):
            f(prior_cov=nan)
        with pytest.raises(ValueError, match="positive definite"):
            f(prior_cov=indefinite)
        with pytest.raises(ValueError, match="positive definite|singular"):
            f(prior_cov=singular)
        with pytest.raises(TypeError, match="prior_cov"):
            f(prior_cov="smooth")
        with pytest.raises(ValueError, match="lam and prior_cov"):
            f(lam=1e-3)
        with pytest.raises(ValueError, match="lam and prior_cov"):
            f(lam="gcv")
        with pytest.raises(ValueError, match="sigma"):
            f(sigma=None)
        with pytest.raises((TypeError, ValueError), match="one noise standard deviation"):
            f(sigma=torch.tensor([0.01, 0.02]))
        with pytest.raises(ValueError, match="sigma"):
            f(sigma=-1.0)
    for method in ("lbfgs", "adam"):
        with pytest.raises(ValueError, match=f"method '{method}' does not support prior_cov"):
            rec(method=method)
    for route in ("lowrank", "kernel-svd"):
        with pytest.raises(ValueError, match="does not support prior_cov"):
            post(route=route)
    with pytest.raises(ValueError, match="lams"):
        post(lams=[1e-3, 1e-2])
    with pytest.raises(ValueError, match="needs lam"):
        tf.posterior(obs, y, sigma=SIGMA)
    # the rows form cannot hold Lam as its blocks: a clear refusal, not a wrong solve
    grid = tf.grid(4, 5)
    rows_obs = tf.Observer(grid, list(range(8)), T=T, rate=RATE)
    P = PriorPrecision(tf.placement.prior_covariance(grid, 0.3, 0.5), SIGMA ** 2 * H, grid.n)
    ne = tf.normal_equations(rows_obs, 0.0, "rows").with_prior(P)
    with pytest.raises(ValueError, match="rows.*prior covariance couples"):
        ne.solve(torch.ones(1, 1, grid.n, dtype=F64))
    assert tf.normal_equations(rows_obs, 0.0, "matrix", prior=P).form == "modal"
    with pytest.raises(ValueError, match="prior precision is of"):
        tf.normal_equations(obs, 0.0, "dense").with_prior(PriorPrecision(torch.eye(3), 1.0, 3))


def test_a_topology_batch_shares_the_prior_covariance():
    nets = [tf.random_geometric(12, 0.5, seed=s) for s in (1, 2)]
    obs = tf.Observer(nets, [0, 5], T=T, rate=RATE)
    y = obs.observe(torch.randn(2, 12, dtype=F64), noise=SIGMA)
    C = 0.25 * torch.eye(12, dtype=F64) + 0.05
    res = tf.reconstruct(obs, y, prior_cov=C, sigma=SIGMA)
    post = tf.posterior(obs, y, sigma=SIGMA, prior_cov=C)
    assert res.converged.all() and post.std.shape == (2, 12)
    for g, net in enumerate(nets):
        mean, cov, _ = _dense(net, [0, 5], y[g].numpy(), C.numpy())
        assert _rel(res.x0[g].numpy(), mean) < 1e-9
        np.testing.assert_allclose(post.std[g].numpy(), np.sqrt(np.diag(cov)), rtol=1e-9)
