import numpy as np
import pytest
import torch
from conftest import dense_gramian, trapezoid

import torchfield as tf
from torchfield.solvers import DivergenceError

F64 = torch.float64


@pytest.fixture(scope="module")
def paper_grid():
    """The paper's case: grid 10x10, k = 30, T = 50 s, 10 Hz, Gaussian field, lam = 1e-6."""
    net = tf.grid(10)
    obs = tf.Observer(net, net.first(30), T=50.0, rate=10.0)
    x = tf.gaussian_field(net.positions)
    return net, obs, x, obs.observe(x)


def _independent_minimiser(net, acc, T, rate, y, lam, prior=None):
    L = net.dense_laplacian().numpy()
    G = dense_gramian(L, acc, T, rate)
    M = round(T * rate)
    w = trapezoid(M, rate)
    import scipy.linalg

    b = sum(w[m] * scipy.linalg.expm(-L * m / rate)[acc].T @ y[m] for m in range(M + 1))
    if prior is not None:
        b = b + lam * prior
    return np.linalg.solve(G + lam * np.eye(net.n), b)


def test_direct_equals_an_independent_dense_solve():
    net = tf.grid(5, 4)
    acc = net.random(6, seed=2)
    T, rate, lam = 5.0, 10.0, 1e-3
    obs = tf.Observer(net, acc, T=T, rate=rate)
    y = obs.observe(torch.randn(net.n, dtype=F64))
    prior = torch.randn(net.n, dtype=F64)
    res = tf.reconstruct(obs, y, lam, method="direct", prior=prior)
    ref = _independent_minimiser(net, acc.numpy(), T, rate, y.numpy(), lam, prior.numpy())
    np.testing.assert_allclose(res.x0.numpy(), ref, rtol=1e-9, atol=1e-10)
    assert res.converged.item() and res.iterations.item() == 0


@pytest.mark.parametrize("operator", ["sweep", "gramian"])
def test_cg_reaches_the_exact_minimiser_on_the_paper_case(paper_grid, operator):
    _, obs, _, y = paper_grid
    xstar = tf.reconstruct(obs, y, 1e-6, method="direct").x0
    res = tf.reconstruct(obs, y, 1e-6, method="cg", operator=operator)
    assert res.info["operator"] == operator
    assert float((res.x0 - xstar).norm() / xstar.norm()) <= 1e-6
    assert res.converged.item() and res.iterations.item() <= 500
    # CG minimises J monotonically along its iterates
    assert (res.history[1:] <= res.history[:-1] + 1e-12).all()


def test_grid_reconstructs_far_better_than_chain(paper_grid):
    _, obs, x, y = paper_grid
    grid_err = float(tf.reconstruct(obs, y, 1e-6, method="direct").relative_error(x))
    chain = tf.chain(100)
    oc = tf.Observer(chain, chain.first(30))
    xc = tf.gaussian_field(chain.positions)
    chain_err = float(tf.reconstruct(oc, oc.observe(xc), 1e-6, method="direct").relative_error(xc))
    # The paper's finding (prototype: about 2.4 % vs 68 %).
    assert grid_err < 0.05 and chain_err > 0.5
    assert chain_err > 10 * grid_err


def test_lbfgs_and_adam_lower_J_and_report_how_far_they_got(paper_grid):
    net, obs, _, y = paper_grid
    xstar = tf.reconstruct(obs, y, 1e-6, method="direct").x0
    J0 = float(obs.objective(torch.zeros(net.n, dtype=F64), y, 1e-6))
    Jstar = float(obs.objective(xstar, y, 1e-6))
    for method, opts in [("lbfgs", {"max_iter": 200}), ("adam", {"max_iter": 300})]:
        res = tf.reconstruct(obs, y, 1e-6, method=method, **opts)
        assert float(res.objective) < 0.1 * J0, method
        assert float(res.objective) >= Jstar - 1e-12  # no optimiser beats the exact minimiser
        assert res.history.shape[0] >= 2 and 0 < int(res.iterations) <= opts["max_iter"]
        assert float(res.grad_norm) > 0 and res.seconds > 0


def test_lbfgs_and_adam_take_the_same_steps_with_either_operator():
    """With the Gramian the data sweep is done once and each evaluation is one product with G;
    the optimisers must see the same J and gradient as with forward+adjoint sweeps."""
    net = tf.grid(5, 4)
    obs = tf.Observer(net, net.first(6), T=5.0)
    y = obs.observe(torch.randn(2, net.n, dtype=F64))
    xstar = tf.reconstruct(obs, y, 1e-1, method="direct").x0
    runs = {}
    for method, opts in [("lbfgs", {"max_iter": 300}), ("adam", {"max_iter": 100})]:
        for op in ("sweep", "gramian"):
            res = tf.reconstruct(obs, y, 1e-1, method=method, operator=op, **opts)
            assert res.info["operator"] == op
            runs[method, op] = res.x0
    for op in ("sweep", "gramian"):  # well conditioned at lam = 0.1: L-BFGS reaches x*
        assert float((runs["lbfgs", op] - xstar).norm() / xstar.norm()) <= 1e-6
    adam_gap = (runs["adam", "gramian"] - runs["adam", "sweep"]).norm() / runs["adam", "sweep"].norm()
    assert float(adam_gap) <= 1e-8


def test_optimisers_report_the_operator_they_used():
    net = tf.grid(4)
    for dtype, expected in ((torch.float64, "gramian"), (torch.float32, "sweep")):
        obs = tf.Observer(net, net.first(4), T=2.0, dtype=dtype)
        y = obs.observe(torch.rand(net.n))
        for method in ("lbfgs", "adam"):
            res = tf.reconstruct(obs, y, 1e-2, method=method, max_iter=5)
            assert res.info["operator"] == expected, (method, dtype)


def test_batched_fields_converge_independently():
    net = tf.grid(6)
    obs = tf.Observer(net, net.first(8), T=10.0)
    X = torch.randn(5, net.n, dtype=F64)
    X[0] *= 1e-3  # very different scales must not share a step size
    y = obs.observe(X)
    for method, opts in [("cg", {"operator": "sweep"}), ("cg", {}), ("direct", {})]:
        res = tf.reconstruct(obs, y, 1e-4, method=method, **opts)
        assert res.x0.shape == (5, net.n)
        for b in range(5):
            single = tf.reconstruct(obs, y[b], 1e-4, method="direct").x0
            assert float((res.x0[b] - single).norm() / single.norm()) <= 1e-8, (method, b)
    lb = tf.reconstruct(obs, y[:2], 1e-4, method="lbfgs", max_iter=50)
    assert lb.iterations.shape == (2,) and lb.info["per_problem"]


def test_batch_of_topologies_reconstructed_in_one_call():
    chain, grid = tf.chain(100), tf.grid(10)
    obs = tf.Observer([chain, grid], torch.arange(30))
    x = torch.stack([tf.gaussian_field(chain.positions), tf.gaussian_field(grid.positions)])
    y = obs.observe(x)
    res = tf.reconstruct(obs, y, 1e-6)
    err = res.relative_error(x)
    assert res.x0.shape == (2, 100) and err.shape == (2,)
    for g, net in enumerate([chain, grid]):
        single = tf.Observer(net, torch.arange(30))
        ref = tf.reconstruct(single, single.observe(x[g]), 1e-6, method="direct").x0
        assert float((res.x0[g] - ref).norm() / ref.norm()) <= 1e-6
    assert err[0] > 10 * err[1]  # chain vs grid


def test_consensus_prior_helps_a_field_far_from_zero():
    net = tf.grid(8)
    obs = tf.Observer(net, net.first(19))
    x = 36.0 + tf.gaussian_field(net.positions)
    y = obs.observe(x)
    lam = 0.1  # a strong Tikhonov term drags the zero-prior estimate toward 0
    e_zero = float(tf.reconstruct(obs, y, lam, method="direct").relative_error(x))
    e_cons = float(tf.reconstruct(obs, y, lam, method="direct", prior="consensus").relative_error(x))
    assert e_cons < 0.5 * e_zero


def test_unknown_method_and_singular_problem_are_named():
    net = tf.grid(3)
    obs = tf.Observer(net, [0], T=1.0)
    y = obs.observe(torch.ones(9))
    with pytest.raises(ValueError, match="unknown method 'newton'"):
        tf.reconstruct(obs, y, 1e-6, method="newton")
    with pytest.raises(ValueError, match="unknown operator .magic."):
        tf.reconstruct(obs, y, 1e-6, method="cg", operator="magic")
    # Robots 2 and 3 form a component nobody reads: refused by default; with the prior
    # returned there, G is exactly singular at lam = 0.
    split = tf.from_edges([(0, 1), (2, 3)], 4)
    o2 = tf.Observer(split, [0], T=1.0)
    with pytest.raises(ValueError, match=r"2 robot\(s\) \(first: \[2, 3\]\).*no accessible robot"):
        tf.reconstruct(o2, o2.observe(torch.ones(4)), 1e-3)
    with pytest.raises(DivergenceError, match="not positive definite"):
        tf.reconstruct(o2, o2.observe(torch.ones(4)), 0.0, method="direct", unobservable="prior")


def test_nan_data_is_refused_before_solving(paper_grid):
    _, obs, _, y = paper_grid
    bad = y.clone()
    bad[3, 2] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf"):
        tf.reconstruct(obs, bad, 1e-6)


def test_adam_divergence_raises():
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(4), T=1.0)
    y = obs.observe(torch.ones(16)) * 1e300  # J overflows to inf on the first step
    with pytest.raises(DivergenceError, match="NaN/inf"):
        tf.reconstruct(obs, y, 1e-6, method="adam", max_iter=5)


def test_growing_objective_is_divergence_and_unknown_options_are_named():
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(4), T=1.0)
    y = obs.observe(torch.rand(16, dtype=F64))
    with pytest.raises(DivergenceError, match="grew"):
        tf.reconstruct(obs, y, 1e-6, method="adam", lr=1e3, max_iter=50)
    with pytest.raises(TypeError, match="'direct' takes no option"):
        tf.reconstruct(obs, y, 1e-6, method="direct", tol=1e-3)
