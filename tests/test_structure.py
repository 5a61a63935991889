"""Structural uncertainty (torchfield.structure, docs/structure.md): the weight gradient against
autograd through matrix_exp and central differences, calibration against scipy's least squares
on an expm model, the observability radius against known answers and a brute-force search."""

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import torch

import torchfield as tf
from torchfield.propagators import trapezoid_weights
from torchfield.structure import (
    calibrate,
    laplacian_from_weights,
    model_mismatch,
    observability_radius,
    series_derivative,
    weight_gradient,
    with_weights,
)

F64 = torch.float64


def _weighted(net, seed=0, spread=0.4):
    g = torch.Generator().manual_seed(seed)
    w = 1 + spread * (2 * torch.rand(net.num_edges, generator=g, dtype=F64) - 1)
    return with_weights(net, w)


def autograd_weight_gradient(net, acc, x0, y, T, rate):
    """Independent dJ/dw: autograd through torch.linalg.matrix_exp of the dense L(w), summed
    over the fields of x0 (B, N) / y (B, M+1, k)."""
    w = net.weights.clone().requires_grad_(True)
    L = laplacian_from_weights(net.n, net.edges, w)
    M, h = round(T * rate), 1.0 / rate
    step = torch.linalg.matrix_exp(-L * h)
    wt = trapezoid_weights(M, h)
    X, J = x0.T.clone(), 0.0
    for m in range(M + 1):
        r = X[acc] - y[:, m].T
        J = J + 0.5 * wt[m] * (r * r).sum()
        X = step @ X
    (g,) = torch.autograd.grad(J, w)
    return g


def J_of(net, acc, x0, y, T, rate):
    return float(tf.Observer(net, acc, T=T, rate=rate).objective(x0, y).sum())


CASES = [
    (lambda: tf.grid(4, 3), "eigh"),
    (lambda: tf.grid(4, 3), "spectral"),
    (lambda: tf.chain(7), "spectral"),
    (lambda: tf.torus(3, 4), "spectral"),
    (lambda: _weighted(tf.grid(3)), "eigh"),
    (lambda: tf.random_geometric(9, 0.5, seed=1), "auto"),
]


@pytest.mark.parametrize("make,prop", CASES)
def test_weight_gradient_matches_autograd(make, prop):
    net = make()
    acc, T, rate = net.first(3), 4.0, 5.0
    obs = tf.Observer(net, acc, T=T, rate=rate, propagator=prop)
    g = torch.Generator().manual_seed(1)
    x_true = torch.randn(3, net.n, generator=g, dtype=F64)
    x0 = torch.randn(3, net.n, generator=g, dtype=F64)
    y = obs.observe(x_true)
    ours = obs.weight_gradient(x0, y)
    assert ours.shape == (3, net.num_edges)
    ref = autograd_weight_gradient(net, acc, x0, y, T, rate)
    torch.testing.assert_close(ours.sum(0), ref, rtol=1e-10, atol=1e-12 * float(ref.abs().max()))
    # One field: (E,), and the batch is per field.
    one = obs.weight_gradient(x0[1], y[1])
    assert one.shape == (net.num_edges,)
    torch.testing.assert_close(one, ours[1], rtol=1e-12, atol=1e-14)


def _autograd_sample_gradient(net, acc, x0, samples):
    """Independent dJ/dw for J = 1/2 sum over samples (robot a, time t, weight w, value v) of
    w (e_a^T exp(-L(w) t) x0 - v)^2: autograd through matrix_exp at every sample time."""
    wts = net.weights.clone().requires_grad_(True)
    L = laplacian_from_weights(net.n, net.edges, wts)
    J = 0.0
    for a, t, w, v in samples:
        J = J + 0.5 * w * ((torch.linalg.matrix_exp(-L * t) @ x0)[acc[a]] - v) ** 2
    (g,) = torch.autograd.grad(J, wts)
    return g


@pytest.mark.parametrize("prop", ["eigh", "spectral"])
def test_weight_gradient_with_lost_samples_matches_autograd(prop):
    net = tf.grid(3, 4) if prop == "spectral" else _weighted(tf.grid(3, 4), seed=5)
    acc, T, rate = [0, 5, 10], 3.0, 4.0
    obs = tf.Observer(net, acc, T=T, rate=rate, propagator=prop)
    g = torch.Generator().manual_seed(4)
    x0 = torch.randn(net.n, generator=g, dtype=F64)
    y = obs.observe(torch.randn(net.n, generator=g, dtype=F64))
    lost = torch.rand(y.shape, generator=g) < 0.3
    lost[0] = False
    y = torch.where(lost, torch.nan, y)
    ours = obs.weight_gradient(x0, y)
    wt = trapezoid_weights(obs.M, 1.0 / rate)  # a lost sample drops; the grid keeps its weights
    samples = [(a, m / rate, float(wt[m]), float(y[m, a])) for m in range(obs.M + 1)
               for a in range(len(acc)) if not lost[m, a]]
    ref = _autograd_sample_gradient(net, acc, x0, samples)
    torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-12 * float(ref.abs().max()))


def test_weight_gradient_with_per_robot_times_matches_autograd():
    net = _weighted(tf.grid(3, 4), seed=6)
    acc = [0, 5, 10]
    g = torch.Generator().manual_seed(7)
    times = [torch.sort(torch.rand(n, generator=g, dtype=F64) * 3.0).values for n in (9, 6, 11)]
    x_true, x0 = (torch.randn(net.n, generator=g, dtype=F64) for _ in range(2))
    samples, values = [], []
    for a, ta in enumerate(times):
        w = torch.zeros_like(ta)  # the robot's own trapezoid weights (SPEC §13)
        w[1:] += 0.5 * (ta[1:] - ta[:-1])
        w[:-1] += 0.5 * (ta[1:] - ta[:-1])
        L = net.dense_laplacian()
        v = torch.stack([(torch.linalg.matrix_exp(-L * t) @ x_true)[acc[a]] for t in ta])
        v = v + 0.05 * torch.randn(len(ta), generator=g, dtype=F64)
        values.append(v)
        samples += [(a, float(t), float(wi), float(vi)) for t, wi, vi in zip(ta, w, v)]
    obs = tf.Observer(net, acc, times=times)
    _, y = tf.union_grid(times, values)
    ours = obs.weight_gradient(x0, y)
    ref = _autograd_sample_gradient(net, acc, x0, samples)
    torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-12 * float(ref.abs().max()))


def test_weight_gradient_refuses_a_schedule():
    sched = tf.switching([tf.chain(4), tf.ring(4)], [0.0, 0.5])
    obs = tf.Observer(sched, [0], T=1.0, rate=5.0)
    with pytest.raises(ValueError, match="switching schedule"):
        obs.weight_gradient(torch.zeros(4, dtype=F64), torch.zeros(obs.M + 1, 1, dtype=F64))


def test_weight_gradient_matches_central_differences():
    net = _weighted(tf.grid(3, 4), seed=3)
    acc, T, rate = net.first(4), 6.0, 4.0
    obs = tf.Observer(net, acc, T=T, rate=rate)
    g = torch.Generator().manual_seed(2)
    x0 = torch.randn(net.n, generator=g, dtype=F64)
    y = obs.observe(torch.randn(net.n, generator=g, dtype=F64))
    ours = weight_gradient(obs, x0, y)
    eps = 1e-6
    for e in range(net.num_edges):
        wp, wm = net.weights.clone(), net.weights.clone()
        wp[e] += eps
        wm[e] -= eps
        fd = (J_of(with_weights(net, wp), acc, x0, y, T, rate)
              - J_of(with_weights(net, wm), acc, x0, y, T, rate)) / (2 * eps)
        assert abs(fd - float(ours[e])) <= 1e-6 * max(1.0, float(ours.abs().max()))


def test_weight_gradient_repeated_eigenvalues_and_zero_residual():
    # grid(5x5) has many repeated eigenvalues (lambda_a + lambda_b = lambda_b + lambda_a); at the
    # true field the residual vanishes and so does the gradient.
    net = tf.grid(5)
    obs = tf.Observer(net, net.first(5), T=5.0, rate=4.0)
    x = torch.randn(net.n, dtype=F64)
    y = obs.observe(x)
    assert float(obs.weight_gradient(x, y).abs().max()) < 1e-12
    x0 = torch.randn(net.n, dtype=F64)
    ref = autograd_weight_gradient(net, net.first(5), x0[None], y[None], 5.0, 4.0)
    torch.testing.assert_close(obs.weight_gradient(x0, y), ref, rtol=1e-9, atol=1e-11)


def test_weight_gradient_topology_batch():
    a, b = tf.grid(4, 3), _weighted(tf.grid(4, 3), seed=5)
    c = tf.chain(12)
    acc, T, rate = [0, 1, 2], 3.0, 5.0
    x0 = torch.randn(2, 12, dtype=F64)
    obs = tf.Observer([a, b], acc, T=T, rate=rate)
    y = obs.observe(torch.randn(2, 2, 12, dtype=F64))
    both = obs.weight_gradient(x0, y)
    assert both.shape == (2, 2, a.num_edges)
    for gi, net in enumerate([a, b]):
        single = tf.Observer(net, acc, T=T, rate=rate).weight_gradient(x0[gi], y[gi])
        torch.testing.assert_close(both[gi], single, rtol=1e-11, atol=1e-13)
    # Different edge counts: a list, one tensor per topology.
    mixed = tf.Observer([a, c], acc, T=T, rate=rate)
    ym = mixed.observe(torch.randn(12, dtype=F64))
    out = mixed.weight_gradient(torch.zeros(12, dtype=F64), ym)
    assert isinstance(out, list) and [o.shape[-1] for o in out] == [a.num_edges, c.num_edges]


@pytest.mark.parametrize("prop", ["expm", "rk4", "chebyshev"])
def test_weight_gradient_other_propagators_state_their_error(prop):
    # These propagators get the gradient of the exact model: it matches autograd through
    # matrix_exp to about their stated accuracy.
    net = tf.grid(3)
    acc, T, rate = net.first(3), 4.0, 5.0
    obs = tf.Observer(net, acc, T=T, rate=rate, propagator=prop)
    x0 = torch.randn(1, net.n, dtype=F64)
    y = obs.observe(torch.randn(1, net.n, dtype=F64))
    ref = autograd_weight_gradient(net, acc, x0, y, T, rate)
    torch.testing.assert_close(obs.weight_gradient(x0, y).sum(0), ref, rtol=1e-8, atol=1e-9)


def test_weight_gradient_float32_observer():
    net = tf.grid(3)
    o32 = tf.Observer(net, net.first(3), T=4.0, rate=5.0, dtype=torch.float32)
    o64 = tf.Observer(net, net.first(3), T=4.0, rate=5.0)
    x0 = torch.randn(net.n, dtype=F64)
    y = o64.observe(torch.randn(net.n, dtype=F64))
    g32 = o32.weight_gradient(x0.float(), y.float())
    assert g32.dtype == torch.float32
    torch.testing.assert_close(g32.double(), o64.weight_gradient(x0, y), rtol=1e-4, atol=1e-5)


def test_weight_gradient_bad_input():
    net = tf.grid(3)
    obs = tf.Observer(net, net.first(3), T=2.0, rate=5.0)
    y = obs.observe(torch.zeros(net.n, dtype=F64))
    with pytest.raises(ValueError, match="x0"):
        obs.weight_gradient(torch.zeros(net.n + 1, dtype=F64), y)
    with pytest.raises(ValueError, match="y must end"):
        obs.weight_gradient(torch.zeros(net.n, dtype=F64), y[:-1])
    with pytest.raises(ValueError, match="lam"):
        obs.weight_gradient(torch.zeros(net.n, dtype=F64), y, lam=-1.0)


def test_weight_gradient_refuses_beyond_the_dense_limit():
    net = tf.grid(65)  # 4225 robots: the spectral observer is cheap, the N x N eigenbasis is not
    obs = tf.Observer(net, net.first(5), T=1.0, rate=2.0, propagator="spectral")
    with pytest.raises(ValueError, match="exceeds 4096 robots"):
        obs.weight_gradient(torch.zeros(net.n, dtype=F64), torch.zeros(3, 5, dtype=F64))


def test_with_weights_refuses_negative_and_cuts_zero():
    net = tf.chain(4)
    with pytest.raises(ValueError, match=r"edge \(1, 2\).*-1"):
        with_weights(net, [1.0, -1.0, 1.0])
    cut = with_weights(net, [1.0, 0.0, 1.0])
    assert cut.num_edges == 2 and not cut.is_connected


# --------------------------------------------------------------------------- calibration
def test_calibrate_recovers_weights_noiseless_5x5_from_8_fields():
    net = tf.grid(5)
    true = _weighted(net, seed=0, spread=0.3)
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(8, net.n, generator=g, dtype=F64)
    y = tf.Observer(true, net.first(5), T=50.0, rate=10.0).observe(x0)
    cal = calibrate(net, net.first(5), y, x0=x0, T=50.0, rate=10.0)
    assert cal.converged
    assert float((cal.weights - true.weights).abs().max()) <= 1e-4
    assert cal.objective < 1e-20


def _scipy_fit(net, acc, x0, y, T, rate, w_start):
    """Independent least squares: scipy.optimize.least_squares on a dense scipy expm model."""
    M, h = round(T * rate), 1.0 / rate
    sw = np.sqrt(trapezoid_weights(M, h).numpy())
    e = net.edges.numpy()
    X0 = np.asarray(x0).T

    def resid(w):
        L = np.zeros((net.n, net.n))
        for (i, j), we in zip(e, w):
            L[i, i] += we
            L[j, j] += we
            L[i, j] -= we
            L[j, i] -= we
        step = scipy.linalg.expm(-L * h)
        X, out = X0.copy(), []
        for m in range(M + 1):
            out.append(sw[m] * (X[acc] - y[:, m].T))
            X = step @ X
        return np.concatenate([o.ravel() for o in out])

    sol = scipy.optimize.least_squares(resid, w_start, xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                       method="lm", diff_step=1e-7)
    return sol.x


def test_calibrate_noisy_matches_scipy_least_squares():
    net = tf.grid(3)
    acc, T, rate = [0, 1, 2, 4], 10.0, 4.0
    true = _weighted(net, seed=2, spread=0.3)
    g = torch.Generator().manual_seed(4)
    x0 = torch.randn(6, net.n, generator=g, dtype=F64)
    y = tf.Observer(true, acc, T=T, rate=rate).observe(x0, noise=0.02, generator=g)
    cal = calibrate(net, acc, y, x0=x0, T=T, rate=rate)
    assert cal.converged
    ref = _scipy_fit(net, acc, x0.numpy(), y.numpy(), T, rate, np.ones(net.num_edges))
    np.testing.assert_allclose(cal.weights.numpy(), ref, rtol=1e-5, atol=1e-6)
    # The noise level and the standard deviations: the truth is within a few std.
    assert 0.01 < cal.sigma < 0.04
    assert bool((cal.weights - true.weights).abs().le(6 * cal.std + 1e-9).all())


def _scipy_objective(net, acc, y, T, rate, w_start, x0=None, x_start=None):
    """Independent J at the least-squares fit: scipy.optimize.least_squares on a dense scipy
    expm model, over the weights (``x0`` given) or the weights and the fields (``x_start``)."""
    M, h = round(T * rate), 1.0 / rate
    sw = np.sqrt(trapezoid_weights(M, h).numpy())
    e, n, E = net.edges.numpy(), net.n, net.num_edges
    B = y.shape[0]

    def resid(z):
        L = np.zeros((n, n))
        for (i, j), we in zip(e, z[:E]):
            L[[i, j], [i, j]] += we
            L[i, j] -= we
            L[j, i] -= we
        X = (np.asarray(x0) if x_start is None else z[E:].reshape(B, n)).T
        step = scipy.linalg.expm(-L * h)
        out = []
        for m in range(M + 1):
            out.append(sw[m] * (X[acc] - y[:, m].T))
            X = step @ X
        return np.concatenate([o.ravel() for o in out])

    z0 = np.concatenate([w_start, [] if x_start is None else np.ravel(x_start)])
    sol = scipy.optimize.least_squares(resid, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                       method="lm", diff_step=1e-7)
    return 0.5 * float(sol.fun @ sol.fun), len(z0)


@pytest.mark.parametrize("joint", [False, True])
def test_calibrate_sigma_counts_the_fitted_parameters(joint):
    """sigma^2 h = 2 J / (n_d - p): n_d = B (M+1) k data, p = E weights (+ B N fields when
    they are estimated). Few data per parameter (n_d = 22, p = 2 or 5), so dividing by n_d
    instead would be off by 10-30 %; J from an independent scipy fit."""
    net = tf.chain(3)
    acc, T, rate = [0, 2], 5.0, 2.0
    true = with_weights(net, torch.tensor([0.7, 1.3], dtype=F64))
    x0 = torch.tensor([[1.0, -1.0, 0.5]], dtype=F64)  # a contrast that fixes both weights
    y = tf.Observer(true, acc, T=T, rate=rate).observe(
        x0, noise=0.02, generator=torch.Generator().manual_seed(5))
    cal = calibrate(true, acc, y, x0=None if joint else x0, T=T, rate=rate, max_iter=200)
    assert cal.converged
    J, p = _scipy_objective(net, acc, y.numpy(), T, rate, true.weights.numpy(), x0=x0.numpy(),
                            x_start=x0.numpy() if joint else None)
    n_d = y.numel()
    assert (n_d, p) == (22, 5 if joint else 2)
    assert cal.objective == pytest.approx(J, rel=1e-7)
    assert cal.sigma ** 2 == pytest.approx(2 * J / (n_d - p) * rate, rel=1e-6)


def test_calibrate_joint_fields_noiseless():
    # Weights and fields together from a start 5 % off. (Joint fits can have other exact
    # solutions further away: the data fix the spectrum and products V[acc, j] s_j only.)
    net = tf.grid(3)
    true = _weighted(net, seed=7, spread=0.3)
    g = torch.Generator().manual_seed(3)
    x0 = torch.randn(3, net.n, generator=g, dtype=F64)
    acc, T, rate = [0, 1, 2], 20.0, 5.0
    y = tf.Observer(true, acc, T=T, rate=rate).observe(x0)
    start = true.weights * (1 + 0.05 * (2 * torch.rand(net.num_edges, generator=g, dtype=F64) - 1))
    cal = calibrate(net, acc, y, x0=None, T=T, rate=rate, weights0=start, max_iter=200)
    assert cal.converged and cal.x0_std is not None and cal.x0.shape == (3, net.n)
    assert float((cal.weights - true.weights).abs().max()) < 1e-8
    assert float((cal.x0 - x0).abs().max()) < 1e-8


def test_calibrate_not_converged_is_reported():
    net = tf.grid(3)
    true = _weighted(net, seed=1, spread=0.3)
    x0 = torch.randn(2, net.n, dtype=F64)
    y = tf.Observer(true, [0, 1, 2], T=10.0, rate=4.0).observe(x0)
    cal = calibrate(net, [0, 1, 2], y, x0=x0, T=10.0, rate=4.0, max_iter=1)
    assert not cal.converged and cal.step > 1e-7


def test_calibrate_bad_input():
    net = tf.grid(3)
    y = torch.zeros(41, 3, dtype=F64)
    with pytest.raises(ValueError, match="x0 must be"):
        calibrate(net, [0, 1, 2], y, x0=torch.zeros(5, dtype=F64), T=10.0, rate=4.0)
    with pytest.raises(ValueError, match="y must be"):
        calibrate(net, [0, 1, 2], y[:-1], x0=torch.zeros(9, dtype=F64), T=10.0, rate=4.0)
    with pytest.raises(ValueError, match=r"weights0: edge \(0, 1\).*nonnegative"):
        calibrate(net, [0, 1, 2], y, x0=torch.zeros(9, dtype=F64), T=10.0, rate=4.0,
                  weights0=-torch.ones(net.num_edges, dtype=F64))
    with pytest.raises(ValueError, match="one entry per edge"):
        calibrate(net, [0, 1, 2], y, x0=torch.zeros(9, dtype=F64), T=10.0, rate=4.0,
                  weights0=torch.ones(3, dtype=F64))
    with pytest.raises(ValueError, match=r"x0 must be .*got shape \(3, 9\)"):
        calibrate(net, [0, 1, 2], torch.zeros(2, 41, 3, dtype=F64), x0=torch.zeros(3, 9),
                  T=10.0, rate=4.0)
    for xtol in (-1e-7, 0.0, math.nan):
        with pytest.raises(ValueError, match="xtol must be a finite number > 0"):
            calibrate(net, [0, 1, 2], y, x0=torch.zeros(9, dtype=F64), T=10.0, rate=4.0, xtol=xtol)
    with pytest.raises(ValueError, match="max_iter must be an integer >= 1"):
        calibrate(net, [0, 1, 2], y, x0=torch.zeros(9, dtype=F64), T=10.0, rate=4.0, max_iter=0)


def test_exp_derivative_kernel_far_apart_eigenvalues():
    """(e^{-a t} - e^{-b t}) / (a - b) where sinh(|a - b| t / 2) overflows: finite, exact."""
    from torchfield.structure import exp_derivative_kernel

    a = torch.tensor([0.0, 3.0, 1.0, 5.0], dtype=F64)
    b = torch.tensor([2000.0, 1.0, 1.0, 5.0], dtype=F64)
    t = torch.tensor([[1.0], [0.5]], dtype=F64)
    got = exp_derivative_kernel(a, b, t)
    want = [[(math.exp(-ai * ti) - math.exp(-bi * ti)) / (ai - bi) if ai != bi
             else -ti * math.exp(-ai * ti) for ai, bi in zip(a.tolist(), b.tolist())]
            for ti in t[:, 0].tolist()]
    torch.testing.assert_close(got, torch.tensor(want, dtype=F64), rtol=1e-14, atol=0)


def test_calibrate_that_drives_a_weight_far_off_returns_its_state():
    """Joint fit of a path read at both ends from a nearly flat field at 1 Hz: the fit pushes
    one weight towards infinity (robots merged). The eigen-solves of those steps once raised
    LinAlgError (sinh overflow -> NaN Jacobian); now the step is rejected or the result says
    it did not converge."""
    net = with_weights(tf.chain(3), torch.tensor([0.7, 1.3], dtype=F64))
    g = torch.Generator().manual_seed(5)
    x0 = torch.randn(1, 3, generator=g, dtype=F64)
    y = tf.Observer(net, [0, 2], T=10.0, rate=1.0).observe(x0, noise=0.02, generator=g)
    cal = calibrate(net, [0, 2], y, x0=None, T=10.0, rate=1.0, max_iter=200)
    assert math.isfinite(cal.objective) and cal.objective <= cal.history[0]
    assert bool(torch.isfinite(cal.weights).all())
    assert not cal.converged or cal.step <= 1e-7


# ------------------------------------------------------------------ observability radius
def _check_certificate(net, acc, r):
    """delta makes (L(w + delta), C) unobservable: mode is an eigenvector, zero at the sensors."""
    v = net.weights + r.delta
    L = laplacian_from_weights(net.n, net.edges, v)
    assert float(r.mode[list(acc)].abs().max()) == 0.0
    assert abs(float(r.mode.norm()) - 1) < 1e-12
    assert float((L @ r.mode - r.mu * r.mode).norm()) < 1e-7
    assert abs(float(r.delta.norm()) - r.radius) < 1e-9 * max(1.0, r.radius)
    assert 0 <= r.lower_bound <= r.radius


@pytest.mark.parametrize("weights", [[1.0, 0.5, 2.0, 0.3], [0.9, 0.2, 1.5, 3.0], [2.0, 2.0, 2.0, 2.0]])
def test_radius_of_a_path_read_at_one_end_is_its_weakest_link(weights):
    net = tf.from_edges([(0, 1), (1, 2), (2, 3), (3, 4)], 5, weights=weights)
    r = observability_radius(net, [0], restarts=6)
    assert r.radius == pytest.approx(min(weights), rel=1e-9)
    _check_certificate(net, [0], r)


def test_radius_zero_when_already_unobservable():
    star = tf.from_edges([(0, 1), (0, 2), (0, 3)], 4)  # symmetric leaves: x = e1 - e2 is unseen
    r = observability_radius(star, [0])
    assert r.radius == 0.0 and r.kind == "unobservable"
    assert float(r.mode[0].abs()) < 1e-8
    L = star.dense_laplacian()
    assert float((L @ r.mode - (r.mode @ L @ r.mode) * r.mode).norm()) < 1e-8


def test_radius_refuses_all_read():
    with pytest.raises(ValueError, match="every robot is read"):
        observability_radius(tf.chain(3), [0, 1, 2])


def brute_radius(net, a, directions=20000, seed=0):
    """Independent search in weight space for k = 1: (L(v), e_a) is unobservable iff the
    Krylov determinant det[e_a; e_a L; ...; e_a L^(N-1)] vanishes, a polynomial of degree
    N(N-1)/2 in t along v = w + t u; the smallest |root| over many random unit directions u
    (an upper bound that tends to the radius)."""
    n, e, w = net.n, net.edges.numpy(), net.weights.numpy()
    rng = np.random.default_rng(seed)
    U = rng.standard_normal((directions, len(w)))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    deg = n * (n - 1) // 2
    ts = np.linspace(-1, 1, deg + 1) * 2 * np.linalg.norm(w)
    V = w[None, None] + ts[None, :, None] * U[:, None]
    L = np.zeros((*V.shape[:2], n, n))
    for c, (i, j) in enumerate(e):
        L[..., i, i] += V[..., c]
        L[..., j, j] += V[..., c]
        L[..., i, j] -= V[..., c]
        L[..., j, i] -= V[..., c]
    rows = [np.zeros((*V.shape[:2], n))]
    rows[0][..., a] = 1.0
    for _ in range(n - 1):
        rows.append(np.einsum("dtn,dtnm->dtm", rows[-1], L))
    det = np.linalg.det(np.stack(rows, -2))
    coef = np.linalg.solve(np.vander(ts, deg + 1), det.T).T
    coef = coef / coef[:, :1]  # monic companion matrices, all directions at once
    comp = np.zeros((directions, deg, deg))
    comp[:, 0, :] = -coef[:, 1:]
    comp[:, np.arange(1, deg), np.arange(deg - 1)] = 1.0
    roots = np.linalg.eigvals(comp)
    real = np.abs(roots.imag) <= 1e-5 * np.maximum(1.0, np.abs(roots.real))
    return float(np.where(real, np.abs(roots.real), np.inf).min())


TINY = [
    ("triangle", 3, [(0, 1), (1, 2), (0, 2)], [1.0, 2.0, 3.0], 0),
    ("path read inside", 4, [(0, 1), (1, 2), (2, 3)], [1.0, 0.7, 1.3], 1),
    ("weighted star", 4, [(0, 1), (0, 2), (0, 3)], [1.0, 2.0, 3.0], 0),
    ("K4 minus an edge", 4, [(0, 1), (1, 2), (2, 3), (0, 2), (1, 3)], [1.0, 2.0, 0.5, 1.5, 1.2], 0),
    ("cycle", 4, [(0, 1), (1, 2), (2, 3), (0, 3)], [1.0, 2.0, 0.5, 1.5], 0),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,n,edges,weights,a", TINY)
def test_radius_matches_brute_force_on_tiny_graphs(name, n, edges, weights, a):
    net = tf.from_edges(edges, n, weights=weights)
    r = observability_radius(net, [a])
    _check_certificate(net, [a], r)
    bf = brute_radius(net, a)
    assert r.radius <= bf * (1 + 1e-9)  # brute force is an upper bound: we are not worse
    assert r.radius >= bf * (1 - 1e-2)  # and it tends to the radius: we are not far below


def test_radius_nonnegative_keeps_weights_a_laplacian():
    net = tf.from_edges([(0, 1), (1, 2), (0, 2)], 3, weights=[1.0, 2.0, 3.0])
    free = observability_radius(net, [0], restarts=8)
    nonneg = observability_radius(net, [0], nonnegative=True, restarts=8)
    _check_certificate(net, [0], nonneg)
    assert bool((net.weights + nonneg.delta >= 0).all())
    assert nonneg.radius >= free.radius * (1 - 1e-9)


# ------------------------------------------------------------------------ model mismatch
@pytest.mark.parametrize("make", [lambda: _weighted(tf.grid(3), seed=4), lambda: tf.grid(4)])
def test_series_derivative_matches_differences(make):
    net = make()  # distinct eigenvalues; and a lattice with repeated ones
    x = torch.randn(net.n, dtype=F64)
    d = torch.randn(net.num_edges, dtype=F64)
    dy = series_derivative(net, [0, 1], x, d, T=5.0, rate=4.0)
    eps = 1e-6
    yp = tf.Observer(with_weights(net, net.weights + eps * d), [0, 1], T=5.0, rate=4.0).observe(x)
    ym = tf.Observer(with_weights(net, net.weights - eps * d), [0, 1], T=5.0, rate=4.0).observe(x)
    torch.testing.assert_close(dy, (yp - ym) / (2 * eps), rtol=1e-6, atol=1e-8)


def test_model_mismatch_first_order_prediction():
    net = tf.grid(3)
    x = tf.gaussian_field(net.positions)
    m = model_mismatch(net, [0, 1, 2], x, perturbations=(0.0, 1e-3, 0.3), cuts=(1,), T=10.0,
                       rate=4.0, trials=2)
    rows = {(r["perturbation"], r["cut"]): r for r in m.rows}
    assert rows[(0.0, 0)]["error"] == pytest.approx(rows[(0.0, 0)]["baseline"], rel=1e-9)
    small = rows[(1e-3, 0)]
    assert small["predicted"] == pytest.approx(small["error"], rel=1e-3)
    assert "| 30.0 % |" in m.table()
    with pytest.raises(ValueError, match="x0 must be one field"):
        model_mismatch(net, [0], torch.zeros(3, dtype=F64))


def test_model_mismatch_and_series_derivative_name_their_bad_input():
    net = tf.grid(3)  # 12 links
    x = tf.gaussian_field(net.positions)
    with pytest.raises(ValueError, match="cuts: 13 links cut of grid.*12; at most 11"):
        model_mismatch(net, [0], x, perturbations=(), cuts=(13,), T=2.0)
    with pytest.raises(ValueError, match="at most 11"):
        model_mismatch(net, [0], x, perturbations=(), cuts=(12,), T=2.0)
    with pytest.raises(ValueError, match="cuts must be counts"):
        model_mismatch(net, [0], x, perturbations=(), cuts=(-1,), T=2.0)
    with pytest.raises(ValueError, match=r"perturbations .* in \[0, 1\]"):
        model_mismatch(net, [0], x, perturbations=(1.5,), cuts=(), T=2.0)
    with pytest.raises(ValueError, match="trials must be"):
        model_mismatch(net, [0], x, trials=0, T=2.0)
    d = torch.zeros(net.num_edges, dtype=F64)
    with pytest.raises(ValueError, match=r"x0 must be \(N,\) or \(B, N\) with N = 9, got shape "
                                         r"\(2, 8\)"):
        series_derivative(net, [0], torch.zeros(2, 8), d, T=2.0)
    with pytest.raises(ValueError, match=r"got shape \(2, 2, 9\)"):
        series_derivative(net, [0], torch.zeros(2, 2, 9), d, T=2.0)


# ----------------------------------------------------------------------- continuum limit
def _images_trace(a, tau):
    """Independent 1-D value: the Neumann heat kernel by images, K(s, x, x) = sum_k g(2k) + g(2x + 2k),
    g(z) = exp(-z^2 / 4s) / sqrt(4 pi s), integrated over x in [0, a] and s = 2t, t in [0, tau]."""
    import scipy.integrate

    def K(s, x):
        k = np.arange(-6, 7)
        g = lambda z: np.exp(-z * z / (4 * s)) / np.sqrt(4 * np.pi * s)
        return float((g(2 * k) + g(2 * x + 2 * k)).sum())

    inner = lambda t: scipy.integrate.quad(lambda x: K(2 * t, x), 0, a, limit=200)[0]
    return scipy.integrate.quad(inner, 0, tau, limit=200)[0]


def test_continuum_trace_1d_series_and_lattice_convergence():
    from torchfield.structure import heat_strip_trace, lattice_strip_trace

    a, tau = 0.3, 0.05
    H = heat_strip_trace(1, a, tau)
    assert H == pytest.approx(_images_trace(a, tau), rel=1e-6)
    errs = [abs(lattice_strip_trace(1, n, a, tau) - H) for n in (20, 40, 80)]
    assert errs[0] / errs[1] > 3.5 and errs[1] / errs[2] > 3.5  # O(h^2)


def test_continuum_trace_2d_diverges_like_the_lattice():
    from torchfield.structure import heat_strip_trace, lattice_strip_trace

    a, tau = 0.3, 0.05
    lat = {l: lattice_strip_trace(2, l, a, tau) for l in (20, 40, 80)}
    ser = {l: heat_strip_trace(2, a, tau, modes=l) for l in (20, 40, 80)}
    d = {l: lat[l] - ser[l] for l in lat}
    assert abs(d[80] - d[40]) < 0.5 * abs(d[40] - d[20])  # the difference settles to a constant
    growth = (lat[80] - lat[40]) / math.log(2)
    assert growth == pytest.approx(a / (4 * math.pi), rel=0.1)  # while both grow like (a/4pi) ln l
    with pytest.raises(ValueError, match="diverges"):
        heat_strip_trace(2, a, tau)


def test_calibrate_with_per_robot_sample_times_matches_the_dense_model():
    """times= (SPEC §13): J at the returned weights against scipy's expm per sample time with
    each robot's trapezoid weights, and the true weights recovered from noiseless data."""
    import scipy.linalg as sla

    net = tf.with_weights(tf.chain(6), [1.0, 0.6, 1.4, 0.8, 1.1])
    acc = [0, 5]
    rng = np.random.default_rng(4)
    times = [np.unique(np.clip(np.arange(31) * 0.1 + rng.uniform(-0.03, 0.03, 31), 0, None)[rng.random(31) > 0.1])
             for _ in acc]
    obs = tf.Observer(net, acc, times=times)
    x = torch.stack([tf.gaussian_field(net.positions, center=(c, 0.5)).double() for c in (0.2, 0.7)])
    y = obs.observe(x)  # NaN where a robot has no sample
    start = net.weights.double() * torch.tensor([1.3, 0.8, 1.1, 0.9, 1.2], dtype=torch.float64)
    cal = tf.calibrate(net, acc, y, x0=x, times=times, weights0=start, xtol=1e-9)
    assert cal.converged
    np.testing.assert_allclose(cal.weights.numpy(), net.weights.numpy(), rtol=1e-7)
    # J at the returned weights, densely: sum_a sum_i w_ai (e_a^T expm(-L t_ai) x - y_ai)^2 / 2
    L = tf.with_weights(net, cal.weights).dense_laplacian(torch.float64).numpy()
    J = 0.0
    for a, ta in zip(acc, times):
        w = np.array([(ta[min(i + 1, ta.size - 1)] - ta[max(i - 1, 0)]) / 2 for i in range(ta.size)])
        for b in range(2):
            pred = np.array([sla.expm(-L * t)[a] @ x[b].numpy() for t in ta])
            col = obs.times.numpy().searchsorted(ta)
            J += 0.5 * float((w * (pred - y[b].numpy()[col, acc.index(a)]) ** 2).sum())
    assert cal.objective == pytest.approx(J, abs=1e-12)
    with pytest.raises(ValueError, match="conflicts with the sample times"):
        tf.calibrate(net, acc, y, x0=x, times=times, rate=7.0)
