"""Per-robot, irregular sample times (SPEC §13) against dense float64 references: scipy's expm at
every sample time, each robot's trapezoid weights on its own times, numpy solves; the adjoint
against autograd; the uniform grid as the exact special case."""

import numpy as np
import pytest
import scipy.linalg as sl
import torch
from dense_reference import flows_at

import torchfield as tf
from torchfield.sampling import Sampling, robot_weights, union_grid

F64 = torch.float64


def _jittered(k, T=3.0, rate=10.0, jitter=0.3, drop=0.07, seed=0):
    """Each robot: the grid m / rate with offsets up to jitter/rate and ~drop of its samples left out."""
    rng = np.random.default_rng(seed)
    base = np.arange(round(T * rate) + 1) / rate
    out = []
    for _ in range(k):
        t = np.clip(base + rng.uniform(-jitter, jitter, base.size) / rate, 0.0, None)
        out.append(np.unique(t[rng.random(t.size) > drop]))
    return out


def _dense(net, acc, times):
    """(reads R (M+1, k, N), weights W (M+1, k), union t) of the per-robot model, independently."""
    L = net.dense_laplacian(F64).numpy()
    t = np.unique(np.concatenate([np.asarray(a, float) for a in times]))
    R = np.stack([sl.expm(-L * tm)[acc] for tm in t])
    W = np.zeros((t.size, len(acc)))
    for a, ta in enumerate(times):
        ta = np.asarray(ta, float)
        for i, ti in enumerate(ta):  # SPEC §13: (t_{i+1} - t_{i-1}) / 2, one-sided at the ends
            lo, hi = ta[max(i - 1, 0)], ta[min(i + 1, ta.size - 1)]
            W[np.searchsorted(t, ti), a] = (hi - lo) / 2
    return R, W, t


@pytest.fixture(scope="module")
def case():
    net = tf.grid(4)
    acc = [0, 1, 2, 3, 6]
    times = _jittered(len(acc))
    times[4] = times[4][:7]  # one robot read only early on
    R, W, t = _dense(net, acc, times)
    x = tf.gaussian_field(net.positions).numpy() + 0.1 * np.arange(16) / 16
    return net, acc, times, R, W, t, x


# ---------------------------------------------------------------------------- union grid
def test_union_grid_lays_out_per_robot_series():
    t, y = union_grid([np.array([0.0, 0.2, 0.5]), torch.tensor([0.1, 0.2], dtype=F64), []],
                      [[1.0, 2.0, 3.0], torch.tensor([4.0, 5.0]), []])
    assert t.dtype == y.dtype == F64
    assert t.tolist() == [0.0, 0.1, 0.2, 0.5]
    expect = np.array([[1, np.nan, np.nan], [np.nan, 4, np.nan], [2, 5, np.nan], [3, np.nan, np.nan]])
    np.testing.assert_array_equal(y.numpy(), expect)
    assert union_grid([[0.0, 1.0]])[1] is None


@pytest.mark.parametrize("times, values, match", [
    ([[0.0, 0.2, 0.1]], None, r"times\[0\] \(robot 0\)\[2\] = 0.1 s follows"),
    ([[0.0], [0.3, 0.3]], None, r"robot 1\)\[1\].*strictly increasing"),
    ([[0.0], [-0.1, 0.3]], None, r"robot 1\)\[0\] = -0.1 s.*negative"),
    ([[0.0, np.inf]], None, r"robot 0\)\[1\] = inf.*finite"),
    ([[0.0, 1.0]], [[1.0]], r"values\[0\] \(robot 0\) has shape \(1,\)"),
    ([[0.0, 1.0]], [[1.0, 2.0], [3.0]], "values holds 2 series for 1"),
    ([[0.0, 1.0]], [[1.0, np.nan]], r"values\[0\]\[1\] \(robot 0, t = 1 s\)"),
    ([[], []], None, "no robot has a sample"),
])
def test_union_grid_refuses_bad_times_by_robot_and_index(times, values, match):
    with pytest.raises(ValueError, match=match):
        union_grid(times, values)


def test_robot_weights_are_the_trapezoid_rule_on_each_robots_times():
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 4, 23))
    f = np.cos(t) + t ** 2
    assert robot_weights(t) @ f == pytest.approx(np.trapezoid(f, t), rel=1e-14)
    assert robot_weights(np.array([1.5])).tolist() == [0.0]


def test_sampling_counts_samples_weights_and_nominal_step(case):
    _, acc, times, _, W, _, _ = case
    s = Sampling(0, 0.1, len(acc), F64, "cpu", times=times)
    assert s.irregular and s.received() == sum(a.size for a in times)
    np.testing.assert_allclose(s.sample_weights().numpy(), W, rtol=0, atol=1e-15)
    assert s.weight_total() == pytest.approx(sum(a[-1] - a[0] for a in times), rel=1e-13)
    steps = sum(a.size - 1 for a in times)
    assert s.h == pytest.approx(sum(a[-1] - a[0] for a in times) / steps, rel=1e-14)
    assert 0 < s.received_fraction() <= 1


# ------------------------------------------------------------------- the uniform special case
def test_times_on_the_grid_give_exactly_the_grid_observer():
    net = tf.grid(4)
    acc = net.first(4)
    grid = tf.Observer(net, acc, T=3.0, rate=10.0)
    y = grid.observe(tf.gaussian_field(net.positions), noise=0.01,
                     generator=torch.Generator().manual_seed(0))
    for times in (np.arange(31) / 10.0, [np.arange(31) / 10.0] * 4, torch.arange(31, dtype=F64) / 10):
        grid = tf.Observer(net, acc, T=3.0, rate=10.0)  # fresh: a posterior's spectrum tightens bounds
        obs = tf.Observer(net, acc, times=times)
        assert not obs.sampling.irregular and obs.M == 30 and obs.rate == 10.0
        assert torch.equal(obs.times, grid.times)
        a, b = tf.reconstruct(grid, y, lam=1e-3), tf.reconstruct(obs, y, lam=1e-3)
        assert torch.equal(a.x0, b.x0) and torch.equal(a.error_bound, b.error_bound)
        pa, pb = tf.posterior(grid, y, lam=1e-3, sigma=0.01), tf.posterior(obs, y, lam=1e-3, sigma=0.01)
        assert torch.equal(pa.std, pb.std)


# --------------------------------------------------------------------- against the dense model
@pytest.mark.parametrize("propagator, rows", [("eigh", True), ("spectral", True), ("eigh", False),
                                             ("spectral", False), ("expm", False)])
def test_reads_gramian_and_rhs_match_scipy_expm_per_sample_time(case, propagator, rows, monkeypatch):
    net, acc, times, R, W, t, x = case
    if not rows:  # the union grid's time sums (where the samples' modal rows would not fit)
        monkeypatch.setattr(tf.Observer, "SAMPLE_ROWS_ELEMENTS", 0)
    obs = tf.Observer(net, acc, times=times, propagator=propagator)
    assert (obs._sample_rows() is not None) == rows
    np.testing.assert_array_equal(obs.times.numpy(), t)
    y = obs.observe(torch.from_numpy(x))
    held = obs.mask[0, 0].numpy()
    assert held.sum() == sum(a.size for a in times) and np.isnan(y.numpy()[~held]).all()
    np.testing.assert_allclose(y.numpy()[held], (R @ x)[held], rtol=0, atol=1e-13)
    y = torch.nan_to_num(y)
    Gref = np.einsum("mak,ma,mal->kl", R, W, R)
    forms = ["auto", "dense", "sweep"] + (["modal"] if propagator != "expm" else [])
    eye = torch.eye(16, dtype=F64)[None]
    for form in forms:
        G = obs.normal_equations(0.0, form).gram(eye)[0].numpy()
        np.testing.assert_allclose(G, Gref, rtol=0, atol=1e-13 * np.abs(Gref).max(), err_msg=form)
    yv = np.random.default_rng(1).standard_normal(y.shape)
    b = obs.data_rhs(torch.from_numpy(yv)[None, None])[0, 0].numpy()
    np.testing.assert_allclose(b, np.einsum("mak,ma,ma->k", R, W, yv), rtol=0, atol=1e-13)


@pytest.mark.parametrize("net", [tf.ring(9), tf.random_geometric(12, 0.5, seed=3), tf.torus(4, 3)],
                         ids=["ring", "geometric", "torus"])
def test_sample_rows_of_other_graphs_match_the_dense_model(net):
    acc = [0, 2, 5]
    times = _jittered(3, T=2.0, seed=7)
    R, W, t = _dense(net, acc, times)
    obs = tf.Observer(net, acc, times=times)
    rows = obs._sample_rows()[0]
    assert type(rows).__name__ == ("LatticeRows" if net.kind == "torus" else "DenseRows")
    x = np.random.default_rng(0).standard_normal(net.n)
    held = obs.mask[0, 0].numpy()
    np.testing.assert_allclose(obs.observe(torch.from_numpy(x)).numpy()[held], (R @ x)[held],
                               rtol=0, atol=1e-13)
    np.testing.assert_allclose(obs.gramian().numpy(), np.einsum("mak,ma,mal->kl", R, W, R),
                               rtol=0, atol=1e-13)


def test_a_shared_irregular_time_vector_weighs_every_robot_alike():
    net, acc = tf.chain(6), [0, 5]
    t = np.array([0.0, 0.05, 0.3, 0.35, 1.2, 2.0])
    obs = tf.Observer(net, acc, times=t)
    assert obs.sampling.irregular and obs.M == 5
    R, W, _ = _dense(net, acc, [t, t])
    np.testing.assert_allclose(obs.gramian().numpy(), np.einsum("mak,ma,mal->kl", R, W, R),
                               rtol=0, atol=1e-14)


def test_a_robot_without_samples_is_as_if_not_read(case):
    net, acc, times, *_ = case
    with_empty = tf.Observer(net, acc, times=[times[0], [], *times[2:]])
    without = tf.Observer(net, [acc[0], *acc[2:]], times=[times[0], *times[2:]])
    np.testing.assert_allclose(with_empty.gramian().numpy(), without.gramian().numpy(),
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize("propagator, rows", [("eigh", True), ("spectral", False), ("expm", False)])
def test_objective_matches_dense_and_adjoint_matches_autograd(case, propagator, rows, monkeypatch):
    net, acc, times, R, W, t, x = case
    if not rows:
        monkeypatch.setattr(tf.Observer, "SAMPLE_ROWS_ELEMENTS", 0)
    obs = tf.Observer(net, acc, times=times, propagator=propagator)
    rng = np.random.default_rng(2)
    y = np.where(obs.mask[0, 0].numpy(), R @ x + 0.01 * rng.standard_normal((t.size, len(acc))), np.nan)
    x1 = torch.from_numpy(x + 0.05 * rng.standard_normal(16)).requires_grad_(True)
    lam, p = 1e-2, torch.from_numpy(rng.standard_normal(16))
    J = obs.objective(x1, torch.from_numpy(y), lam=lam, prior=p)  # the hand-written adjoint
    (g_adj,) = torch.autograd.grad(J, x1)
    J2 = obs.objective(x1, torch.from_numpy(y), lam=lam, prior=p, adjoint=False)
    (g_auto,) = torch.autograd.grad(J2, x1)
    r = R @ x1.detach().numpy() - np.nan_to_num(y)
    d = x1.detach().numpy() - p.numpy()
    assert float(J.detach()) == pytest.approx(0.5 * (W * r * r).sum() + 0.5 * lam * d @ d, rel=1e-12)
    np.testing.assert_allclose(g_adj.numpy(), g_auto.numpy(), rtol=0, atol=1e-13)
    g_dense = np.einsum("mak,ma,ma->k", R, W, r) + lam * d
    np.testing.assert_allclose(obs.gradient(x1.detach(), torch.from_numpy(y), lam=lam, prior=p).numpy(),
                               g_dense, rtol=0, atol=1e-13)


@pytest.mark.parametrize("method", ["direct", "cg"])
def test_reconstruct_is_the_dense_minimiser_with_a_valid_certificate(case, method):
    net, acc, times, R, W, t, x = case
    obs = tf.Observer(net, acc, times=times)
    y = np.where(obs.mask[0, 0].numpy(), R @ x, np.nan)
    lam = 1e-3
    G = np.einsum("mak,ma,mal->kl", R, W, R)
    xs = np.linalg.solve(G + lam * np.eye(16), np.einsum("mak,ma,ma->k", R, W, np.nan_to_num(y)))
    res = tf.reconstruct(obs, torch.from_numpy(y), lam=lam, method=method)
    err = np.linalg.norm(res.x0.numpy() - xs) / np.linalg.norm(xs)
    assert bool(res.converged) and err <= float(res.error_bound) and float(res.error_bound) < 1e-6


def test_lam_rules_count_the_samples_held_and_match_the_dense_gcv(case):
    net, acc, times, R, W, t, x = case
    obs = tf.Observer(net, acc, times=times)
    rng = np.random.default_rng(4)
    y = np.where(obs.mask[0, 0].numpy(), R @ x + 0.01 * rng.standard_normal((t.size, len(acc))), np.nan)
    lams = torch.logspace(-6, -1, 6, dtype=F64)
    c = tf.choose_lam(obs, torch.from_numpy(y), rule="gcv", lams=lams)
    n_d = sum(a.size for a in times)
    assert c.info["n_d"] == n_d
    G = np.einsum("mak,ma,mal->kl", R, W, R)
    b = np.einsum("mak,ma,ma->k", R, W, np.nan_to_num(y))
    for lam, v in zip(lams.tolist(), c.curve.tolist()):
        xl = np.linalg.solve(G + lam * np.eye(16), b)
        r = R @ xl - np.nan_to_num(y)
        rho = (W * r * r).sum()
        dof = np.trace(G @ np.linalg.inv(G + lam * np.eye(16)))
        assert v == pytest.approx(n_d * rho / (n_d - dof) ** 2, rel=1e-8)


def test_posterior_matches_dense_and_sigma_by_evidence(case):
    net, acc, times, R, W, t, x = case
    obs = tf.Observer(net, acc, times=times)
    rng = np.random.default_rng(5)
    y = np.where(obs.mask[0, 0].numpy(), R @ x + 0.02 * rng.standard_normal((t.size, len(acc))), np.nan)
    lam = 1e-3
    G = np.einsum("mak,ma,mal->kl", R, W, R)
    A = G + lam * np.eye(16)
    xs = np.linalg.solve(A, np.einsum("mak,ma,ma->k", R, W, np.nan_to_num(y)))
    h = sum(a[-1] - a[0] for a in times) / sum(a.size - 1 for a in times)  # mean interval
    post = tf.posterior(obs, torch.from_numpy(y), lam=lam, sigma=0.02)
    np.testing.assert_allclose(post.mean.numpy(), xs, rtol=0, atol=1e-10)
    np.testing.assert_allclose(post.std.numpy(), np.sqrt(0.02 ** 2 * h * np.diag(np.linalg.inv(A))),
                               rtol=1e-10)
    assert post.info["sigma_rule"] == "given"
    # sigma = None: s^2 = sigma^2 h = (rho + lam eta^2) / n_d = 2 J(x*) / n_d (SPEC §7)
    r = R @ xs - np.nan_to_num(y)
    s2 = ((W * r * r).sum() + lam * xs @ xs) / sum(a.size for a in times)
    for sigma in (None, "evidence"):
        post = tf.posterior(obs, torch.from_numpy(y), lam=lam, sigma=sigma)
        assert post.info["sigma_rule"] == "evidence"
        assert float(post.sigma) == pytest.approx(np.sqrt(s2 / h), rel=1e-9)
        np.testing.assert_allclose(post.std.numpy(), np.sqrt(s2 * np.diag(np.linalg.inv(A))), rtol=1e-9)
    ev = tf.posterior(obs, torch.from_numpy(y), lam="evidence", sigma=None)
    choice = tf.choose_lam(obs, torch.from_numpy(y), rule="evidence")
    assert float(ev.sigma) == pytest.approx(float(choice.sigma), rel=1e-9)
    assert float(ev.sigma) == pytest.approx(0.02, rel=0.3)  # near the noise drawn


def test_posterior_sigma_by_evidence_on_a_grid_is_twice_j_over_n_d():
    net = tf.chain(8)
    obs = tf.Observer(net, [0, 7], T=3.0, rate=10.0)
    y = obs.observe(tf.gaussian_field(net.positions), noise=0.05,
                    generator=torch.Generator().manual_seed(3))
    post = tf.posterior(obs, y, lam=1e-2)
    J = obs.objective(post.mean, y, lam=1e-2)
    assert float(post.sigma) == pytest.approx(float((2 * J / (31 * 2) * 10.0).sqrt()), rel=1e-9)


# --------------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("kwargs, match", [
    ({"propagator": "rk4"}, "'rk4' propagator steps a fixed interval"),
    ({"propagator": "chebyshev"}, "'chebyshev' propagator steps a fixed interval"),
    ({"rate": 7.0}, "rate = 7 Hz conflicts"),
    ({"T": 1.0}, "T = 1 s conflicts"),
    ({"mask": torch.ones(3, 2, dtype=torch.bool)}, "times and mask"),
])
def test_observer_refuses_what_per_robot_times_cannot_serve(kwargs, match):
    times = [np.array([0.0, 0.1, 0.25]), np.array([0.05, 0.3])]
    with pytest.raises(ValueError, match=match):
        tf.Observer(tf.chain(5), [0, 4], times=times, **kwargs)


def test_observer_refuses_times_of_another_count():
    with pytest.raises(ValueError, match="2 series of sample times for k = 3"):
        tf.Observer(tf.chain(5), [0, 2, 4], times=[[0.0, 1.0], [0.0, 1.0]])


@pytest.mark.parametrize("propagator", ["eigh", "expm"])
def test_a_schedule_at_per_robot_times_matches_the_dense_model(propagator):
    """Switching links read at each robot's own times (SPEC §9, §13): reads against scipy's
    expm per interval at every sample time, the adjoint against autograd, reconstruct against
    the dense minimiser with each robot's trapezoid weights."""
    a, b = tf.chain(6), tf.ring(6)
    switch = [0.0, 0.73, 1.6]
    sched = tf.switching([a, b, a], switch)
    acc = [0, 3]
    times = _jittered(len(acc), T=2.5, seed=3)
    times[1] = np.unique(np.append(times[1], 0.73))  # a sample exactly at a switch
    obs = tf.Observer(sched, acc, times=times, propagator=propagator)
    t = obs.times.numpy()
    Ls = [n.dense_laplacian(F64).numpy() for n in (a, b, a)]
    R = flows_at(Ls, switch, t)[:, acc, :]
    W = np.zeros((t.size, len(acc)))
    for j, ta in enumerate(times):
        for i, ti in enumerate(ta):
            lo, hi = ta[max(i - 1, 0)], ta[min(i + 1, ta.size - 1)]
            W[np.searchsorted(t, ti), j] = (hi - lo) / 2
    x = tf.gaussian_field(a.positions).double()
    y = obs.observe(x)
    held = obs.mask[0, 0].numpy()
    np.testing.assert_allclose(y.numpy()[held], (R @ x.numpy())[held], rtol=0, atol=1e-13)
    # the adjoint: the gradient of J against autograd through the forward reads
    x1 = (0.5 * x + 0.1).requires_grad_(True)
    y0 = torch.nan_to_num(y)
    Wt = torch.from_numpy(W)
    J = 0.5 * (Wt * (obs.forward(x1[None, None])[0, 0] - y0) ** 2).sum()
    (auto,) = torch.autograd.grad(J, x1)
    torch.testing.assert_close(obs.gradient(x1.detach(), y), auto, atol=1e-12, rtol=1e-10)
    lam = 1e-3
    G = np.einsum("mak,ma,mal->kl", R, W, R)
    xs = np.linalg.solve(G + lam * np.eye(6), np.einsum("mak,ma,ma->k", R, W, y0.numpy()))
    rec = tf.reconstruct(obs, y, lam=lam)
    assert bool(rec.converged)
    np.testing.assert_allclose(rec.x0.numpy(), xs, rtol=0, atol=1e-10)


def test_nan_where_a_robot_has_a_sample_is_refused_and_masks_and_iid_with_prior_cov(case):
    net, acc, times, R, W, t, x = case
    obs = tf.Observer(net, acc, times=times)
    y = np.where(obs.mask[0, 0].numpy(), R @ x, np.nan)
    m = int(np.flatnonzero(obs.mask[0, 0, :, 2].numpy())[3])
    y[m, 2] = np.nan
    with pytest.raises(ValueError, match=f"row {m}\\) for robot 2"):
        tf.reconstruct(obs, torch.from_numpy(y), lam=1e-3)
    with pytest.raises(ValueError, match="a mask cannot drop more"):
        obs.masked(torch.ones(obs.M + 1, len(acc), dtype=torch.bool))
    y = torch.from_numpy(np.nan_to_num(R @ x))
    with pytest.raises(ValueError, match="noise='iid' with per-robot sample times takes lam"):
        tf.posterior(obs, y, sigma=0.1, noise="iid", prior_cov=torch.eye(16, dtype=F64))


@pytest.mark.parametrize("propagator, rows", [("auto", True), ("eigh", True), ("eigh", False),
                                             ("expm", False)])
def test_iid_posterior_with_per_robot_times_matches_the_dense_covariance(case, propagator, rows,
                                                                          monkeypatch):
    """noise='iid': Cov = sigma^2 A^-1 [sum_s w_s^2 r_s r_s^T + lam h I] A^-1 (SPEC §7, §13),
    from scipy's expm per sample time and each robot's own trapezoid weights."""
    net, acc, times, R, W, t, x = case
    if not rows:
        monkeypatch.setattr(tf.Observer, "SAMPLE_ROWS_ELEMENTS", 0)
    obs = tf.Observer(net, acc, times=times, propagator=propagator)
    assert (obs._sample_rows() is not None) == rows
    rng = np.random.default_rng(7)
    y = np.where(obs.mask[0, 0].numpy(), R @ x + 0.02 * rng.standard_normal((t.size, len(acc))), np.nan)
    lam, sigma = 1e-3, 0.02
    G = np.einsum("mak,ma,mal->kl", R, W, R)
    G2 = np.einsum("mak,ma,mal->kl", R, W * W, R)
    Ai = np.linalg.inv(G + lam * np.eye(16))
    h = sum(a[-1] - a[0] for a in times) / sum(a.size - 1 for a in times)  # mean interval
    cov = sigma ** 2 * Ai @ (G2 + lam * h * np.eye(16)) @ Ai
    post = tf.posterior(obs, torch.from_numpy(y), lam=lam, sigma=sigma, noise="iid")
    weighted = tf.posterior(obs, torch.from_numpy(y), lam=lam, sigma=sigma)
    torch.testing.assert_close(post.mean, weighted.mean, rtol=0, atol=0)
    np.testing.assert_allclose(post.std.numpy(), np.sqrt(np.diag(cov)), rtol=1e-9)
    np.testing.assert_allclose(post.covariance().numpy(), cov, rtol=0, atol=1e-9 * np.abs(cov).max())
    # the weighted model's variances sigma^2 h / w_s are not the i.i.d. ones
    assert float((post.std - weighted.std).abs().max()) > 1e-3 * float(weighted.std.max())
    # exact draws: their sample covariance approaches Cov
    d = post.sample(20000, generator=torch.Generator().manual_seed(0)).numpy() - post.mean.numpy()
    emp = d.T @ d / len(d)
    assert np.abs(emp - cov).max() < 0.05 * np.abs(cov).max()


def test_values_where_a_robot_has_no_sample_are_ignored(case):
    net, acc, times, R, W, t, x = case
    obs = tf.Observer(net, acc, times=times)
    full = torch.from_numpy(R @ x)
    y = torch.where(obs.mask[0, 0], full, torch.nan)
    a, b = tf.reconstruct(obs, y, lam=1e-3), tf.reconstruct(obs, full + 7 * (~obs.mask[0, 0]), lam=1e-3)
    torch.testing.assert_close(a.x0, b.x0, rtol=0, atol=1e-14)


def test_posterior_sigma_by_evidence_refuses_what_needs_sigma():
    net = tf.chain(6)
    obs = tf.Observer(net, [0], T=2.0, rate=10.0)
    y = obs.observe(tf.gaussian_field(net.positions), noise=0.01,
                    generator=torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="discrepancy rule needs the noise level"):
        tf.posterior(obs, y, lam="discrepancy")
    with pytest.raises(ValueError, match="prior_cov needs the noise level"):
        tf.posterior(obs, y, prior_cov=torch.eye(6, dtype=F64))
    with pytest.raises(ValueError, match="sigma='loud'"):
        tf.posterior(obs, y, lam=1e-2, sigma="loud")


def test_forms_without_a_closed_form_on_a_grid_are_refused_by_name():
    obs = tf.Observer(tf.grid(3), [0, 1], times=[np.array([0.0, 0.1, 0.3]), np.array([0.05, 0.2])])
    assert tf.normal_equations(obs, 0.0, "matrix").form == "modal"
    for form in ("rows", "kernel"):
        with pytest.raises(ValueError, match=f"the {form} form .* with per-robot sample times"):
            tf.normal_equations(obs, 0.0, form)
    assert tf.union_grid is union_grid


@pytest.mark.parametrize("propagator", ["eigh", "spectral"])
def test_a_topology_batch_with_per_robot_times_matches_each_dense_model(propagator):
    net = tf.grid(4, 3)
    acc = torch.tensor([[0, 1, 2, 5], [3, 7, 8, 11]])
    times = _jittered(4, T=2.0, seed=1)
    obs = tf.Observer([net, net], acc, times=times, propagator=propagator)
    x = torch.randn(2, 3, 12, dtype=F64, generator=torch.Generator().manual_seed(0))
    y = obs.observe(x)
    yv = torch.randn(2, 3, obs.M + 1, 4, dtype=F64, generator=torch.Generator().manual_seed(1))
    b = obs.data_rhs(yv)
    held = obs.mask[0, 0].numpy()
    for g in range(2):
        R, W, _ = _dense(net, acc[g].tolist(), times)
        np.testing.assert_allclose(y[g].numpy()[:, held], np.einsum("mak,bk->bma", R, x[g].numpy())[:, held],
                                   rtol=0, atol=1e-13)
        np.testing.assert_allclose(obs.gramian()[g].numpy(), np.einsum("mak,ma,mal->kl", R, W, R),
                                   rtol=0, atol=1e-14)
        np.testing.assert_allclose(b[g].numpy(), np.einsum("mak,ma,bma->bk", R, W, yv[g].numpy()),
                                   rtol=0, atol=1e-13)


# ------------------------------------------------------------ the Gramian by distinct pair sums
def _modal_gram(obs):
    eye = torch.eye(obs.n, dtype=F64)[None]
    return obs.normal_equations(0.0, "modal").gram(eye)[0].numpy()


@pytest.mark.parametrize("net, propagator, entries", [
    (tf.grid(5), "eigh", 70),          # nu = mu: a sum is a multiset of 4 of 5 atoms, C(8, 4)
    (tf.grid(5), "spectral", 70),
    (tf.ring(8), "spectral", 25),      # 4 sin^2(pi j / 8) = 4 sin^2(pi (8 - j) / 8): 5 atoms
    (tf.torus(4, 4), "eigh", None),
], ids=["grid5-eigh", "grid5-spectral", "ring8", "torus4"])
def test_pair_sums_gramian_matches_scipy_expm_with_repeated_eigenvalues(net, propagator, entries):
    acc = [0, 1, 3, net.n - 1]
    times = _jittered(len(acc), T=20.0, seed=11)  # long enough for the sums to pay
    R, W, _ = _dense(net, acc, times)
    obs = tf.Observer(net, acc, times=times, propagator=propagator)
    rows = obs._sample_rows()[0]
    sums = rows.pair_sums
    assert sums is not None  # the lattice's few distinct sums: cheaper than the rows' product
    if entries is not None:
        assert sums.entries == entries
    assert sums.entries < net.n * (net.n + 1) // 2
    Gref = np.einsum("mak,ma,mal->kl", R, W, R)
    G = obs.gramian().numpy()
    np.testing.assert_allclose(G, Gref, rtol=0, atol=1e-13 * np.abs(Gref).max())
    modal = sums.gram()[0]
    assert torch.equal(modal, modal.T)  # exactly symmetric: one time sum serves (p, q) and (q, p)
    rows.pair_sums = None  # the rows' own product, the route it replaces
    torch.testing.assert_close(modal, rows.gram()[0], rtol=0, atol=1e-13 * float(modal.abs().max()))


def test_a_general_graph_falls_back_to_the_rows_product():
    net = tf.random_geometric(12, 0.5, seed=3)  # distinct eigenvalues: every sum its own
    obs = tf.Observer(net, [0, 2, 5], times=_jittered(3, T=2.0, seed=7))
    rows = obs._sample_rows()[0]
    assert type(rows).__name__ == "DenseRows" and rows.pair_sums is None


def test_pair_sums_of_exactly_repeated_eigenvalues_of_a_general_graph():
    # three components: eigh's spectrum has the kernel's three exact zeros, one atom
    from torchfield.normal.samples import PairSums, spectrum_atoms

    tri = [(0, 1), (1, 2), (0, 2)]
    net = tf.from_edges([(a + 3 * c, b + 3 * c) for c in range(3) for a, b in tri], 9)
    acc = [0, 4, 8]
    times = _jittered(3, T=2.0, seed=5)
    obs = tf.Observer(net, acc, times=times, propagator="eigh")
    P = obs.propagator
    values, ids = spectrum_atoms(obs, P.mu)
    assert values.numel() <= net.n - 2 and ids.shape == (net.n, 1)  # 0 three times: one atom
    _, _, w, t, offsets = obs.sampling.held()
    sums = PairSums(values, ids, P.accessible_modes(), t, w, offsets)
    R, W, _ = _dense(net, acc, times)
    Gref = np.einsum("mak,ma,mal->kl", R, W, R)
    V = P.V[0]
    G = (V @ sums.gram()[0] @ V.T).numpy()
    np.testing.assert_allclose(G, Gref, rtol=0, atol=1e-13 * np.abs(Gref).max())


def test_the_paper_grid_has_715_distinct_pair_sums():
    net = tf.grid(10)
    obs = tf.Observer(net, net.first(3), times=_jittered(3, T=20.0, seed=2))
    assert obs._sample_rows()[0].pair_sums.entries == 715  # of 5050 mode pairs


def test_values_where_no_sample_is_held_are_ignored_nan_and_inf_alike(case):
    net, acc, times, R, W, t, x = case
    obs = tf.Observer(net, acc, times=times)
    held = obs.mask[0, 0]
    y = torch.where(held, torch.from_numpy(R @ x), torch.nan)
    junk = y.clone()
    junk[~held] = torch.inf
    a, b = tf.reconstruct(obs, y, lam=1e-3), tf.reconstruct(obs, junk, lam=1e-3)
    assert torch.equal(a.x0, b.x0)
    # J in residual form over the samples held, as the dense model sums it
    r = R @ a.x0.numpy() - np.nan_to_num(y.numpy())
    J = 0.5 * (W * r * r).sum() + 0.5e-3 * a.x0.numpy() @ a.x0.numpy()
    assert float(a.objective) == pytest.approx(J, rel=1e-10)


def test_times_of_consecutive_robots_need_not_follow_each_other():
    from torchfield.sampling import check_times

    ts = check_times([[0.5, 1.0, 2.0], [0.0, 0.1], [3.0], []])  # each robot sorted on its own
    assert [a.tolist() for a in ts] == [[0.5, 1.0, 2.0], [0.0, 0.1], [3.0], []]
    with pytest.raises(ValueError, match=r"times\[1\] \(robot 1\)\[1\] = 0.1 s follows"):
        check_times([[0.0, 1.0], [0.2, 0.1]])


def test_time_sums_stop_only_where_the_rest_is_below_two_to_the_minus_60():
    # SPEC §13: a time sum at s may stop at tau + ln(1/(_HEAD _TAIL)) / s; what it leaves out,
    # summed here in full, is below _TAIL of the whole sum, and the stop does cut long runs
    from torchfield.normal.samples import _HEAD, _TAIL, _tails

    rng = np.random.default_rng(4)
    sizes = np.array([300, 120, 1, 0, 250])
    run = int(sizes.max())
    T, W = np.zeros((sizes.size, run)), np.zeros((sizes.size, run))
    for r, n in enumerate(sizes):
        t = np.sort(rng.uniform(0.0, 60.0, n))
        T[r, :n] = t
        W[r, :n] = np.r_[np.diff(t), 0.0] / 2 + np.r_[0.0, np.diff(t)] / 2  # trapezoid
        W[r, :min(n, 3)] *= 1e-12  # a light head: tau moves later, the bound still holds
    held = np.arange(run)[None, :] < sizes[:, None]
    cut = _tails(T, W, sizes)
    assert cut(0.0) == run and cut(1e-3) == run
    cuts = []
    for s in (0.05, 0.3, 1.0, 4.0, 16.0):
        cuts.append(cut(s))
        terms = W * np.exp(-s * T) * held
        for r in range(sizes.size):  # each robot on its own cut, and all on the batch's
            for c in (_tails(T[r:r + 1], W[r:r + 1], sizes[r:r + 1])(s), cuts[-1]):
                assert terms[r, c:].sum() <= _TAIL * terms[r].sum()
    assert cuts == sorted(cuts, reverse=True) and cuts[-1] < run // 4  # it does stop early
    assert _HEAD * _TAIL < 1e-20
    assert _tails(T, -W, sizes)(16.0) == run  # negative weights: no bound, every sample kept


def test_pair_sums_gramian_of_a_long_horizon_matches_scipy_where_the_sums_stop_early():
    net = tf.grid(4)
    acc = [0, 5, 10, 15]
    times = _jittered(len(acc), T=40.0, rate=4.0, seed=8)  # e^{-s t}: most sums stop early
    R, W, _ = _dense(net, acc, times)
    obs = tf.Observer(net, acc, times=times)
    assert obs._sample_rows()[0].pair_sums is not None
    Gref = np.einsum("mak,ma,mal->kl", R, W, R)
    np.testing.assert_allclose(obs.gramian().numpy(), Gref, rtol=0, atol=1e-14 * np.abs(Gref).max())


def test_robots_heard_with_per_robot_times():
    # two components: robot 0's two samples hear {0, 1}; robot 3's lone sample (weight 0) hears nothing
    two = tf.from_edges([(0, 1), (2, 3)], 4)
    obs = tf.Observer(two, [0, 3], times=[[0.0, 0.5], [0.7]])
    assert tf.unobservable_robots(obs).tolist() == [[False, False, True, True]]
    obs = tf.Observer(two, [0, 3], times=[[0.0, 0.5], [0.2, 0.7]])
    assert not tf.unobservable_robots(obs).any()
