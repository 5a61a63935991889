"""Lost samples (SPEC §9): masks and NaN samples against dense float64 references."""

import math

import numpy as np
import pytest
import torch
from dense_reference import gramian, minimiser, model
from hypothesis import given, settings
from hypothesis import strategies as st

import torchfield as tf
from torchfield.sampling import Sampling, as_mask, trapezoid_weights

F64 = torch.float64


def _lost(shape, frac, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=g) < frac


def _setup(net, acc, T=3.0, rate=10.0, propagator="auto"):
    obs = tf.Observer(net, acc, T=T, rate=rate, propagator=propagator)
    L = net.dense_laplacian(F64).numpy()
    return obs, L


# ------------------------------------------------------------------------- validation
def test_trapezoid_weights_sum_to_the_horizon():
    w = trapezoid_weights(30, 0.1)
    assert float(w.sum()) == pytest.approx(3.0, rel=1e-14)
    assert float(w[0]) == float(w[-1]) == pytest.approx(0.05)


@pytest.mark.parametrize("bad, err, match", [
    (np.ones((31, 2)), TypeError, "dtype bool"),
    (torch.ones(30, 2, dtype=torch.bool), ValueError, r"\(M\+1, k\) = \(31, 2\)"),
    (torch.ones(31, 3, dtype=torch.bool), ValueError, "got"),
    (torch.zeros(31, 2, dtype=torch.bool), ValueError, "every sample is lost"),
    ([[True, False]], TypeError, "bool tensor or array"),
])
def test_bad_masks_are_refused_by_name(bad, err, match):
    with pytest.raises(err, match=match):
        tf.Observer(tf.chain(4), [0, 3], T=3.0, rate=10.0, mask=bad)


def test_all_samples_lost_as_nan_is_refused():
    obs = tf.Observer(tf.chain(4), [0], T=3.0, rate=10.0)
    with pytest.raises(ValueError, match="every sample is lost"):
        tf.reconstruct(obs, torch.full((31, 1), float("nan"), dtype=F64))


def test_sampling_counts_received_samples_and_weights():
    mask = torch.ones(31, 2, dtype=torch.bool)
    mask[5:9, 0] = False
    s = Sampling(30, 0.1, 2, F64, "cpu", mask)
    assert s.received() == 62 - 4
    assert s.weight_total() == pytest.approx(2 * 3.0 - 4 * 0.1)
    assert s.received_fraction() == pytest.approx(58 / 62)
    assert as_mask(mask, 30, 2).shape == (1, 1, 31, 2)


# ------------------------------------------------------------- masked Gramian and solves
@pytest.mark.parametrize("propagator", ["eigh", "expm", "rk4", "spectral"])
def test_masked_gramian_matches_the_dense_reference(propagator):
    net = tf.grid(3)
    acc = [0, 4, 8]
    mask = ~_lost((31, 3), 0.4, 1)
    obs = tf.Observer(net, acc, T=3.0, rate=10.0, propagator=propagator, mask=mask)
    R, W = model([net.dense_laplacian(F64).numpy()], [0.0], acc, 30, 0.1, mask.numpy())
    tol = 1e-9 if propagator == "rk4" else 1e-13
    np.testing.assert_allclose(obs.gramian().numpy(), gramian(R, W), atol=tol)


@pytest.mark.parametrize("method", ["auto", "cg", "direct"])
def test_nan_samples_are_lost_samples(method):
    net = tf.random_geometric(12, 0.5, seed=2)
    acc = [0, 5]
    obs, L = _setup(net, acc)
    x = tf.gaussian_field(net.positions).double()
    y = obs.observe(x, noise=0.01, generator=torch.Generator().manual_seed(0))
    lost = _lost(y.shape, 0.3, 3)
    y_nan = y.clone()
    y_nan[lost] = float("nan")
    lam = 1e-3
    R, W = model([L], [0.0], acc, obs.M, 0.1, (~lost).numpy())
    ref = minimiser(R, W, y_nan.numpy(), lam)
    res = tf.reconstruct(obs, y_nan, lam=lam, method=method)
    dist = np.linalg.norm(res.x0.numpy() - ref) / np.linalg.norm(ref)
    assert dist < 1e-9
    assert bool(res.converged) and dist <= float(res.error_bound)
    # the same with an explicit mask (lost values arbitrary)
    y_junk = torch.where(lost, torch.full_like(y, 7.0), y)
    res2 = tf.reconstruct(obs.masked(~lost), y_junk, lam=lam, method=method)
    np.testing.assert_allclose(res2.x0.numpy(), ref, rtol=1e-9, atol=1e-12)


def test_unmasked_reconstruction_differs_from_the_masked_one():
    """The mask is not ignored: zeros where samples were lost are not the same as no samples."""
    net = tf.chain(6)
    obs, _ = _setup(net, [0])
    y = obs.observe(torch.linspace(-1, 1, 6, dtype=F64))
    lost = _lost(y.shape, 0.5, 4)
    y0 = torch.where(lost, torch.zeros_like(y), y)
    a = tf.reconstruct(obs, y0, lam=1e-6).x0
    b = tf.reconstruct(obs.masked(~lost), y0, lam=1e-6).x0
    assert float((a - b).norm()) > 1e-2


def test_masked_gradient_is_autograd_of_the_masked_objective():
    net = tf.random_geometric(10, 0.5, seed=1)
    acc = [1, 7]
    obs, L = _setup(net, acc, propagator="expm")
    lost = _lost((obs.M + 1, 2), 0.35, 5)
    y = obs.observe(tf.gaussian_field(net.positions).double())
    y[lost] = float("nan")
    x0 = torch.randn(10, dtype=F64, generator=torch.Generator().manual_seed(1))
    g_hand = obs.gradient(x0, y, lam=0.2)
    # J by numpy's reads, differentiated by autograd
    R, W = model([L], [0.0], acc, obs.M, 0.1, (~lost).numpy())
    Rt, Wt = torch.tensor(R), torch.tensor(W)
    yt = torch.nan_to_num(y)
    x = x0.clone().requires_grad_(True)
    r = torch.einsum("mak,k->ma", Rt, x) - yt
    J = 0.5 * (Wt * r * r).sum() + 0.1 * (x * x).sum()
    J.backward()
    np.testing.assert_allclose(g_hand.numpy(), x.grad.numpy(), atol=1e-12)
    J_lib = obs.objective(x0, y, lam=0.2)
    assert float(J_lib) == pytest.approx(float(J), rel=1e-12)


def test_per_field_masks_give_each_field_its_own_minimiser():
    net = tf.chain(8)
    acc = [0, 7]
    obs, L = _setup(net, acc)
    X = torch.stack([torch.linspace(0, 1, 8), torch.cos(torch.arange(8.0))]).double()
    y = obs.observe(X)
    lost = _lost(y.shape, 0.4, 6)
    y[lost] = float("nan")
    res = tf.reconstruct(obs, y, lam=1e-4)
    assert res.info["route"].startswith("cg/sweep")
    for b in range(2):
        R, W = model([L], [0.0], acc, obs.M, 0.1, (~lost[b]).numpy())
        ref = minimiser(R, W, y[b].numpy(), 1e-4)
        np.testing.assert_allclose(res.x0[b].numpy(), ref, rtol=1e-8, atol=1e-10)
    with pytest.raises(ValueError, match="per-field"):
        tf.reconstruct(obs, y, lam=1e-4, method="direct")
    # a lam rule: each field alone, on its own mask (tests/test_noise.py checks the rules)
    lams = tf.choose_lam(obs, y).lam
    assert lams.tolist() == [float(tf.choose_lam(obs.masked(~lost[b]), y[b]).lam) for b in range(2)]


def test_a_sensor_that_received_nothing_counts_as_unread():
    two = tf.from_edges([(0, 1), (1, 2), (3, 4)], 5)
    obs = tf.Observer(two, [0, 3], T=3.0, rate=10.0)
    y = obs.observe(torch.arange(5.0, dtype=F64))
    y[:, 1] = float("nan")  # robot 3's every sample lost: its component is unread
    with pytest.raises(ValueError, match="no accessible"):
        tf.reconstruct(obs, y, lam=1e-3)
    res = tf.reconstruct(obs, y, lam=1e-3, unobservable="prior", prior=torch.full((5,), 9.0))
    assert res.unobservable.tolist() == [False, False, False, True, True]
    assert res.x0[3:].tolist() == [9.0, 9.0]


def test_consensus_prior_uses_each_sensors_last_received_sample():
    obs = tf.Observer(tf.chain(5), [0, 4], T=2.0, rate=10.0)
    y = obs.observe(torch.arange(5.0, dtype=F64))
    expect = 0.5 * (float(y[-1, 0]) + float(y[-3, 1]))
    y[-2:, 1] = float("nan")
    res = tf.reconstruct(obs, y, lam=1e6, prior="consensus")  # lam huge: the prior itself
    np.testing.assert_allclose(res.x0.numpy(), expect, rtol=1e-5)


# --------------------------------------------------------------------- lam rules, posterior
def test_lam_rules_count_only_received_samples():
    net = tf.grid(3)
    acc = [0, 8]
    obs, L = _setup(net, acc)
    y = obs.observe(tf.gaussian_field(net.positions).double(), noise=0.02,
                    generator=torch.Generator().manual_seed(2))
    lost = _lost((obs.M + 1, 2), 0.3, 7)
    y[lost] = float("nan")
    lams = torch.logspace(-6, 0, 13, dtype=F64)
    choice = tf.choose_lam(obs, y, rule="gcv", lams=lams)
    n_d = int((~lost).sum())
    assert choice.info["n_d"] == n_d
    # GCV by the dense reference: V = n_d rho / (n_d - t)^2 with rho the weighted residual
    R, W = model([L], [0.0], acc, obs.M, 0.1, (~lost).numpy())
    G = gramian(R, W)
    yv = np.nan_to_num(y.numpy())
    V = []
    for lam in lams.numpy():
        x = minimiser(R, W, yv, lam)
        r = np.einsum("mak,k->ma", R, x) - yv
        rho = float((W * r * r).sum())
        t = float(np.trace(np.linalg.solve(G + lam * np.eye(9), G)))
        V.append(n_d * rho / (n_d - t) ** 2)
    assert float(choice.lam) == pytest.approx(float(lams[int(np.argmin(V))]))


@pytest.mark.parametrize("noise", ["weighted", "iid"])
def test_masked_posterior_std_matches_the_dense_reference(noise):
    net = tf.chain(6)
    acc = [0]
    obs, L = _setup(net, acc)
    y = obs.observe(torch.linspace(0, 1, 6, dtype=F64))
    mask = ~_lost((obs.M + 1, 1), 0.3, 8)
    mask[0, 0], mask[-1, 0] = False, True  # one end lost, one received: the end rows differ
    lam, sigma, h = 1e-2, 0.05, 0.1
    post = tf.posterior(obs.masked(mask), y, lam=lam, sigma=sigma, noise=noise)
    R, W = model([L], [0.0], acc, obs.M, h, mask.numpy())
    Ainv = np.linalg.inv(gramian(R, W) + lam * np.eye(6))
    if noise == "weighted":  # Sigma = sigma^2 h A^-1
        cov = sigma ** 2 * h * Ainv
    else:  # the estimator's error covariance under iid noise: sum W^2 Phi^T Phi + lam h I
        cov = sigma ** 2 * Ainv @ (gramian(R, W * W) + lam * h * np.eye(6)) @ Ainv
    np.testing.assert_allclose(post.std.numpy(), np.sqrt(np.diag(cov)), rtol=1e-8)


# ------------------------------------------------------------------------ property test
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), frac=st.floats(0.0, 0.8), n=st.integers(3, 9),
       k=st.integers(1, 3), method=st.sampled_from(["direct", "cg"]))
def test_random_masks_agree_with_the_dense_reference(seed, frac, n, k, method):
    net = tf.random_geometric(n, 0.6, seed=seed)
    acc = list(range(min(k, n)))
    obs, L = _setup(net, acc, T=2.0)
    lost = _lost((obs.M + 1, len(acc)), frac, seed)
    lost[0] = False  # at least one sample per sensor
    x = torch.randn(n, dtype=F64, generator=torch.Generator().manual_seed(seed))
    y = obs.observe(x)
    y[lost] = float("nan")
    lam = 1e-2
    R, W = model([L], [0.0], acc, obs.M, 0.1, (~lost).numpy())
    ref = minimiser(R, W, y.numpy(), lam)
    res = tf.reconstruct(obs, y, lam=lam, method=method)
    dist = np.linalg.norm(res.x0.numpy() - ref) / max(np.linalg.norm(ref), 1e-300)
    assert dist <= max(float(res.error_bound), 1e-12) or not bool(res.converged)
    assert dist < 1e-8
    assert math.isfinite(float(res.error_bound))


def test_float32_and_topology_batches_with_lost_samples():
    nets = [tf.grid(3), tf.random_geometric(9, 0.6, seed=3)]
    acc = [0, 4]
    lost = _lost((31, 2), 0.3, 9)
    x = torch.linspace(-1, 1, 9, dtype=F64)
    batch = tf.Observer(nets, acc, T=3.0, rate=10.0, mask=~lost)
    y = batch.observe(x)  # (G, M+1, k)
    res = tf.reconstruct(batch, y, lam=1e-3)
    res32 = tf.reconstruct(batch.astype(torch.float32), y.float(), lam=1e-3)
    for g, net in enumerate(nets):
        R, W = model([net.dense_laplacian(F64).numpy()], [0.0], acc, 30, 0.1, (~lost).numpy())
        ref = minimiser(R, W, y[g].numpy(), 1e-3)
        np.testing.assert_allclose(res.x0[g].numpy(), ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(res32.x0[g].numpy(), ref, rtol=1e-5, atol=1e-6)
        assert bool(res32.converged[g])


def test_cg_with_lost_samples_is_preconditioned_by_the_full_gramian():
    from torchfield.solvers import _pcg

    net = tf.grid(6)
    obs = tf.Observer(net, net.first(6), T=5.0, rate=10.0)
    X = torch.stack([tf.gaussian_field(net.positions).double(), torch.linspace(0, 1, 36, dtype=F64)])
    y = obs.observe(X)
    lost = _lost(y.shape, 0.1, 10)  # per-field masks: the matrix-free route
    y[lost] = float("nan")
    lam = 1e-6
    res = tf.reconstruct(obs, y, lam=lam, method="cg")
    masked = obs.masked(~lost)
    ne = masked.normal_equations(lam, "sweep")
    y3 = torch.nan_to_num(y)[None]
    b = ne.rhs(y3, torch.zeros(1, 2, 36, dtype=F64))
    _, plain, *_ = _pcg(ne.matvec, b, torch.zeros_like(b), tol=1e-10, max_iter=2000)
    assert bool(res.converged.all())
    assert int(res.iterations.max()) * 3 < int(plain.max())  # measured: ~25 vs ~300
    for f in range(2):
        R, W = model([net.dense_laplacian(F64).numpy()], [0.0], list(net.first(6)), obs.M, 0.1,
                     (~lost[f]).numpy())
        ref = minimiser(R, W, y[f].numpy(), lam)
        assert np.linalg.norm(res.x0[f].numpy() - ref) / np.linalg.norm(ref) <= float(res.error_bound[f])


@pytest.mark.parametrize("burst", [1.0, 6.0])
def test_lossy_channel_has_the_stated_loss_and_burst_length(burst):
    from torchfield.sampling import lossy_channel

    mask = lossy_channel(19_999, 20, loss=0.3, burst=burst, seed=2)
    lost = ~mask.numpy()
    assert lost.mean() == pytest.approx(0.3, abs=0.01)
    # mean run length of lost samples, counted per sensor
    runs = []
    for col in lost.T:
        edges = np.diff(np.concatenate([[0], col.astype(int), [0]]))
        runs.extend(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1))
    expect = burst if burst > 1 else 1 / (1 - 0.3)  # i.i.d.: geometric runs
    assert np.mean(runs) == pytest.approx(expect, rel=0.05)
    assert torch.equal(mask, lossy_channel(19_999, 20, loss=0.3, burst=burst, seed=2))
    with pytest.raises(ValueError, match="in \\[0, 1\\)"):
        lossy_channel(10, 2, loss=1.0)
    with pytest.raises(ValueError, match=">= 1 sample"):
        lossy_channel(10, 2, loss=0.1, burst=0.5)


@pytest.mark.parametrize("frac", [0.2, 0.8])  # fewer lost (subtracted) / fewer received (summed)
@pytest.mark.parametrize("propagator", ["eigh", "spectral"])
def test_masked_modal_form_matches_the_dense_reference(frac, propagator):
    net = tf.grid(4)
    acc = [0, 5, 10, 15]
    mask = ~_lost((31, 4), frac, 11)
    obs = tf.Observer(net, acc, T=3.0, rate=10.0, propagator=propagator, mask=mask)
    ne = tf.normal_equations(obs, 0.0, "modal")
    assert ne.form == "modal" and tf.normal_equations(obs, 0.0, "auto").form == "modal"
    eye = torch.eye(16, dtype=F64)[None]
    G = ne.matvec(eye)[0].numpy()  # columns G e_j through the form's own products
    R, W = model([net.dense_laplacian(F64).numpy()], [0.0], acc, 30, 0.1, mask.numpy())
    np.testing.assert_allclose(G, gramian(R, W), atol=1e-13)


def test_per_field_mask_errors_and_lbfgs():
    from torchfield.sampling import lossy_channel

    with pytest.raises(ValueError, match="at least loss / \\(1 - loss\\)"):
        lossy_channel(100, 4, loss=0.8, burst=2.0)
    obs = tf.Observer(tf.chain(6), [0, 3], T=2.0, rate=10.0, mask=~_lost((3, 21, 2), 0.3, 12))
    with pytest.raises(ValueError, match="each of 3 fields; y holds 2"):
        tf.reconstruct(obs, torch.randn(2, 21, 2, dtype=F64))
    y = torch.randn(3, 21, 2, dtype=F64, generator=torch.Generator().manual_seed(0))
    a = tf.reconstruct(obs, y, lam=1e-2, method="lbfgs")
    b = tf.reconstruct(obs, y, lam=1e-2, method="cg")
    np.testing.assert_allclose(a.x0.numpy(), b.x0.numpy(), atol=1e-7)
    # a robot unread in one field only: refused, not returned at the prior for every field
    two = tf.from_edges([(0, 1), (1, 2), (3, 4)], 5)
    mask = torch.ones(2, 21, 2, dtype=torch.bool)
    mask[0, :, 1] = False  # field 0 lost every sample of robot 3
    per = tf.Observer(two, [0, 3], T=2.0, rate=10.0, mask=mask)
    for unobservable in ("error", "prior"):
        with pytest.raises(ValueError, match="no accessible"):
            tf.reconstruct(per, torch.zeros(2, 21, 2, dtype=F64), lam=1e-3, unobservable=unobservable)


def test_the_masked_modal_form_counts_its_decay_table_before_building(monkeypatch):
    """A long series with a mask: the (M+1, N) decay table dwarfs the N x N form and is refused
    up front, while the same limit admits the form with every sample."""
    from torchfield.memory import ENV_VAR, MemoryLimitError
    from torchfield.normal import normal_equations

    net = tf.chain(64)
    M = 200_000
    obs = tf.Observer(net, [0], T=M / 10.0, rate=10.0)
    form_bytes = 3 * 64 * 64 * 8
    table_bytes = (M + 1) * 64 * 8
    monkeypatch.setenv(ENV_VAR, str(form_bytes + table_bytes // 2 + 2 * (1 << 22) * 8))
    normal_equations(obs, form="modal")  # every sample: the closed form, no table
    mask = torch.ones(M + 1, 1, dtype=torch.bool)
    mask[::3] = False
    with pytest.raises(MemoryLimitError, match="modal form"):
        normal_equations(obs.masked(mask), form="modal")


def test_the_union_of_sorted_runs_is_numpys_unique():
    from torchfield.sampling import _union

    rng = np.random.default_rng(3)
    runs = [np.unique(np.round(rng.uniform(0, 5, n), 2)) for n in (40, 0, 17, 60, 1)]
    cat = np.concatenate(runs)  # repeated times across robots, an empty and a lone run
    t, m = _union(cat)
    t_ref, m_ref = np.unique(cat, return_inverse=True)
    assert np.array_equal(t, t_ref) and np.array_equal(m, m_ref)
