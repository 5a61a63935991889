import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import dense_series, trapezoid

import torchfield as tf
import torchfield.plan as tfplan
from torchfield.networks import Network

F64 = torch.float64


def _autograd_grad(obs, x0, y, lam, prior=None, adjoint=False):
    x = x0.clone().requires_grad_(True)
    J = obs.objective(x, y, lam, prior=prior, adjoint=adjoint)
    (g,) = torch.autograd.grad(J.sum(), x)
    return g


def _rel(a, b):
    return float((a - b).norm() / b.norm())


@pytest.mark.parametrize("operator", ["sweep", "gramian"])
@pytest.mark.parametrize("prop", ["eigh", "spectral", "expm", "rk4", "chebyshev"])
def test_hand_adjoint_equals_autograd_float64_batched(prop, operator):
    net = tf.grid(6, 5)
    # rk4 at a loose tol: the adjoint is exact for the discrete scheme whatever its accuracy.
    opts = {"tol": 1e-5} if prop == "rk4" else {}
    obs = tf.Observer(net, net.first(9), T=5.0, propagator=prop, **opts)
    x_true = torch.randn(4, net.n, dtype=F64)
    y = obs.observe(x_true, noise=0.05, generator=torch.Generator().manual_seed(1))
    x0 = torch.randn(4, net.n, dtype=F64)
    prior = torch.randn(net.n, dtype=F64)
    g = obs.gradient(x0, y, lam=1e-2, prior=prior, operator=operator)
    assert g.shape == (4, net.n)
    assert _rel(g, _autograd_grad(obs, x0, y, 1e-2, prior)) <= 1e-10


@pytest.mark.parametrize("operator", ["sweep", "gramian"])
def test_hand_adjoint_equals_autograd_for_a_batch_of_topologies(operator):
    nets = [tf.chain(36), tf.grid(6), tf.grid(9, 4), tf.random_geometric(36, 0.35, seed=1)]
    obs = tf.Observer(nets, torch.arange(10), T=5.0, propagator="eigh")
    x0 = torch.randn(4, 3, 36, dtype=F64)
    y = obs.observe(torch.randn(4, 3, 36, dtype=F64))
    g = obs.gradient(x0, y, lam=1e-3, operator=operator)
    assert g.shape == (4, 3, 36)
    assert _rel(g, _autograd_grad(obs, x0, y, 1e-3)) <= 1e-10
    # and each topology's gradient is that network's own, also through select() (which
    # must slice the cached Gramian, not reuse the batch's)
    for i, net in enumerate(nets):
        gi = tf.Observer(net, torch.arange(10), T=5.0, propagator="expm").gradient(
            x0[i], y[i], 1e-3, operator="sweep")
        assert _rel(g[i], gi) <= 1e-10
        assert _rel(obs.select(i).gradient(x0[i], y[i], 1e-3, operator=operator), gi) <= 1e-10
    assert _rel(obs.select(-1).gradient(x0[-1], y[-1], 1e-3, operator=operator), gi) <= 1e-10
    with pytest.raises(IndexError):
        obs.select(4)


@pytest.mark.parametrize("prop", ["rk4", "chebyshev"])
def test_select_keeps_the_batch_polynomial(prop):
    """A topology selected from a batch uses the batch's polynomial (spectrum bound), so its
    results, and the batch's cached Gramian sliced to it, are the batch's topology g exactly."""
    nets = [tf.grid(6), tf.random_geometric(36, 0.4, seed=3)]  # very different max degrees
    obs = tf.Observer(nets, torch.arange(6), T=2.0, propagator=prop, tol=1e-4)
    x0 = torch.randn(2, 36, dtype=F64)
    y = obs.observe(torch.randn(2, 36, dtype=F64))
    obs.gramian()  # fills the batch's cache
    for g in range(2):
        one = obs.select(g)
        assert torch.allclose(one.observe(x0[g]), obs.observe(x0)[g], rtol=0, atol=1e-14)
        gs = one.gradient(x0[g], y[g], 1e-3)
        assert _rel(one.gradient(x0[g], y[g], 1e-3, operator="gramian"), gs) <= 1e-10


@pytest.mark.parametrize("prop", ["eigh", "spectral", "expm"])
def test_gramian_form_of_the_objective_matches_the_residual_form(prop):
    """J and grad J from the expanded quadratic (one adjoint sweep over the data, then products
    with the cached Gramian) equal the residual-series evaluation."""
    net = tf.grid(7, 4)
    obs = tf.Observer(net, net.first(8), T=4.0, propagator=prop)
    y = obs.observe(torch.randn(3, net.n, dtype=F64), noise=0.1, generator=torch.Generator().manual_seed(2))
    x0 = torch.randn(3, net.n, dtype=F64)
    Js, gs = obs.objective_and_gradient(x0, y, 1e-2, prior="consensus")  # default: sweeps
    Jg, gg = obs.objective_and_gradient(x0, y, 1e-2, prior="consensus", operator="gramian")
    assert float(((Jg - Js) / Js).abs().max()) <= 1e-12
    assert _rel(gg, gs) <= 1e-12
    # expm has no closed form: "gramian" probes G by sweeps (the dense form); auto keeps sweeps.
    assert obs._operator_form("gramian") == ("dense" if prop == "expm" else "modal")
    assert obs._operator_form("auto") == ("sweep" if prop == "expm" else "modal")


def test_optimiser_form_keeps_J_accurate_at_the_minimum():
    """The optimisers' Gramian form re-anchors on exact evaluations, so J stays accurate where
    the expanded quadratic cancels (at the truth J = 0 exactly for noise-free data)."""
    net = tf.grid(10)
    obs = tf.Observer(net, net.first(30))
    x = tf.gaussian_field(net.positions) + 1.0
    x3, y3, lam, p3, _ = obs._pair(x, obs.observe(x), 0.0, None)
    value_and_grad, used = obs.quadratic(y3, lam, p3, "auto", anchor_every=4)
    assert used == "rows"  # the first 30 robots of a 10 x 10 grid: three whole rows
    J0, _ = value_and_grad(torch.zeros_like(x3))  # evaluation 0: an anchor (J0 ~ 1e3)
    for t in (0.5, 0.8, 0.95):  # expansions
        J, g = value_and_grad(t * x3)
        J_exact, g_exact = obs._gradient(t * x3, y3, lam, p3)
        assert float((J - J_exact).abs()) <= 1e-12 * float(J0) and _rel(g, g_exact) <= 1e-10
    Ja, _ = value_and_grad(0.99 * x3)  # evaluation 4: a new anchor near the minimum (~1e-4 J0)
    J, g = value_and_grad(x3)  # expanded about it: J = 0 and g = 0 at the truth
    # Rounding relative to the anchor's J, not to J0: the expanded quadratic about 0
    # (torchfield.objective.gramian_gradient) gives ~2e-13 here, cancellation against J0 ~ 1e3.
    assert abs(float(J)) <= 1e-13 * float(Ja) and float(g.norm()) <= 1e-12


def test_caches_survive_inference_mode():
    net = tf.grid(5)
    for prop in ("eigh", "spectral", "expm"):
        obs = tf.Observer(net, net.first(5), T=2.0, propagator=prop)
        with torch.inference_mode():
            y = obs.observe(torch.randn(25, dtype=F64))
            obs.gramian()
        xa = torch.randn(25, dtype=F64, requires_grad=True)
        obs.objective(xa, y.clone(), 1e-3, adjoint=False).backward()  # taped: saves cached operators
        assert xa.grad is not None and torch.isfinite(xa.grad).all()


def test_the_public_gramian_is_a_copy_of_the_cached_one():
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(5), T=3.0)
    y = obs.observe(torch.randn(net.n, dtype=F64))
    before = tf.reconstruct(obs, y, 1e-3, method="direct").x0
    obs.gramian().zero_()
    assert torch.equal(tf.reconstruct(obs, y, 1e-3, method="direct").x0, before)


def test_hand_adjoint_float32_close_to_autograd():
    net = tf.grid(8)
    obs = tf.Observer(net, net.first(20), T=10.0, dtype=torch.float32)
    y = obs.observe(tf.gaussian_field(net.positions))
    x0 = torch.rand(2, net.n)
    g = obs.gradient(x0, y, lam=1e-4)
    assert g.dtype == torch.float32
    assert _rel(g, _autograd_grad(obs, x0, y, 1e-4)) <= 1e-4


def test_gradient_against_finite_differences_and_closed_form():
    net = tf.ring(15)
    obs = tf.Observer(net, [0, 4, 7], T=3.0, rate=5.0, propagator="expm")
    x0 = torch.randn(net.n, dtype=F64)
    y = obs.observe(torch.randn(net.n, dtype=F64))
    lam = 0.1
    g = obs.gradient(x0, y, lam)
    for _ in range(3):
        v = torch.randn(net.n, dtype=F64)
        eps = 1e-3  # J is quadratic: the central difference is exact up to rounding
        fd = (obs.objective(x0 + eps * v, y, lam) - obs.objective(x0 - eps * v, y, lam)) / (2 * eps)
        assert abs(float(fd - g @ v)) <= 1e-8 * max(1.0, abs(float(fd)))


def test_objective_matches_an_independent_dense_computation():
    net = tf.grid(4, 3)
    acc = np.array([0, 5, 11])
    T, rate, lam = 2.0, 10.0, 0.3
    x0 = np.random.randn(net.n)
    prior = np.random.randn(net.n)
    y = np.random.randn(round(T * rate) + 1, 3)
    L = net.dense_laplacian().numpy()
    r = dense_series(L, acc, x0, T, rate)[0] - y
    w = trapezoid(round(T * rate), rate)
    J_ref = 0.5 * np.sum(w[:, None] * r**2) + 0.5 * lam * np.sum((x0 - prior) ** 2)
    g_ref = sum(w[m] * scipy.linalg.expm(-L * m / rate)[acc].T @ r[m]
                for m in range(len(w))) + lam * (x0 - prior)
    for prop in ["eigh", "spectral", "expm"]:
        obs = tf.Observer(net, torch.as_tensor(acc), T=T, rate=rate, propagator=prop)
        J, g = obs.objective_and_gradient(torch.as_tensor(x0), torch.as_tensor(y), lam, prior=torch.as_tensor(prior))
        assert abs(float(J) - J_ref) <= 1e-12 * J_ref
        np.testing.assert_allclose(g.numpy(), g_ref, rtol=1e-10, atol=1e-12)
        # the backward pass of objective() (the hand-written adjoint) in x0, y and the prior
        xt, yt, pt = (torch.tensor(v, requires_grad=True) for v in (x0, y, prior))
        obs.objective(xt, yt, lam, prior=pt).backward()
        np.testing.assert_allclose(xt.grad.numpy(), g_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(yt.grad.numpy(), -w[:, None] * r, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(pt.grad.numpy(), -lam * (x0 - prior), rtol=1e-10, atol=1e-12)


def test_objective_composes_with_other_losses_through_the_adjoint_function():
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(5), T=5.0)
    y = obs.observe(tf.gaussian_field(net.positions))
    x = torch.zeros(net.n, dtype=F64, requires_grad=True)
    loss = obs.objective(x, y, 1e-3) * 2.0 + (x**2).sum()
    loss.backward()
    expected = 2.0 * obs.gradient(torch.zeros(net.n, dtype=F64), y, 1e-3) + 0.0
    assert torch.allclose(x.grad, expected, atol=1e-13)


def test_observe_with_adjoint_backward_matches_autograd():
    net = tf.chain(20)
    obs = tf.Observer(net, net.first(4), T=2.0)
    x = torch.randn(3, 20, dtype=F64, requires_grad=True)
    w = torch.randn(3, 21, 4, dtype=F64)
    (ga,) = torch.autograd.grad((obs.observe(x) * w).sum(), x)
    (gh,) = torch.autograd.grad((obs.observe(x, adjoint=True) * w).sum(), x)
    assert _rel(gh, ga) <= 1e-12


def test_shapes_single_and_batched():
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(3), T=1.0)
    assert obs.M == 10 and obs.observe(torch.zeros(16)).shape == (11, 3)
    assert obs.observe(torch.zeros(5, 16)).shape == (5, 11, 3)
    assert obs.t[-1] == 1.0 and abs(float(obs.weights.sum()) - 1.0) < 1e-15
    nets = tf.Observer([net, tf.chain(16)], net.first(3), T=1.0)
    assert nets.observe(torch.zeros(16)).shape == (2, 11, 3)  # one field on every topology


def test_noise_is_seeded_and_has_the_requested_level():
    net = tf.grid(10)
    obs = tf.Observer(net, net.first(30))
    x0 = tf.gaussian_field(net.positions)
    clean = obs.observe(x0)
    a = obs.observe(x0, noise=0.05, generator=torch.Generator().manual_seed(3))
    b = obs.observe(x0, noise=0.05, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    assert abs(float((a - clean).std()) - 0.05) < 0.002  # 15030 samples


def test_consensus_prior_is_the_mean_of_the_last_sample():
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(5), T=50.0)
    y = obs.observe(torch.full((25,), 36.0, dtype=F64) + torch.randn(25, dtype=F64))
    lam = 1.0
    x0 = torch.zeros(25, dtype=F64)
    g = obs.gradient(x0, y, lam, prior="consensus")
    g0 = obs.gradient(x0, y, 0.0)
    assert torch.allclose(g - g0, lam * (x0 - y[-1].mean()), atol=1e-12)


BAD = [
    (lambda n: tf.Observer(n, [], T=1.0), ValueError, "empty"),
    (lambda n: tf.Observer(n, torch.arange(17), T=1.0), ValueError, "exceeds N"),
    (lambda n: tf.Observer(n, [0, 3, 3], T=1.0), ValueError, "duplicate accessible indices: \\[3\\]"),
    (lambda n: tf.Observer(n, [0, 16], T=1.0), ValueError, "out of range 0..15: \\[16\\]"),
    (lambda n: tf.Observer(n, [-1], T=1.0), ValueError, "out of range"),
    (lambda n: tf.Observer(n, [0.5], T=1.0), TypeError, "integers"),
    (lambda n: tf.Observer(n, [0], T=0.0), ValueError, "horizon T"),
    (lambda n: tf.Observer(n, [0], T=-1.0), ValueError, "horizon T"),
    (lambda n: tf.Observer(n, [0], T=1.0, rate=0.0), ValueError, "sampling rate"),
    (lambda n: tf.Observer(n, [0], T=1.0, rate=float("nan")), ValueError, "sampling rate"),
    (lambda n: tf.Observer(n, [0], T=1.0, propagator="euler"), ValueError, "unknown propagator 'euler'"),
    (lambda n: tf.Observer(n, [0], T=1.0, dtype=torch.int64), TypeError, "dtype"),
    (lambda n: tf.Observer([n, tf.grid(5)], [0], T=1.0), ValueError, "same N"),
]


@pytest.mark.parametrize("make,exc,match", BAD)
def test_bad_observer_input_is_named(make, exc, match):
    with pytest.raises(exc, match=match):
        make(tf.grid(4))


def test_network_with_no_edges_is_rejected():
    empty = Network(3, torch.zeros(0, 2, dtype=torch.long), torch.zeros(0, dtype=F64),
                    torch.rand(3, 2, dtype=F64), "isolated")
    with pytest.raises(ValueError, match="no edges"):
        tf.Observer(empty, [0], T=1.0)


@pytest.mark.parametrize("call,match", [
    (lambda o, y: o.gradient(torch.zeros(16), y, lam=-1.0), "lam"),
    (lambda o, y: o.gradient(torch.zeros(16), y[:-1]), "M\\+1, k"),
    (lambda o, y: o.gradient(torch.zeros(16), y[:, :2]), "M\\+1, k"),
    (lambda o, y: o.gradient(torch.zeros(15), y), "N=16"),
    (lambda o, y: o.gradient(torch.zeros(16), y.clone().index_fill_(0, torch.tensor([2]), float("inf"))), "y contains"),
    (lambda o, y: o.gradient(torch.full((16,), float("inf")), y), "x0 contains"),
    (lambda o, y: o.observe(torch.full((16,), float("nan"))), "x0 contains"),
    (lambda o, y: o.observe(torch.zeros(16), noise=-1.0), "noise"),
    (lambda o, y: o.gradient(torch.zeros(2, 16), torch.stack([y] * 3)), "does not match"),
    (lambda o, y: o.gradient(torch.zeros(16), y, prior="mean"), "unknown prior"),
    (lambda o, y: o.gradient(torch.zeros(16), y, operator="dense"), "unknown operator 'dense'"),
])
def test_bad_call_input_is_named(call, match):
    obs = tf.Observer(tf.grid(4), [0, 1, 2], T=1.0)
    y = obs.observe(torch.ones(16))
    with pytest.raises(ValueError, match=match):
        call(obs, y)


def test_topology_batch_aligns_fields_with_topologies_even_when_G_equals_B():
    nets = [tf.chain(16), tf.grid(4)]
    obs = tf.Observer(nets, torch.arange(4), T=1.0)
    X = torch.randn(2, 16, dtype=F64)
    y = obs.observe(X[:, None].expand(2, 2, 16))  # (G=2, B=2): field g on topology g, twice
    J = obs.objective(X, y, 0.0)  # (G, N) must pair with topology g, not with field b
    assert J.shape == (2, 2) and float(J.abs().max()) < 1e-25


def test_objective_backward_reaches_the_data_and_the_prior():
    obs = tf.Observer(tf.grid(4), [0, 1, 5], T=1.0)
    x = torch.randn(16, dtype=F64)
    y0, p0 = obs.observe(torch.randn(16, dtype=F64)), torch.randn(16, dtype=F64)
    for adjoint in (True, False):
        y, p = y0.clone().requires_grad_(True), p0.clone().requires_grad_(True)
        obs.objective(x, y, 0.5, prior=p, adjoint=adjoint).backward()
        if adjoint:
            gy, gp = y.grad, p.grad
    assert torch.allclose(gy, y.grad, atol=1e-14) and torch.allclose(gp, p.grad, atol=1e-14)


def test_horizon_is_the_sampled_one():
    obs = tf.Observer(tf.grid(4), [0], T=1.04, rate=10.0)
    assert obs.M == 10 and obs.T == 1.0 and float(obs.t[-1]) == obs.T


def test_auto_form_holds_g_as_a_matrix_only_where_it_is_closed_form_and_fits(monkeypatch):
    from torchfield import normal

    obs = tf.Observer([tf.grid(4)] * 3, torch.tensor([0, 5, 6, 9]), T=1.0)  # 3 topologies, N = 16
    assert obs._operator_form("auto") == "modal"
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 15)
    assert obs._operator_form("auto") == "kernel"  # matrix-free, the time kernel in low rank
    assert obs._operator_form("gramian") == "modal"  # asked for explicitly: still a matrix
    assert tf.Observer(tf.grid(4), [0], T=1.0, propagator="expm")._operator_form("auto") == "sweep"


def test_block_caches_do_not_evict_the_modal_gramian():
    net = tf.grid(5)
    obs = tf.Observer(net, [0, 7, 12], T=2.0, propagator="eigh")
    y = obs.observe(torch.randn(net.n, dtype=F64))
    res = tf.reconstruct(obs, y, 1e-3)
    assert res.route == "direct/modal"
    Gh = obs.propagator.modal_gramian(obs.M)
    for c in range(1, 30):  # many block lengths (they vary with B and with the tail block)
        obs.propagator._powers(c)
    assert obs.propagator.modal_gramian(obs.M) is Gh
    assert sum(isinstance(k, int) for k in obs.propagator._ops) <= 8


@pytest.mark.parametrize("make, exc, match", [
    (lambda: tf.Observer(tf.grid(3), [0], T=True), TypeError, "observation horizon T must be a real number"),
    (lambda: tf.Observer(tf.grid(3), [0], T="50"), TypeError, "observation horizon T must be a real number"),
    (lambda: tf.Observer(tf.grid(3), [0], rate=True), TypeError, "sampling rate must be a real number"),
    (lambda: tf.Observer(tf.grid(3), [0], T=1e9, rate=10.0), ValueError, "GiB per field; lower T or rate"),
])
def test_numbers_are_numbers(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_noise_and_fields_must_be_real():
    obs = tf.Observer(tf.grid(3), [0, 1], T=1.0)
    with pytest.raises(TypeError, match="noise .* must be a real number"):
        obs.observe(torch.ones(9), noise=True)
    with pytest.raises(TypeError, match="x0 must be real"):
        obs.observe(torch.ones(9, dtype=torch.complex128))
    y = obs.observe(torch.ones(9))
    with pytest.raises(TypeError, match="y must be real"):
        tf.reconstruct(obs, y.to(torch.complex128), 1e-3)
    with pytest.raises(TypeError, match="x0 must be real numbers"):
        obs.observe(np.array(["a"] * 9))


def test_network_constructors_refuse_what_they_would_silently_change():
    import networkx as nx

    with pytest.raises(TypeError, match=r"non-integer values such as \[1.7\]"):
        tf.from_edges([(0, 1.7)], 3)
    with pytest.raises(ValueError, match="1 robot\\(s\\) with NaN or inf"):
        tf.from_edges([(0, 1)], 2, positions=[[0.0, float("nan")], [1.0, 1.0]])
    g = nx.DiGraph([(0, 1), (1, 0), (1, 2)])
    with pytest.raises(ValueError, match="directed.*symmetrize"):
        tf.from_networkx(g)
    net = tf.from_networkx(g, directed="symmetrize")
    assert net.edges.tolist() == [[0, 1], [1, 2]] and net.weights.tolist() == [2.0, 1.0]


def test_empty_batches_and_string_accessible_sets_are_refused_clearly():
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(8), T=5.0)
    empty = torch.zeros(0, obs.M + 1, 8, dtype=F64)
    for call in (lambda: tf.reconstruct(obs, empty), lambda: tf.choose_lam(obs, empty),
                 lambda: tf.posterior(obs, empty, 1e-3, 0.01)):
        with pytest.raises(ValueError, match="y holds no series"):
            call()
    for bad in ("0,1", b"01"):
        with pytest.raises(TypeError, match="index list such as"):
            tf.Observer(net, bad, T=5.0)
    with pytest.raises(TypeError, match="integer robot indices"):
        tf.Observer(net, [[0, 1], [2]], T=5.0)


def test_a_long_rk4_sweep_shows_its_progress(monkeypatch, capsys):
    import torchfield.propagators as propagators_module

    net = tf.chain(6)
    obs = tf.Observer(net, [0], T=2.0, propagator="rk4")
    monkeypatch.setenv("TORCHFIELD_PROGRESS", "1")
    monkeypatch.setattr(propagators_module, "RK4_WARN_WORK", 0.0)  # as if the sweep were long
    y = obs.observe(torch.ones(6, dtype=F64))
    obs.gradient(torch.zeros(6, dtype=F64), y)
    err = capsys.readouterr().err
    assert "rk4 forward sweep" in err and "rk4 adjoint sweep" in err
    monkeypatch.setattr(propagators_module, "RK4_WARN_WORK", 1e9)  # short sweeps stay quiet
    obs.observe(torch.ones(6, dtype=F64))
    assert "sweep" not in capsys.readouterr().err
