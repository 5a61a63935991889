import warnings

import numpy as np
import pytest
import torch
from conftest import dense_gramian, trapezoid
from dense_reference import sampled_gramian, sampled_rhs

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
    """x* = (G + lam I)^-1 (b + lam p), G and b summed from scipy's expm (tests/dense_reference.py:
    one flow per network and T, shared by the tests)."""
    L = net.dense_laplacian().numpy()
    G = sampled_gramian(L, acc, T, rate)
    b = sampled_rhs(L, acc, T, rate, y)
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
    L, acc = net.dense_laplacian().numpy(), obs.accessible.numpy()
    G = sampled_gramian(L, acc, obs.T, obs.rate)
    b = sampled_rhs(L, acc, obs.T, obs.rate, y.numpy())
    for method, opts in [("lbfgs", {"max_iter": 200}), ("adam", {"max_iter": 300})]:
        res = tf.reconstruct(obs, y, 1e-6, method=method, **opts)
        assert float(res.objective) < 0.1 * J0, method
        assert float(res.objective) >= Jstar - 1e-12  # no optimiser beats the exact minimiser
        assert res.history.shape[0] >= 2 and 0 < int(res.iterations) <= opts["max_iter"]
        assert float(res.history[-1]) == float(res.objective)
        # grad_norm is ||(G + lam I) x - b||, recomputed: check it against a dense scipy G and b
        x = res.x0.numpy()
        np.testing.assert_allclose(float(res.grad_norm),
                                   np.linalg.norm(G @ x + 1e-6 * x - b), rtol=1e-6)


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
    refs = [_independent_minimiser(net, net.first(8).numpy(), 10.0, 10.0, y[b].numpy(), 1e-4)
            for b in range(5)]
    for method, opts in [("cg", {"operator": "sweep"}), ("cg", {}), ("direct", {})]:
        res = tf.reconstruct(obs, y, 1e-4, method=method, **opts)
        assert res.x0.shape == (5, net.n)
        for b in range(5):
            single = tf.reconstruct(obs, y[b], 1e-4, method="direct").x0
            assert float((res.x0[b] - single).norm() / single.norm()) <= 1e-8, (method, b)
            ref = refs[b]  # and both are the dense scipy minimiser's, within the bound
            dist = np.linalg.norm(res.x0[b].numpy() - ref) / np.linalg.norm(ref)
            assert dist <= float(res.error_bound[b]) + 1e-12, (method, b)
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
        dense = _independent_minimiser(net, np.arange(30), 50.0, 10.0, y[g].numpy(), 1e-6)
        assert np.linalg.norm(res.x0[g].numpy() - dense) / np.linalg.norm(dense) <= 1e-5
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
    with pytest.raises(ValueError, match="lam = 0 with unobservable robots"):
        tf.reconstruct(o2, o2.observe(torch.ones(4)), 0.0, method="direct", unobservable="prior")
    # ... while CG works on the observed robots only and leaves the prior on the others
    res = tf.reconstruct(o2, o2.observe(torch.ones(4, dtype=F64)), 0.0, method="cg", unobservable="prior")
    assert torch.equal(res.x0[2:], torch.zeros(2, dtype=F64))
    with pytest.raises(TypeError, match="takes no solver option"):
        tf.reconstruct(obs, y, "gcv", tol=0.5)


def test_inf_data_is_refused_before_solving(paper_grid):
    _, obs, _, y = paper_grid
    bad = y.clone()
    bad[3, 2] = float("inf")  # a NaN is a lost sample (tests/test_sampling.py); inf is no datum
    with pytest.raises(ValueError, match="NaN or inf"):
        tf.reconstruct(obs, bad, 1e-6)


def test_adam_divergence_raises():
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(4), T=1.0)
    y = obs.observe(torch.ones(16))
    with pytest.raises(DivergenceError, match="NaN/inf"):  # a step of 1e300 overflows J
        tf.reconstruct(obs, y, 1e-6, method="adam", max_iter=5, lr=1e300)
    # data of 1e300 are solved at unit scale: no overflow, an honest (uncertified) result
    with pytest.warns(tf.AccuracyWarning):
        res = tf.reconstruct(obs, y * 1e300, 1e-6, method="adam", max_iter=5)
    assert torch.isfinite(res.x0).all() and not bool(res.converged)


def test_growing_objective_is_divergence_and_unknown_options_are_named():
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(4), T=1.0)
    y = obs.observe(torch.rand(16, dtype=F64))
    with pytest.raises(DivergenceError, match="grew"):
        tf.reconstruct(obs, y, 1e-6, method="adam", lr=1e3, max_iter=50)
    with pytest.raises(TypeError, match="'direct' takes no option"):
        tf.reconstruct(obs, y, 1e-6, method="direct", tol=1e-3)


# ------------------------------------------------------------------ honest convergence
def _numpy_xstar(net, acc, T, rate, y, lam):
    return _independent_minimiser(net, np.asarray(acc), T, rate, np.asarray(y, dtype=float), lam)


def _dist(x, xstar):
    x = np.asarray(x, dtype=float)
    return np.linalg.norm(x - xstar, axis=-1) / np.linalg.norm(xstar, axis=-1)


@pytest.mark.parametrize("method", ["auto", "direct", "cg"])
def test_float32_refinement_lands_on_the_float64_minimiser(paper_grid, method):
    net, obs, _x, y = paper_grid
    xstar = _numpy_xstar(net, obs.accessible, 50.0, 10.0, y.numpy(), 1e-6)
    o32 = tf.Observer(net, net.first(30), dtype=torch.float32)
    res = tf.reconstruct(o32, y.float(), 1e-6, method=method)
    assert res.x0.dtype == torch.float32 and res.info["refine"]
    d = float(_dist(res.x0.numpy(), xstar))
    assert d <= 1e-6
    assert res.converged.item() and d <= float(res.error_bound) <= 1e-3
    assert float(res.residual) <= 1e-12  # recomputed in float64


@pytest.mark.parametrize("method", ["direct", "cg"])
def test_plain_float32_is_never_certified_when_it_is_wrong(paper_grid, method):
    """Without refinement float32 lands percent-level away from x* (cond ~1.6e7): it must say so."""
    net, obs, _x, y = paper_grid
    xstar = _numpy_xstar(net, obs.accessible, 50.0, 10.0, y.numpy(), 1e-6)
    o32 = tf.Observer(net, net.first(30), dtype=torch.float32)
    with pytest.warns(tf.AccuracyWarning, match="1/1 field"):
        res = tf.reconstruct(o32, y.float(), 1e-6, method=method, refine=False)
    d = float(_dist(res.x0.numpy(), xstar))
    assert d > 1e-3  # genuinely wrong ...
    assert not res.converged.item() and float(res.error_bound) >= d  # ... and flagged


@pytest.mark.parametrize("lam", [0.0, 1e-12, 1e-8, 1e-4])
@pytest.mark.parametrize("method", ["direct", "cg", "auto"])
def test_error_bound_is_never_below_the_true_distance(lam, method):
    net = tf.chain(12)
    acc = [0, 1, 2]
    obs = tf.Observer(net, acc, T=5.0)
    x = tf.gaussian_field(net.positions)
    y = obs.observe(x, noise=1e-3, generator=torch.Generator().manual_seed(1))
    xstar = _numpy_xstar(net, acc, 5.0, 10.0, y.numpy(), lam) if lam else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tf.AccuracyWarning)
        try:
            res = tf.reconstruct(obs, y, lam, method=method)
        except DivergenceError:
            assert lam == 0.0  # singular to working precision: refused, never a silent answer
            return
    if xstar is None:
        assert not res.converged.item() and float(res.error_bound) == float("inf")
        return
    d = float(_dist(res.x0.numpy(), xstar))
    assert float(res.error_bound) >= d
    assert res.converged.item() == (float(res.error_bound) <= 1e-3)
    if d > 1e-3:
        assert not res.converged.item()


def test_a_truncated_cg_run_is_not_converged_and_its_bound_holds(paper_grid):
    net, obs, _x, y = paper_grid
    xstar = _numpy_xstar(net, obs.accessible, 50.0, 10.0, y.numpy(), 1e-6)
    with pytest.warns(tf.AccuracyWarning):
        res = tf.reconstruct(obs, y, 1e-6, method="cg", max_iter=20)
    d = float(_dist(res.x0.numpy(), xstar))
    assert not res.converged.item() and float(res.error_bound) >= d
    # the recomputed residual, not CG's recurrence: it matches an independent one
    L = net.dense_laplacian().numpy()
    G = sampled_gramian(L, obs.accessible.numpy(), 50.0, 10.0)
    b = (G + 1e-6 * np.eye(net.n)) @ xstar
    r = np.linalg.norm(b - (G + 1e-6 * np.eye(net.n)) @ res.x0.numpy()) / np.linalg.norm(b)
    assert float(res.residual) == pytest.approx(r, rel=1e-6)


@pytest.mark.parametrize("method", ["lbfgs", "adam"])
def test_optimisers_that_stall_are_not_called_converged(paper_grid, method):
    net, obs, _x, y = paper_grid
    xstar = _numpy_xstar(net, obs.accessible, 50.0, 10.0, y.numpy(), 1e-6)
    with pytest.warns(tf.AccuracyWarning):
        res = tf.reconstruct(obs, y, 1e-6, method=method, max_iter=100)
    d = float(_dist(res.x0.numpy(), xstar))
    assert d > 1e-3 and not res.converged.item() and float(res.error_bound) >= d


def test_results_say_which_route_ran(paper_grid):
    net, obs, x, y = paper_grid
    assert tf.reconstruct(obs, y).route == "direct/rows"
    assert tf.reconstruct(obs, y, method="cg", operator="sweep").route == "cg/sweep"
    scattered = tf.Observer(net, [0, 13, 27, 44, 58, 71, 99])
    assert tf.reconstruct(scattered, scattered.observe(x), 1e-3).route == "direct/modal"
    cheb = tf.Observer(tf.grid(4), [0, 1, 2, 3], T=2.0, propagator="chebyshev")
    assert tf.reconstruct(cheb, cheb.observe(torch.rand(16, dtype=F64)), 1e-2).route == "cg/sweep"


# ------------------------------------------------------------------ unobservable parts
def test_unobservable_components_are_refused_or_returned_at_the_prior():
    # two components: a chain 0-1-2-3 (robot 0 read) and a triangle 4-5-6 nobody reads, plus
    # an isolated robot 7
    net = tf.from_edges([(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (4, 6)], 8)
    obs = tf.Observer(net, [0], T=4.0)
    x = torch.arange(8, dtype=F64) / 8
    y = obs.observe(x)
    with pytest.raises(ValueError, match=r"4 robot\(s\) \(first: \[4, 5, 6, 7\]\)"):
        tf.reconstruct(obs, y, 1e-4)
    prior = torch.full((8,), 0.25, dtype=F64)
    for method in ("direct", "cg"):
        res = tf.reconstruct(obs, y, 1e-4, method=method, prior=prior, unobservable="prior")
        assert res.unobservable.tolist() == [False] * 4 + [True] * 4
        assert torch.equal(res.x0[4:], prior[4:])
        # the observed component is the minimiser of its own problem (numpy, 4 robots)
        sub = tf.from_edges([(0, 1), (1, 2), (2, 3)], 4)
        ref = _independent_minimiser(sub, np.array([0]), 4.0, 10.0, y.numpy(), 1e-4, prior[:4].numpy())
        np.testing.assert_allclose(res.x0[:4].numpy(), ref, rtol=1e-7)
        assert res.converged.item()
    assert tf.unobservable_robots(obs).tolist() == [[False] * 4 + [True] * 4]
    assert not tf.unobservable_robots(tf.Observer(tf.grid(3), [4], T=1.0)).any()


# ------------------------------------------------------------------ option validation
@pytest.mark.parametrize("method, opts, exc, match", [
    ("cg", {"tol": float("nan")}, ValueError, "tol must be a finite number > 0"),
    ("adam", {"tol": float("nan")}, ValueError, "tol must be a finite number > 0"),
    ("cg", {"tol": 0.0}, ValueError, "tol must be a finite number > 0"),
    ("cg", {"max_iter": 0}, ValueError, "max_iter must be an integer >= 1"),
    ("cg", {"max_iter": 2.5}, TypeError, "max_iter must be an integer"),
    ("lbfgs", {"history_size": 0}, ValueError, "history_size must be an integer >= 1"),
    ("adam", {"lr": -1.0}, ValueError, "lr .* must be a finite number > 0"),
    ("adam", {"lr": True}, TypeError, "lr .* must be a real number"),
    ("cg", {"log_every": -1}, ValueError, "log_every must be an integer >= 0"),
    ("cg", {"tol": "1e-3"}, TypeError, "tol must be a real number"),
])
def test_every_option_is_validated_with_its_name(method, opts, exc, match):
    net = tf.grid(3)
    obs = tf.Observer(net, [0, 1, 2], T=1.0)
    y = obs.observe(torch.ones(9))
    with pytest.raises(exc, match=match):
        tf.reconstruct(obs, y, 1e-3, method=method, **opts)


def test_lam_refinement_and_threshold_are_validated():
    net = tf.grid(3)
    obs = tf.Observer(net, [0, 1, 2], T=1.0)
    y = obs.observe(torch.ones(9))
    with pytest.raises(TypeError, match="lam must be a number"):
        tf.reconstruct(obs, y, True)
    with pytest.raises(ValueError, match="lam must be a finite number >= 0"):
        tf.reconstruct(obs, y, float("inf"))
    with pytest.raises(TypeError, match="refine must be"):
        tf.reconstruct(obs, y, 1e-3, refine="yes")
    with pytest.raises(ValueError, match="max_error_bound"):
        tf.reconstruct(obs, y, 1e-3, max_error_bound=0)
    with pytest.raises(ValueError, match="unobservable must be"):
        tf.reconstruct(obs, y, 1e-3, unobservable="zero")


# ------------------------------------------------------------------ solver behaviour
def test_log_every_reports_progress(paper_grid, caplog):
    _, obs, _, y = paper_grid
    with caplog.at_level("INFO", logger="torchfield"):
        res = tf.reconstruct(obs, y, 1e-6, method="cg", log_every=50)
    lines = [r.message for r in caplog.records if "cg iteration" in r.message]
    # The loop reads the masks every sync_every = 8 iterations, so it may run up to 7 past the
    # field's last iteration (logging them) before it notices.
    it = int(res.iterations)
    assert it // 50 <= len(lines) <= (it + 7) // 50
    assert lines[0].startswith("cg iteration 50: 1/1 fields active, max rel. residual")


def test_warm_start_from_the_minimiser_needs_no_iteration(paper_grid):
    _, obs, _, y = paper_grid
    xstar = tf.reconstruct(obs, y, 1e-6, method="direct").x0
    res = tf.reconstruct(obs, y, 1e-6, method="cg", x_init=xstar, tol=1e-10)
    assert int(res.iterations) == 0 and res.converged.item()
    cold = tf.reconstruct(obs, y, 1e-6, method="cg", tol=1e-10)
    assert int(cold.iterations) > 50


def test_cg_stall_stops_a_field_at_its_floor(paper_grid, caplog):
    _, obs, _, y = paper_grid
    with caplog.at_level("WARNING", logger="torchfield"):
        res = tf.reconstruct(obs, y, 1e-6, method="cg", tol=1e-30, stall=5, max_iter=5000)
    assert res.info["stalled"] == 1 and int(res.iterations) < 5000
    assert any("stalled" in r.message for r in caplog.records)


def test_lam_zero_with_a_matrix_free_operator_is_never_certified():
    """At lam = 0 nothing bounds lambda_min(G) from below without the spectrum: no bound, so
    never 'converged', however small the residual."""
    net = tf.grid(4)
    obs = tf.Observer(net, [0, 1], T=2.0)
    y = obs.observe(tf.gaussian_field(net.positions))
    with pytest.warns(tf.AccuracyWarning, match="up to inf"):
        res = tf.reconstruct(obs, y, 0.0, method="cg", operator="sweep")
    assert not res.converged.item() and float(res.error_bound) == float("inf")


@pytest.mark.parametrize("prop, tol", [("rk4", 1e-11), ("chebyshev", 1e-13)])
def test_polynomial_gradients_against_a_dense_scipy_reference(prop, tol):
    """grad J = (G + lam I) x - b - lam p with G and b from scipy's expm: independent of the
    propagator's polynomial."""
    import scipy.linalg

    net = tf.random_geometric(15, 0.45, seed=4)
    acc = [0, 3, 8]
    T, rate, lam = 2.0, 10.0, 1e-2
    obs = tf.Observer(net, acc, T=T, rate=rate, propagator=prop)
    x = torch.randn(net.n, dtype=F64)
    y = torch.randn(round(T * rate) + 1, 3, dtype=F64)
    p = torch.randn(net.n, dtype=F64)
    g = obs.gradient(x, y, lam, prior=p)
    L = net.dense_laplacian().numpy()
    G = dense_gramian(L, acc, T, rate)
    w = trapezoid(round(T * rate), rate)
    b = sum(w[m] * scipy.linalg.expm(-L * m / rate)[acc].T @ y[m].numpy() for m in range(len(w)))
    ref = G @ x.numpy() - b + lam * (x.numpy() - p.numpy())
    assert np.linalg.norm(g.numpy() - ref) <= 10 * tol * T * (np.linalg.norm(x) + np.linalg.norm(b)) + 1e-12


def test_progress_is_off_without_a_terminal_and_on_when_asked(paper_grid, capsys, monkeypatch):
    from torchfield.progress import progress_enabled

    _, obs, _, y = paper_grid
    monkeypatch.delenv("TORCHFIELD_PROGRESS", raising=False)
    assert not progress_enabled()  # pytest's stderr is not a terminal: CI stays quiet
    tf.reconstruct(obs, y, 1e-6, method="cg")
    assert capsys.readouterr().err == ""
    monkeypatch.setenv("TORCHFIELD_PROGRESS", "1")
    assert progress_enabled() and not progress_enabled(False)
    tf.reconstruct(obs, y, 1e-6, method="cg")
    err = capsys.readouterr().err
    assert "cg" in err and "residual" in err
    monkeypatch.setenv("TORCHFIELD_PROGRESS", "0")
    tf.reconstruct(obs, y, 1e-6, method="cg", progress=True)  # the argument wins
    assert "cg" in capsys.readouterr().err
    with pytest.raises(TypeError, match="progress must be True, False or None"):
        tf.reconstruct(obs, y, 1e-6, method="cg", progress="yes")


def test_lam_rules_in_float32_choose_in_float64():
    """In float32 G's small eigenvalues are rounding noise next to lam: the rule's curves and the
    solve run on the float64 twin, so float32 picks the float64 lam and the same field."""
    net = tf.grid(10)
    x = tf.gaussian_field(net.positions)
    o64 = tf.Observer(net, net.first(30))
    y = o64.observe(x, noise=0.01, generator=torch.Generator().manual_seed(0))
    r64 = tf.reconstruct(o64, y, lam="gcv")
    r32 = tf.reconstruct(tf.Observer(net, net.first(30), dtype=torch.float32), y.float(), lam="gcv")
    assert r32.x0.dtype == torch.float32 and r32.converged.item()
    assert float(r32.lam) == pytest.approx(float(r64.lam), rel=1e-5)
    # the float32 run's own x*: its data are y rounded to float32
    xs = tf.reconstruct(o64, y.float().double(), lam=float(r32.lam), method="direct").x0
    assert float((r32.x0.double() - xs).norm() / xs.norm()) <= float(r32.error_bound)
    assert float((r32.x0.double() - r64.x0).norm() / r64.x0.norm()) <= 1e-5
    assert r32.route == r64.route == "direct/rows"


# ------------------------------------------------------------- the certificate at the extremes
def _scale_case():
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(8), T=5.0)
    x0 = tf.gaussian_field(net.positions)
    return obs, obs.observe(x0)


_MP_XSTAR: dict = {}


def _scale_case_xstar(obs, y):
    """The 60-digit minimiser of the scale case at lam = 1e-6, computed once per distinct data
    (the 20 cases of the test below share it)."""
    from conftest import mp_minimiser

    L, yn = obs.network.dense_laplacian().numpy(), y.numpy()
    key = (L.tobytes(), tuple(obs.accessible.tolist()), yn.tobytes())
    if key not in _MP_XSTAR:
        _MP_XSTAR[key] = mp_minimiser(L, obs.accessible.tolist(), 5.0, 10.0, yn, 1e-6)
    return _MP_XSTAR[key].copy()


@pytest.mark.parametrize("scale", [1e-300, 1e-160, 1e-155, 1e160, 1e200])
@pytest.mark.parametrize("method", ["auto", "cg", "direct", "lbfgs"])
def test_the_solve_is_invariant_to_the_data_scale(scale, method):
    """x* is linear in the data: a result for y * s is s times the one for y, certified alike.
    (Before, 1e-160 was 'converged' 38 % away, 1e-300 'converged' with bound 0, 1e160
    raised from inside torch and 1e-155 said G + lam I was singular.)"""
    obs, y = _scale_case()
    xstar = _scale_case_xstar(obs, y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tf.AccuracyWarning)
        one = tf.reconstruct(obs, y, method=method)
        res = tf.reconstruct(obs, y * scale, method=method)
    assert torch.isfinite(res.x0).all()
    dist = np.linalg.norm(res.x0.numpy() / scale - xstar) / np.linalg.norm(xstar)
    assert dist <= float(res.error_bound)
    assert bool(res.converged) == bool(one.converged)
    if method != "lbfgs":  # L-BFGS stops on its own test and is honest about it (not converged)
        assert bool(res.converged) and float(res.error_bound) < 1e-4
        np.testing.assert_allclose(float(res.error_bound), float(one.error_bound), rtol=0.5)
    if 1e-150 < scale < 1e150:  # J and its gradient scale as s^2 and s
        np.testing.assert_allclose(float(res.objective), scale ** 2 * float(one.objective), rtol=1e-6)


def test_a_lam_rule_is_invariant_to_the_data_scale():
    obs, y = _scale_case()
    gen = torch.Generator().manual_seed(3)
    y = y + 0.01 * torch.randn(y.shape, generator=gen, dtype=y.dtype)
    one = tf.reconstruct(obs, y, lam="gcv")
    for scale in (2.0 ** -1000, 2.0 ** 600):  # powers of two: the same problem, bit for bit
        res = tf.reconstruct(obs, y * scale, lam="gcv")
        assert float(res.lam) == float(one.lam)
        torch.testing.assert_close(res.x0 / scale, one.x0, rtol=1e-12, atol=0)
        assert bool(res.converged)
    res = tf.reconstruct(obs, y * 1e-250, lam="discrepancy", sigma=0.01 * 1e-250)
    ref = tf.reconstruct(obs, y, lam="discrepancy", sigma=0.01)
    np.testing.assert_allclose(float(res.lam), float(ref.lam), rtol=1e-8)


@pytest.mark.parametrize("stiff", [1e10, 1e12])
@pytest.mark.parametrize("method", ["auto", "cg", "direct"])
def test_stiff_links_are_not_certified_beyond_the_spectrum_accuracy(stiff, method):
    """A path with weights [1, stiff, 1] read at robot 0: the eigendecomposition is exact only
    to eps ||L|| ~ 1e-4..1e-3 absolute, which moves x* by 1e-5..1e-2 (mpmath at 60 digits).
    The bound must cover that (it did not: 'converged' with bound 1.4e-8, 8e-3 away)."""
    from conftest import mp_minimiser

    net = tf.from_edges([(0, 1), (1, 2), (2, 3)], 4, weights=[1.0, stiff, 1.0])
    obs = tf.Observer(net, [0], T=5.0)
    y = obs.observe(torch.tensor([1.0, -0.5, 0.25, 2.0], dtype=torch.float64))
    xstar = mp_minimiser(net.dense_laplacian().numpy(), [0], 5.0, 10.0, y.numpy(), 1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tf.AccuracyWarning)
        res = tf.reconstruct(obs, y, method=method)
    dist = np.linalg.norm(res.x0.numpy() - xstar) / np.linalg.norm(xstar)
    assert dist > 1e-8  # the case is hard: float64 resolves x* only to 1e-7..1e-4
    assert dist <= float(res.error_bound)
    assert not bool(res.converged)


def test_unit_links_stay_certified_with_the_spectrum_term():
    """The same path with unit weights: the spectrum term is small and the result certified,
    within its bound of the 60-digit minimiser."""
    from conftest import mp_minimiser

    net = tf.from_edges([(0, 1), (1, 2), (2, 3)], 4)
    for prop in ("eigh", "expm", "chebyshev"):
        obs = tf.Observer(net, [0], T=5.0, propagator=prop)
        y = obs.observe(torch.tensor([1.0, -0.5, 0.25, 2.0], dtype=torch.float64))
        res = tf.reconstruct(obs, y, method="direct")
        xstar = mp_minimiser(net.dense_laplacian().numpy(), [0], 5.0, 10.0, y.numpy(), 1e-6)
        dist = np.linalg.norm(res.x0.numpy() - xstar) / np.linalg.norm(xstar)
        assert bool(res.converged) and dist <= float(res.error_bound) < 1e-5, prop


def test_float32_objective_of_large_data_does_not_overflow():
    net = tf.chain(8)
    obs = tf.Observer(net, [0, 3], T=2.0, dtype=torch.float32)
    y = obs.observe(torch.rand(8, generator=torch.Generator().manual_seed(0)))
    one = tf.reconstruct(obs, y, 1e-3)
    big = tf.reconstruct(obs, y * 1e20, 1e-3)
    assert torch.isfinite(big.objective) and torch.isfinite(big.history).all()
    np.testing.assert_allclose(float(big.objective), 1e40 * float(one.objective), rtol=1e-3)
    gcv = tf.reconstruct(obs, y * 1e20, lam="gcv", prior="consensus")
    assert gcv.info["prior"] == "consensus" and torch.isfinite(gcv.objective)


def test_an_uncertified_warning_advises_only_what_applies_to_the_run():
    """float64 is advice for a float32 run only; a rule's too-small lam is named as the rule's
    (the solve ran in float64 already); more iterations only for an iterative method."""
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(8), T=5.0)
    y = obs.observe(tf.gaussian_field(net.positions), noise=1e-3, generator=torch.Generator().manual_seed(0))
    cases = [  # (observer, kwargs, must say, must not say)
        (obs, {"lam": "gcv", "max_error_bound": 1e-12}, "gcv rule chose lam down to", "float64"),
        (obs, {"lam": 1e-6, "max_error_bound": 1e-14}, "Raise lam", "float64"),
        (obs, {"lam": 1e-6, "method": "cg", "max_iter": 2}, "more iterations", "float64"),
        (obs.astype(torch.float32), {"lam": 1e-6, "refine": False}, "use float64", "iterations"),
    ]
    for o, kwargs, says, never in cases:
        with pytest.warns(tf.AccuracyWarning, match="not certified") as caught:
            tf.reconstruct(o, y.to(o.dtype), **kwargs)
        text = " ".join(str(w.message) for w in caught if issubclass(w.category, tf.AccuracyWarning))
        assert says in text and never not in text, (kwargs, text)


def test_every_route_reports_the_same_info_keys():
    from torchfield.solvers.result import INFO_KEYS

    net = tf.chain(8)
    obs = tf.Observer(net, [0, 7], T=2.0, rate=5.0)
    x = tf.gaussian_field(net.positions).double()
    y = torch.stack([obs.observe(x, noise=0.01, generator=torch.Generator().manual_seed(s)) for s in range(2)])
    y[1, 3, 0] = float("nan")  # the second field lost a sample: one Gramian per field
    results = {"direct": tf.reconstruct(obs, y[0], lam=1e-3),
               "cg": tf.reconstruct(obs, y[0], lam=1e-3, method="cg"),
               "rule": tf.reconstruct(obs, y[0], lam="gcv"),
               "rule per field": tf.reconstruct(obs, y, lam="gcv")}
    for name, r in results.items():
        assert set(INFO_KEYS) <= set(r.info), (name, sorted(r.info))
        assert r.info["propagator"] == obs.propagator_name and r.info["route"] == r.route, name
    assert results["rule"].info["rule"] == "gcv" and results["direct"].info["rule"] is None
    assert results["rule per field"].info["masks"] == "per-field"
    assert results["rule per field"].x0.shape == (2, 8) and results["rule per field"].lam.shape == (2,)
