"""Every form of G + lam I (torchfield.normal) agrees with a dense scipy reference and with the others."""

import numpy as np
import pytest
import torch
from conftest import dense_gramian

import torchfield as tf
import torchfield.plan as tfplan
from torchfield.normal import resolve_form

F64 = torch.float64

# (network, accessible set, propagator, forms that apply)
CASES = {
    "grid-rows": (lambda: tf.grid(5, 4), [0, 1, 2, 3, 4, 10, 11, 12, 13, 14], "spectral",
                  ("sweep", "kernel", "dense", "modal", "rows")),
    "grid-rows-eigh": (lambda: tf.grid(4, 3), list(range(4)), "eigh",
                       ("sweep", "kernel", "dense", "modal", "rows")),
    "grid-rows-expm": (lambda: tf.grid(4, 3), list(range(8)), "expm", ("sweep", "dense", "rows")),
    "grid-scattered": (lambda: tf.grid(4, 5), [0, 6, 13, 19], "spectral",
                       ("sweep", "kernel", "dense", "modal")),
    "chain": (lambda: tf.chain(12), [0, 5, 6], "spectral", ("sweep", "kernel", "dense", "modal")),
    "ring": (lambda: tf.ring(10), [0, 3], "spectral", ("sweep", "kernel", "dense", "modal")),
    "rgg-eigh": (lambda: tf.random_geometric(14, 0.45, seed=1), [0, 4, 9], "eigh",
                 ("sweep", "kernel", "dense", "modal")),
    "rgg-chebyshev": (lambda: tf.random_geometric(14, 0.45, seed=1), [0, 4, 9], "chebyshev", ("sweep", "dense")),
}
T, RATE = 3.0, 10.0


def _setup(name):
    make, acc, prop, forms = CASES[name]
    net = make()
    obs = tf.Observer(net, acc, T=T, rate=RATE, propagator=prop)
    G = dense_gramian(net.dense_laplacian().numpy(), np.asarray(acc), T, RATE)
    return net, obs, G, forms


@pytest.mark.parametrize("name", sorted(CASES))
def test_every_form_agrees_with_a_dense_scipy_gramian(name):
    net, obs, G, forms = _setup(name)
    lam = 1e-3
    A = G + lam * np.eye(net.n)
    v = torch.randn(1, 3, net.n, dtype=F64)
    Av = np.einsum("ij,bj->bi", A, v[0].numpy())
    tol = 1e-9  # chebyshev's default tol is 1e-13: well inside
    for form in forms:
        ne = obs.normal_equations(lam, form)
        assert ne.form == form
        np.testing.assert_allclose(ne.matvec(v)[0].numpy(), Av, rtol=tol, atol=tol * np.abs(Av).max())
        np.testing.assert_allclose(float(ne.trace()[0]), np.trace(G), rtol=1e-11)
        if form == "kernel":  # products of a Gramian within product_error of G, and it is small
            assert 0 < ne.product_error <= 1e-9 * np.linalg.norm(G, 2)
            E = ne.gram(v)[0].numpy() - v[0].numpy() @ G
            assert np.linalg.norm(E, axis=1).max() <= ne.product_error * np.linalg.norm(v[0].numpy(), axis=1).max()
        if not ne.has_matrix:
            with pytest.raises(NotImplementedError, match="matrix-free"):
                ne.eigh()
            continue
        x = ne.solve(v)[0].numpy()
        np.testing.assert_allclose(x, np.linalg.solve(A, v[0].numpy().T).T, rtol=1e-7, atol=1e-9 * np.abs(x).max())
        g_ref = np.linalg.eigvalsh(G)
        np.testing.assert_allclose(ne.eigvalsh()[0].numpy(), g_ref, atol=1e-10 * g_ref.max())
        np.testing.assert_allclose(ne.diagonal()[0].numpy(), np.diag(G), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ne.inverse_diagonal()[0].numpy(), np.diag(np.linalg.inv(A)), rtol=1e-8)
        np.testing.assert_allclose(float(ne.logdet()[0]), np.linalg.slogdet(A)[1], rtol=1e-10)
        c = ne.project(v)
        assert torch.allclose(ne.unproject(c), v, atol=1e-12)  # orthonormal eigenbasis
        # project diagonalises G: U^T G v = g * U^T v
        g, _ = ne.eigh()
        assert torch.allclose(ne.project(ne.gram(v)), g[:, None, :] * c, atol=1e-10)
        # shift shares the eigendecomposition and gives the other lam's solve
        ne2 = ne.shift(0.5)
        assert ne2._cache is ne._cache
        np.testing.assert_allclose(ne2.solve(v)[0].numpy(),
                                   np.linalg.solve(G + 0.5 * np.eye(net.n), v[0].numpy().T).T, rtol=1e-9)


@pytest.mark.parametrize("name", sorted(CASES))
def test_bounds_hold(name):
    _net, obs, G, forms = _setup(name)
    g = np.linalg.eigvalsh(G)
    for form in forms:
        ne = obs.normal_equations(1e-4, form)
        assert float(ne.norm_bound()[0]) >= g.max()
        assert float(ne.lower_bound()[0]) <= g.min() + 1e-4 + 1e-15
        if ne.has_matrix:
            ne.eigh()  # with the spectrum known, the bounds tighten and still hold
            assert g.max() <= float(ne.norm_bound()[0]) <= g.max() * (1 + 1e-10)
            assert float(ne.lower_bound()[0]) <= g.min() + 1e-4 + 1e-15


def test_rhs_is_the_adjoint_of_the_data():
    net, obs, G, _ = _setup("grid-scattered")
    x = torch.randn(net.n, dtype=F64)
    y = obs.observe(x)
    ne = obs.normal_equations(0.0, "modal")
    _, y3, *_ = obs._pair(x, y, 0.0, None)
    # b = sum_m w_m Phi^m C^T y_m = G x for noise-free data
    np.testing.assert_allclose(ne.rhs(y3)[0, 0].numpy(), G @ x.numpy(), rtol=1e-10)


def test_topology_batch_forms_hold_one_matrix_per_topology():
    nets = [tf.grid(4), tf.grid(4)]
    acc = torch.tensor([[0, 1, 2, 3], [0, 5, 10, 15]])
    obs = tf.Observer(nets, acc, T=2.0)
    ne = obs.normal_equations(1e-2, "modal")
    v = torch.randn(2, 2, 16, dtype=F64)
    for g in range(2):
        G = dense_gramian(nets[g].dense_laplacian().numpy(), acc[g].numpy(), 2.0, 10.0)
        np.testing.assert_allclose(ne.matvec(v)[g].numpy(), v[g].numpy() @ (G + 1e-2 * np.eye(16)), rtol=1e-9)


def test_auto_policy_and_refusals():
    assert resolve_form(tf.Observer(tf.grid(10), tf.grid(10).first(30)), "auto") == "rows"
    assert resolve_form(tf.Observer(tf.grid(10), [0, 11, 57]), "auto") == "modal"
    cheb = tf.Observer(tf.grid(5), tf.grid(5).first(5), T=1.0, propagator="chebyshev")
    assert resolve_form(cheb, "auto") == "sweep" and resolve_form(cheb, "matrix") == "dense"
    with pytest.raises(ValueError, match="modal form needs a spectral propagator"):
        resolve_form(cheb, "modal")
    with pytest.raises(ValueError, match="kernel form needs a spectral propagator"):
        resolve_form(cheb, "kernel")
    with pytest.raises(ValueError, match="whole rows"):
        resolve_form(tf.Observer(tf.grid(4), [0, 1], T=1.0), "rows")
    with pytest.raises(ValueError, match="unknown form 'magic'"):
        resolve_form(cheb, "magic")
    with pytest.raises(TypeError, match="lam must be a number"):
        cheb.normal_equations(True)
    with pytest.raises(ValueError, match="finite number >= 0"):
        cheb.normal_equations(-1.0)


def test_rows_form_works_chunk_by_chunk(monkeypatch):
    """Blocks formed a chunk at a time (as at N = 10^6) give the same products and solves."""
    from torchfield.normal import forms

    net = tf.grid(6, 5)
    obs = tf.Observer(net, net.first(12), T=2.0)
    v = torch.randn(1, 2, net.n, dtype=F64)
    whole = obs.normal_equations(1e-3, "rows")
    ref_mv, ref_x = whole.matvec(v), whole.solve(v)
    monkeypatch.setattr(forms, "CHUNK_ELEMENTS", 2 * 5 * 5)  # two blocks per chunk
    monkeypatch.setattr(forms, "CACHE_ELEMENTS", 1)  # nothing kept between calls
    obs2 = tf.Observer(net, net.first(12), T=2.0)
    ne = obs2.normal_equations(1e-3, "rows")
    assert not ne._keep and not ne._keep_factors
    assert torch.allclose(ne.matvec(v), ref_mv, atol=1e-13)
    x = ne.solve(v)
    assert torch.allclose(x, ref_x, atol=1e-10)
    # the streamed solve keeps G x of its solution, formed from the same blocks
    assert ne._cache["gram_memo"][0] is x
    assert torch.allclose(ne.shift(0.0).gram(x), whole.gram(x), atol=1e-13)
    x.mul_(2.0)  # changed in place: the memo no longer applies
    assert torch.allclose(ne.gram(x), whole.gram(x), atol=1e-13)


def test_sampled_kernel_matches_40_digit_sums(monkeypatch):
    """The modal time kernel from per-rate expm1 tables: against 40-digit sums of the series
    (zero, slow and fast rates, both end conventions), and the same across chunk boundaries."""
    import mpmath as mp

    from torchfield import timekernel as kernel

    rates = torch.tensor([0.0, 1e-12, 2.5e-7, 1e-3, 0.1, 1.0, 4.0, 8.0], dtype=F64)
    mp.mp.dps = 40
    for M, h, ends in ((500, 0.1, (0.5, 0.5)), (7, 0.3, (0.0, 0.0))):
        K = kernel.sampled_kernel(rates, rates, M, h, ends)
        for i in range(len(rates)):
            for j in range(len(rates)):
                q = mp.e ** (-(mp.mpf(float(rates[i])) + mp.mpf(float(rates[j]))) * mp.mpf(h))
                ref = mp.mpf(h) * (mp.fsum(q**m for m in range(M + 1)) - ends[0] - ends[1] * q**M)
                assert abs(float(K[i, j]) - ref) <= 4e-16 * abs(ref), (M, i, j)
    a = torch.rand(2, 1, 13, dtype=F64, generator=torch.Generator().manual_seed(1))
    b = torch.rand(1, 3, 5, dtype=F64, generator=torch.Generator().manual_seed(2))
    whole = kernel.sampled_kernel(a, b, 40, 0.1)
    monkeypatch.setattr(kernel, "_KERNEL_CHUNK", 7)  # a row or two per chunk
    assert whole.shape == (2, 3, 13, 5) and torch.equal(kernel.sampled_kernel(a, b, 40, 0.1), whole)


def test_split_kernel_matches_the_direct_sums():
    """The rows form's kernel without a transcendental per entry: against the closed form and
    against 40-digit sums of the series, slow modes (s h ~ 1e-7) and s = 0 included."""
    import mpmath as mp

    from torchfield.networks import path_eigenvalues
    from torchfield.timekernel import sampled_kernel, split_kernel

    mu, nu = path_eigenvalues(7), path_eigenvalues(2000)[:9]  # nu_1 ~ 2.5e-6
    M, h = 500, 0.1
    rates = mu[:, None] + nu[None, :]
    P = torch.rand(9, 9, dtype=F64, generator=torch.Generator().manual_seed(0)) + 0.1
    K = split_kernel(2 * mu, nu, M, h, P)
    direct = sampled_kernel(rates, rates, M, h) * P
    assert float(((K - direct).abs() / direct).max()) < 4e-15
    mp.mp.dps = 40
    for a, i, j in [(0, 0, 0), (0, 0, 1), (0, 1, 1), (1, 0, 0), (6, 8, 3)]:
        s = 2 * mp.mpf(float(mu[a])) + mp.mpf(float(nu[i])) + mp.mpf(float(nu[j]))
        q = mp.e ** (-s * mp.mpf(h))
        ref = mp.mpf(h) * (sum(q**m for m in range(M + 1)) - (1 + q**M) / 2) * mp.mpf(float(P[i, j]))
        assert abs(float(K[a, i, j]) - ref) <= 4e-16 * ref


def test_factorisations_are_kept_per_form_and_only_for_the_last_few_lam():
    net = tf.chain(40)
    obs = tf.Observer(net, [0, 13, 27], T=2.0)
    v = torch.randn(1, 1, net.n, dtype=F64)
    ne = obs.normal_equations(1e-3, "modal")  # the modal blocks live on the propagator ...
    ne.solve(v)
    assert ne.factor_cached()  # ... but the factor is kept here, so a second solve is O(N^2)
    for lam in (1e-2, 1e-1, 1.0, 10.0):
        ne.shift(lam).solve(v)
    assert sum(1 for k in ne._cache if isinstance(k, tuple) and k[0] == "chol") == 3


def test_reconstruct_runs_under_inference_mode():
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(5), T=2.0)
    with torch.inference_mode():
        y = obs.observe(tf.gaussian_field(net.positions))
        res = tf.reconstruct(obs, y, 1e-3)
    assert res.converged.item()


def test_auto_uses_the_kernel_form_beyond_the_matrix_limit(monkeypatch):
    from torchfield import normal

    obs = tf.Observer(tf.grid(6), [0, 7, 20], T=2.0)
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 16)
    assert resolve_form(obs, "auto") == "kernel"
    assert resolve_form(tf.Observer(tf.grid(6), [0, 7, 20], T=2.0, propagator="chebyshev"), "auto") == "sweep"


def test_time_factor_bounds_the_kernel_error():
    from torchfield.timekernel import sampled_kernel, time_factor

    rates = torch.cat([torch.zeros(1, dtype=F64), torch.rand(300, dtype=F64, generator=torch.Generator().manual_seed(0)) * 8])
    for tol in (None, 1e-8):
        A, err = time_factor(rates, 500, 0.1, tol=tol)
        K = sampled_kernel(rates, rates, 500, 0.1)
        true = float(torch.linalg.matrix_norm(K - A @ A.T, 2))
        assert true <= err
        assert err <= (1e-7 if tol else 1e-10) * float(torch.linalg.matrix_norm(K, 2))
        assert A.shape[-1] < 60  # low rank whatever N and M


def test_a_streamed_solve_leaves_a_cached_gramian_as_it_was(monkeypatch):
    """The modal form's blocks are views of the propagator's cached Gramian: a solve that
    streams them (nothing kept, as for a large topology batch) must not add lam into them."""
    from torchfield.normal import forms

    net = tf.chain(12)
    x = tf.gaussian_field(net.positions)
    y = tf.Observer(net, [0, 5], T=5.0).observe(x)
    want = tf.reconstruct(tf.Observer(net, [0, 5], T=5.0), y, lam=1e-2, method="direct").x0
    monkeypatch.setattr(forms, "CACHE_ELEMENTS", 10)
    obs = tf.Observer(net, [0, 5], T=5.0)
    G0 = obs.gramian().clone()
    for _ in range(3):
        res = tf.reconstruct(obs, y, lam=1e-2, method="direct")
        assert torch.allclose(res.x0, want, rtol=1e-12, atol=1e-14) and res.converged
    assert torch.equal(obs.gramian(), G0)


def test_the_streamed_rows_route_under_inference_mode_and_its_memo_is_a_copy(monkeypatch):
    from torchfield.normal import forms

    monkeypatch.setattr(forms, "CACHE_ELEMENTS", 1)
    net = tf.grid(6, 5)
    obs = tf.Observer(net, net.first(12), T=2.0)
    y = obs.observe(tf.gaussian_field(net.positions))
    with torch.inference_mode():
        res = tf.reconstruct(obs, y, 1e-3)
    assert res.route == "direct/rows" and bool(res.converged)
    ne = obs.normal_equations(1e-3, "rows")
    v = torch.randn(1, 1, net.n, dtype=F64)
    x = ne.solve(v)
    ref = ne.gram(x.clone())  # not the memo: built afresh
    ne.gram(x).zero_()  # writing into what gram returned does not reach the memo
    assert torch.allclose(ne.gram(x), ref, atol=1e-14)
