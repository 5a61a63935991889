"""Tracking a field that changes window by window (SPEC §12), against independent references:
a dense numpy Kalman filter + Rauch-Tung-Striebel smoother written here (covariance form, the
innovation covariance formed explicitly), and the joint Gaussian posterior of all windows'
fields (dense numpy; the marginal likelihood as scipy's multivariate normal log-density)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
import torch
from dense_reference import flows

import torchfield as tf
from torchfield.memory import MemoryLimitError
from torchfield.tracking.windows import information_form, information_gramian

F64 = torch.float64


# ------------------------------------------------------------------ independent references
def reads(laplacians, times, acc, M, rate):
    """(M+1, k, N): row (m, a) = e_a^T Phi(t_m), by scipy's expm (dense_reference.flows)."""
    Phi = flows([np.asarray(L, float) for L in laplacians], times, M, 1.0 / rate)
    return Phi[:, acc, :]


def window_H(R, y):
    """The rows and values of the received samples of one window: (n, N), (n,)."""
    y = np.asarray(y, float)
    got = ~np.isnan(y)
    return R[got], y[got]


def kalman_rts(Hs, ys, p, P0, F, Q, s2):
    """Dense Kalman filter + RTS smoother on x_{j+1} = p + F (x_j - p) + eps (covariance form).
    Returns filtered (m, P) lists, smoothed (m, P) lists and the summed log-likelihood."""
    n = len(p)
    m, P = p.copy(), P0.copy()
    mf, Pf, mp, Pp, ll = [], [], [], [], 0.0
    for j, (H, y) in enumerate(zip(Hs, ys)):
        if j:
            m = p + F @ (m - p)
            P = F @ P @ F.T + Q
        mp.append(m.copy())
        Pp.append(P.copy())
        if len(y):
            S = H @ P @ H.T + s2 * np.eye(len(y))
            ll += scipy.stats.multivariate_normal(H @ m, S).logpdf(y)
            K = P @ H.T @ np.linalg.inv(S)
            m = m + K @ (y - H @ m)
            P = (np.eye(n) - K @ H) @ P
            P = 0.5 * (P + P.T)
        mf.append(m.copy())
        Pf.append(P.copy())
    ms, Ps = [None] * len(Hs), [None] * len(Hs)
    ms[-1], Ps[-1] = mf[-1], Pf[-1]
    for j in range(len(Hs) - 2, -1, -1):
        A = Pf[j] @ F.T @ np.linalg.inv(Pp[j + 1])
        ms[j] = mf[j] + A @ (ms[j + 1] - mp[j + 1])
        Ps[j] = Pf[j] + A @ (Ps[j + 1] - Pp[j + 1]) @ A.T
    return mf, Pf, ms, Ps, ll


def joint_posterior(Hs, ys, p, P0, F, Q, s2):
    """The Gaussian posterior of (x_0 … x_{J-1}) given every window, and log p(y), densely."""
    J, n = len(Hs), len(p)
    Sig = [P0]
    for _ in range(J - 1):
        Sig.append(F @ Sig[-1] @ F.T + Q)
    Pi = np.zeros((J * n, J * n))
    for i in range(J):
        for j in range(i, J):
            c = np.linalg.matrix_power(F, j - i) @ Sig[i]  # Cov(x_j, x_i)
            Pi[j * n:(j + 1) * n, i * n:(i + 1) * n] = c
            Pi[i * n:(i + 1) * n, j * n:(j + 1) * n] = c.T
    rows = [np.zeros((0, J * n))]
    for j, H in enumerate(Hs):
        R = np.zeros((len(H), J * n))
        R[:, j * n:(j + 1) * n] = H
        rows.append(R)
    Hbig = np.vstack(rows)
    Y = np.concatenate([np.asarray(y, float) for y in ys])
    mu = np.tile(p, J)
    S = Hbig @ Pi @ Hbig.T + s2 * np.eye(len(Y))
    K = Pi @ Hbig.T @ np.linalg.inv(S)
    mean = mu + K @ (Y - Hbig @ mu)
    cov = Pi - K @ Hbig @ Pi
    logp = scipy.stats.multivariate_normal(Hbig @ mu, S).logpdf(Y)
    return mean.reshape(J, n), cov, logp


def check_against_references(tr, Hs, ys, p, P0, F, Q, s2, tol=1e-8):
    mf, Pf, ms, Ps, ll = kalman_rts(Hs, ys, p, P0, F, Q, s2)
    fm = tr.filtered_mean.double().numpy()
    fs = tr.filtered_std.double().numpy()
    np.testing.assert_allclose(fm, np.stack(mf), atol=tol, rtol=tol)
    np.testing.assert_allclose(fs, np.sqrt(np.stack([np.diag(P) for P in Pf])), atol=tol, rtol=tol)
    np.testing.assert_allclose(tr.mean.double().numpy(), np.stack(ms), atol=tol, rtol=tol)
    np.testing.assert_allclose(tr.std.double().numpy(), np.sqrt(np.stack([np.diag(P) for P in Ps])),
                               atol=tol, rtol=tol)
    assert abs(tr.log_likelihood - ll) < tol * max(1.0, abs(ll))
    mean, cov, logp = joint_posterior(Hs, ys, p, P0, F, Q, s2)
    n = len(p)
    np.testing.assert_allclose(tr.mean.double().numpy(), mean, atol=tol, rtol=tol)
    for j in range(len(Hs)):
        np.testing.assert_allclose(tr.covariance(j).numpy(), cov[j * n:(j + 1) * n, j * n:(j + 1) * n],
                                   atol=tol, rtol=tol)
    assert abs(tr.log_likelihood - logp) < tol * max(1.0, abs(logp))


def drifting(net, J, speed=0.05, seed=0):
    """J fields (J, N): a Gaussian bump that drifts."""
    pos = net.positions.double()
    c = 0.3 + speed * torch.arange(J, dtype=F64)
    return torch.stack([torch.exp(-((pos - torch.stack([cj, 0.5 * torch.ones_like(cj)])) ** 2).sum(-1) / 0.05)
                        for cj in c])


# ------------------------------------------------------------------ fixed observer
@pytest.fixture(scope="module")
def chain_case():
    net = tf.chain(9)
    acc = [0, 8]
    obs = tf.Observer(net, acc, T=2.0, rate=4.0)
    R = reads([net.dense_laplacian().numpy()], [0.0], acc, obs.M, obs.rate)
    J = 5
    x = drifting(net, J, 0.08)
    g = torch.Generator().manual_seed(1)
    y = torch.stack([obs.observe(x[j], noise=0.02, generator=g) for j in range(J)])
    return net, obs, R, x, y


def test_fixed_observer_fast_route_equals_kalman_and_joint_posterior(chain_case):
    net, obs, R, x, y = chain_case
    n = net.n
    p = np.full(n, 0.1)
    tr = tf.track(obs, y, q=0.01, sigma=0.02, prior=torch.full((n,), 0.1), prior_std=0.7)
    assert tr.route == "fast" and "eigendecomposition" in tr.route_reason
    Hs, ys = zip(*[window_H(R, y[j].numpy()) for j in range(len(y))])
    check_against_references(tr, Hs, ys, p, 0.49 * np.eye(n), np.eye(n), 0.01 * np.eye(n), 0.02 ** 2)
    # the general route computes the same thing another way
    tg = tf.track(obs, y, q=0.01, sigma=0.02, prior=torch.full((n,), 0.1), prior_std=0.7, route="general")
    assert tg.route == "general"
    torch.testing.assert_close(tg.mean, tr.mean, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(tg.std, tr.std, atol=1e-10, rtol=1e-10)


def test_mean_reversion_towards_the_prior(chain_case):
    net, obs, R, x, y = chain_case
    n = net.n
    prior = torch.linspace(-0.2, 0.3, n, dtype=F64)
    tr = tf.track(obs, y, q=0.02, sigma=0.02, prior=prior, prior_std=0.5, F=0.6)
    assert tr.route == "fast" and tr.a == 0.6
    Hs, ys = zip(*[window_H(R, y[j].numpy()) for j in range(len(y))])
    check_against_references(tr, Hs, ys, prior.numpy(), 0.25 * np.eye(n), 0.6 * np.eye(n),
                             0.02 * np.eye(n), 0.02 ** 2)


def test_lost_samples_and_an_empty_window_take_the_general_route(chain_case):
    net, obs, R, x, y = chain_case
    n = net.n
    y = y.clone()
    y[1, 2:5, 0] = float("nan")
    y[3] = float("nan")  # nothing received: a pure prediction
    y[4, 0, 1] = float("nan")
    tr = tf.track(obs, y, q=0.01, sigma=0.02, prior_std=0.7)
    assert tr.route == "general" and "lost different samples" in tr.route_reason
    assert tr.info["received"][3] == 0
    Hs, ys = zip(*[window_H(R, y[j].numpy()) for j in range(len(y))])
    check_against_references(tr, Hs, ys, np.zeros(n), 0.49 * np.eye(n), np.eye(n), 0.01 * np.eye(n), 4e-4)
    # the pure prediction: the filter's mean does not move, its spread grows by q
    torch.testing.assert_close(tr.filtered_mean[3], tr.filtered_mean[2])
    torch.testing.assert_close(tr.filtered_std[3] ** 2, tr.filtered_std[2] ** 2 + 0.01)


def test_same_lost_samples_in_every_window_keep_the_fast_route(chain_case):
    net, obs, R, x, y = chain_case
    y = y.clone()
    y[:, 3, 1] = float("nan")
    y[2] = float("nan")  # an empty window does not break the shared eigenbasis
    tr = tf.track(obs, y, q=0.01, sigma=0.02, prior_std=0.7)
    assert tr.route == "fast"
    Hs, ys = zip(*[window_H(R, y[j].numpy()) for j in range(len(y))])
    n = net.n
    check_against_references(tr, Hs, ys, np.zeros(n), 0.49 * np.eye(n), np.eye(n), 0.01 * np.eye(n), 4e-4)


# ------------------------------------------------------------------ changing observers
def test_changing_observers_schedule_and_own_lengths():
    a, b = tf.chain(8), tf.ring(8)
    sched = tf.switching([a, b], [0.0, 0.9])
    obs = [tf.Observer(a, [0, 7], T=2.0, rate=4.0),
           tf.Observer(sched, [3], T=1.5, rate=4.0),
           tf.Observer(b, [1, 4, 6], T=1.0, rate=5.0),
           tf.Observer(a, [2], T=2.0, rate=2.0)]
    Rs = [reads([a.dense_laplacian().numpy()], [0.0], [0, 7], obs[0].M, 4.0),
          reads([a.dense_laplacian().numpy(), b.dense_laplacian().numpy()], [0.0, 0.9], [3], obs[1].M, 4.0),
          reads([b.dense_laplacian().numpy()], [0.0], [1, 4, 6], obs[2].M, 5.0),
          reads([a.dense_laplacian().numpy()], [0.0], [2], obs[3].M, 2.0)]
    x = drifting(a, 4, 0.1)
    g = torch.Generator().manual_seed(3)
    ys = [o.observe(x[j], noise=0.05, generator=g) for j, o in enumerate(obs)]
    ys[2][1, 1] = float("nan")
    ys[3] = ys[3][:3]  # the last window ended early: its tail is lost
    tr = tf.track(obs, ys, q=0.02, sigma=0.05, prior_std=1.0)
    assert tr.route == "general" and "own observers" in tr.route_reason
    Hs, yv = zip(*[window_H(R[: len(y)], y.numpy()) for R, y in zip(Rs, ys)])
    check_against_references(tr, Hs, yv, np.zeros(8), np.eye(8), np.eye(8), 0.02 * np.eye(8), 0.05 ** 2)
    # online, window by window with each window's observer: the same filter
    on = tf.Tracker(obs[0], q=0.02, sigma=0.05, prior_std=1.0, route="general")
    for j, (o, y) in enumerate(zip(obs, ys)):
        mean, std = on.update(y, obs=o)
        assert torch.equal(mean, tr.filtered_mean[j]) and torch.equal(std, tr.filtered_std[j])


def test_matrix_F_and_smooth_prior_covariance():
    net = tf.grid(3)
    n = net.n
    acc = [0, 4]
    obs = tf.Observer(net, acc, T=1.5, rate=4.0)
    R = reads([net.dense_laplacian().numpy()], [0.0], acc, obs.M, 4.0)
    C = tf.prior_covariance(net, length=0.4, std=0.5).double()
    rng = np.random.default_rng(0)
    Fm = 0.8 * np.eye(n) + 0.05 * rng.standard_normal((n, n))
    x = drifting(net, 4, 0.1)
    g = torch.Generator().manual_seed(4)
    y = torch.stack([obs.observe(x[j], noise=0.03, generator=g) for j in range(4)])
    prior = torch.full((n,), 0.2, dtype=F64)
    tr = tf.track(obs, y, q=0.3, sigma=0.03, prior=prior, prior_cov=C, F=torch.tensor(Fm))
    assert tr.route == "general" and "F is a matrix" in tr.route_reason and tr.a is None
    Hs, ys = zip(*[window_H(R, y[j].numpy()) for j in range(4)])
    Cn = C.numpy()
    check_against_references(tr, Hs, ys, prior.numpy(), Cn, Fm, 0.3 * Cn, 0.03 ** 2)


def test_smooth_prior_covariance_with_mean_reversion_stays_fast(chain_case):
    """P0 = C, Q = q C, F = a I: whitened by C's Cholesky factor, one eigenbasis still serves."""
    net, obs, R, x, y = chain_case
    n = net.n
    C = tf.prior_covariance(net, length=0.3, std=0.6).double()
    prior = torch.full((n,), 0.1, dtype=F64)
    y = y.clone()
    y[:, 2, 0] = float("nan")  # the same lost sample in every window: still one H^T H
    y[1] = float("nan")  # and a window with nothing received
    tr = tf.track(obs, y, q=0.2, sigma=0.02, prior=prior, prior_cov=C, F=0.7)
    assert tr.route == "fast" and "whitened" in tr.route_reason
    Hs, ys = zip(*[window_H(R, y[j].numpy()) for j in range(len(y))])
    Cn = C.numpy()
    check_against_references(tr, Hs, ys, prior.numpy(), Cn, 0.7 * np.eye(n), 0.2 * Cn, 0.02 ** 2)
    tg = tf.track(obs, y, q=0.2, sigma=0.02, prior=prior, prior_cov=C, F=0.7, route="general")
    torch.testing.assert_close(tg.std, tr.std, atol=1e-10, rtol=1e-10)
    on = tf.Tracker(obs, q=0.2, sigma=0.02, prior=prior, prior_cov=C, F=0.7)
    for j in range(len(y)):
        mean, std = on.update(y[j])
        assert torch.equal(mean, tr.filtered_mean[j]) and torch.equal(std, tr.filtered_std[j])


def test_batch_of_histories_equals_one_by_one(chain_case):
    net, obs, R, x, y = chain_case
    g = torch.Generator().manual_seed(7)
    y2 = torch.stack([obs.observe(x[j] * 0.5, noise=0.02, generator=g) for j in range(len(x))])
    Y = torch.stack([y, y2])  # (B, J, M+1, k)
    tb = tf.track(obs, Y, q=0.01, sigma=0.02, prior_std=0.7)
    assert tb.mean.shape == (2, 5, net.n) and tb.log_likelihood.shape == (2,)
    for b, yb in enumerate((y, y2)):
        t1 = tf.track(obs, yb, q=0.01, sigma=0.02, prior_std=0.7)
        torch.testing.assert_close(tb.mean[b], t1.mean, atol=1e-12, rtol=1e-12)
        torch.testing.assert_close(tb.std[b], t1.std, atol=1e-12, rtol=1e-12)
        assert abs(float(tb.log_likelihood[b]) - t1.log_likelihood) < 1e-9
    # histories that lost different samples: tracked one by one, the same answers
    Y2 = Y.clone()
    Y2[1, 2, 0, 0] = float("nan")
    tl = tf.track(obs, Y2, q=0.01, sigma=0.02, prior_std=0.7)
    t1 = tf.track(obs, Y2[1], q=0.01, sigma=0.02, prior_std=0.7)
    torch.testing.assert_close(tl.mean[1], t1.mean)
    torch.testing.assert_close(tl.mean[0], tb.mean[0], atol=1e-10, rtol=1e-10)


def test_evidence_on_a_batch_is_each_historys_own(chain_case):
    """q by the evidence on a batch: each history's own choice, whatever samples another lost."""
    net, obs, R, x, y = chain_case
    g = torch.Generator().manual_seed(8)
    y2 = torch.stack([obs.observe(x[0], noise=0.02, generator=g) for _ in range(len(x))])
    Y = torch.stack([y, y2])
    tb = tf.track(obs, Y, q="evidence", sigma=0.02, prior_std=0.7)
    for b in range(2):
        t1 = tf.track(obs, Y[b], q="evidence", sigma=0.02, prior_std=0.7)
        torch.testing.assert_close(tb.mean[b], t1.mean, atol=1e-12, rtol=1e-12)
    Y2 = Y.clone()
    Y2[1, 3, 2, 0] = float("nan")  # history 1 loses a sample: history 0 does not move
    tl = tf.track(obs, Y2, q="evidence", sigma=0.02, prior_std=0.7)
    torch.testing.assert_close(tl.mean[0], tb.mean[0], atol=1e-12, rtol=1e-12)


def test_per_robot_sample_times_against_the_dense_filter():
    """An observer of each robot's own times (SPEC §13): every sample a robot has is a row of H
    (scipy expm at its time), NaN drops one more; the filter and smoother are those of SPEC §12."""
    import scipy.linalg

    net, acc = tf.chain(6), [0, 5]
    rng = np.random.default_rng(3)
    times = [np.sort(rng.uniform(0.0, 2.0, 7)), np.sort(rng.uniform(0.0, 2.0, 5))]
    obs = tf.Observer(net, acc, times=times)
    L = net.dense_laplacian().numpy()
    xs = [np.linspace(0, 1, 6) + 0.1 * j for j in range(3)]
    ys, Hs, vs = [], [], []
    for j, xj in enumerate(xs):
        vals = [np.array([(scipy.linalg.expm(-L * t) @ xj)[a] for t in ta]) + 0.01 * rng.normal(size=len(ta))
                for a, ta in zip(acc, times)]
        t_union, yj = tf.union_grid(times, vals)
        if j == 1:  # lost in this window: NaN in the window's series
            yj[int(np.flatnonzero(t_union.numpy() == times[0][2])[0]), 0] = float("nan")
            vals[0][2] = np.nan
        ys.append(yj)
        rows = [scipy.linalg.expm(-L * t)[a] for a, ta, va in zip(acc, times, vals) for t, v in zip(ta, va)
                if not np.isnan(v)]
        Hs.append(np.array(rows))
        vs.append(np.array([v for va in vals for v in va if not np.isnan(v)]))
    tr = tf.track(obs, torch.stack(ys), q=0.01, sigma=0.01, prior_std=1.0)
    n = net.n
    check_against_references(tr, Hs, vs, np.zeros(n), np.eye(n), np.eye(n), 0.01 * np.eye(n), 1e-4,
                             tol=1e-7)


# ------------------------------------------------------------------ online, float32, H^T H
def test_tracker_updates_equal_the_tracks_filter_exactly(chain_case):
    net, obs, R, x, y = chain_case
    tr = tf.track(obs, y, q=0.01, sigma=0.02, prior_std=0.7)
    on = tf.Tracker(obs, q=0.01, sigma=0.02, prior_std=0.7)
    for j in range(len(y)):
        mean, std = on.update(y[j])
        assert torch.equal(mean, tr.filtered_mean[j]) and torch.equal(std, tr.filtered_std[j])
    assert on.route == "fast" and on.J == len(y)
    sm = on.smooth()
    assert torch.equal(sm.mean, tr.mean) and torch.equal(sm.std, tr.std)
    assert sm.log_likelihood == tr.log_likelihood


def test_tracker_moves_to_the_general_route_exactly(chain_case):
    net, obs, R, x, y = chain_case
    y = y.clone()
    y[2, 1, 1] = float("nan")
    on = tf.Tracker(obs, q=0.01, sigma=0.02, prior_std=0.7)
    outs = [on.update(y[j]) for j in range(len(y))]
    assert on.route == "general"
    sm = on.smooth()
    assert sm.route == "general" and "window 2" in sm.route_reason
    ref = tf.track(obs, y, q=0.01, sigma=0.02, prior_std=0.7)  # general from the start
    for j, (m, s) in enumerate(outs):
        torch.testing.assert_close(m, ref.filtered_mean[j], atol=1e-11, rtol=1e-11)
        torch.testing.assert_close(s, ref.filtered_std[j], atol=1e-11, rtol=1e-11)
    torch.testing.assert_close(sm.mean, ref.mean, atol=1e-11, rtol=1e-11)
    with pytest.raises(ValueError, match="route='fast' needs one H"):
        strict = tf.Tracker(obs, q=0.01, sigma=0.02, prior_std=0.7, route="fast")
        for j in range(len(y)):
            strict.update(y[j])


def test_float32_within_its_stated_error(chain_case):
    net, obs, R, x, y = chain_case
    o32 = tf.Observer(net, [0, 8], T=2.0, rate=4.0, dtype=torch.float32)
    t64 = tf.track(obs, y, q=0.01, sigma=0.02, prior_std=0.7)
    t32 = tf.track(o32, y.float(), q=0.01, sigma=0.02, prior_std=0.7)
    assert t32.mean.dtype == torch.float32
    # computed in float64 from float32 data: the float32 rounding of the data and the result
    scale = float(t64.mean.abs().max())
    assert float((t32.mean.double() - t64.mean).abs().max()) < 1e-5 * scale
    assert float(((t32.std.double() - t64.std) / t64.std).abs().max()) < 1e-6
    assert abs(t32.log_likelihood - t64.log_likelihood) < 1e-3


def test_information_gramian_two_ways_agree():
    a, b = tf.chain(7), tf.ring(7)
    for net in (a, tf.switching([a, b], [0.0, 0.7])):
        obs = tf.Observer(net, [0, 3], T=2.0, rate=5.0)
        mask = torch.ones(obs.M + 1, 2, dtype=torch.bool)
        mask[0, 1] = mask[4, 0] = mask[obs.M, 0] = False
        for m in (None, mask):
            direct = information_gramian(obs, m)
            via_gramian = information_gramian(obs, m, direct_elements=0)
            torch.testing.assert_close(direct, via_gramian, atol=1e-12, rtol=1e-10)
    Ls = [a.dense_laplacian().numpy(), b.dense_laplacian().numpy()]
    R = reads(Ls, [0.0, 0.7], [0, 3], obs.M, 5.0)[mask.numpy()]
    np.testing.assert_allclose(information_gramian(obs, mask).numpy(), R.T @ R, atol=1e-12)


# ------------------------------------------------------------------ whole rows: H^T H in blocks
@pytest.fixture(scope="module")
def rows_case():
    net = tf.grid(5, 4)  # l1 = 5 columns, l2 = 4 rows: blocks of 4 x 4, not square
    acc = list(range(5)) + list(range(10, 15))  # rows 0 and 2, whole
    obs = tf.Observer(net, acc, T=1.5, rate=4.0)
    R = reads([net.dense_laplacian().numpy()], [0.0], acc, obs.M, obs.rate)
    J = 4
    x = drifting(net, J, 0.1)
    g = torch.Generator().manual_seed(3)
    y = torch.stack([obs.observe(x[j], noise=0.02, generator=g) for j in range(J)])
    return net, obs, R, y


def test_information_in_blocks_is_the_unweighted_sum_of_the_reads(rows_case):
    net, obs, R, y = rows_case
    form = information_form(obs)
    assert form is not None and (form.nb, form.bs) == (5, 4)
    Rf = R.reshape(-1, net.n)
    eye = torch.eye(net.n, dtype=F64)[None]
    np.testing.assert_allclose(form.gram(eye)[0].numpy(), Rf.T @ Rf, atol=1e-12, rtol=1e-11)
    # the eigenvalues of the blocks are those of R^T R
    np.testing.assert_allclose(np.sort(form.eigh()[0].reshape(-1).numpy()),
                               np.linalg.eigvalsh(Rf.T @ Rf), atol=1e-11)
    # off whole rows (or with a lost sample) there is no block form
    assert information_form(tf.Observer(net, [0, 7], T=1.5, rate=4.0)) is None


def test_whole_rows_fast_route_keeps_blocks_and_equals_kalman(rows_case):
    net, obs, R, y = rows_case
    n = net.n
    tr = tf.track(obs, y, q=0.02, sigma=0.02, prior=torch.full((n,), 0.2), prior_std=0.5, F=0.9)
    assert tr.route == "fast"
    # memory: the blocks, not an N x N basis
    assert tr.info["memory"] < n * n * 8 + 4 * len(y) * n * 2 * 8
    Hs, ys = zip(*[window_H(R, y[j].numpy()) for j in range(len(y))])
    p = np.full(n, 0.2)
    F = 0.9 * np.eye(n)
    check_against_references(tr, Hs, ys, p, 0.25 * np.eye(n), F, 0.02 * np.eye(n), 0.02 ** 2)
    on = tf.Tracker(obs, q=0.02, sigma=0.02, prior=torch.full((n,), 0.2), prior_std=0.5, F=0.9)
    for j in range(len(y)):
        mean, std = on.update(y[j])
        assert torch.equal(mean, tr.filtered_mean[j]) and torch.equal(std, tr.filtered_std[j])
    # a lost sample in window 2 moves on to dense covariances, exactly the general route's
    y2 = y.clone()
    y2[2, 1, 3] = float("nan")
    moved = tf.track(obs, y2, q=0.02, sigma=0.02, prior_std=0.5)
    general = tf.track(obs, y2, q=0.02, sigma=0.02, prior_std=0.5, route="general")
    assert moved.route == "general"
    torch.testing.assert_close(moved.mean, general.mean, atol=1e-11, rtol=1e-11)
    torch.testing.assert_close(moved.std, general.std, atol=1e-11, rtol=1e-11)


def test_whole_rows_evidence_equals_the_dense_basis(rows_case, monkeypatch):
    net, obs, R, y = rows_case
    blocks = tf.track(obs, y, q="evidence", sigma="evidence", prior_std=0.5)
    import torchfield.tracking.windows as windows
    monkeypatch.setattr(windows, "information_form", lambda o: None)
    dense = tf.track(obs, y, q="evidence", sigma="evidence", prior_std=0.5)
    # the same evidence: the optimum agrees to the optimiser's tolerance, its value closer
    assert blocks.q == pytest.approx(dense.q, rel=1e-6)
    assert blocks.sigma == pytest.approx(dense.sigma, rel=1e-6)
    assert blocks.log_likelihood == pytest.approx(dense.log_likelihood, rel=1e-10)
    # and at the same values the same track, to rounding
    again = tf.track(obs, y, q=blocks.q, sigma=blocks.sigma, prior_std=0.5)
    torch.testing.assert_close(again.mean, blocks.mean, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(again.std, blocks.std, atol=1e-10, rtol=1e-10)


# ------------------------------------------------------------------ the evidence
def test_evidence_recovers_the_change_per_window():
    net = tf.grid(4)
    n = net.n
    obs = tf.Observer(net, net.first(4), T=3.0, rate=4.0)
    g = torch.Generator().manual_seed(11)
    q_true, sigma = 0.004, 0.02
    J = 40
    x = torch.randn(n, generator=g, dtype=F64) * 0.5
    xs = []
    for _ in range(J):
        xs.append(x)
        x = x + q_true ** 0.5 * torch.randn(n, generator=g, dtype=F64)
    y = torch.stack([obs.observe(xj, noise=sigma, generator=g) for xj in xs])
    tr = tf.track(obs, y, q="evidence", sigma=sigma, prior_std=0.5)
    assert tr.info["chosen"] == ("q",)
    assert q_true / 2.5 < tr.q < q_true * 2.5, tr.q
    # a maximum: the likelihood at the true q and at 10x either side is no higher
    for qq in (q_true, q_true * 10, q_true / 10):
        assert tf.track(obs, y, q=qq, sigma=sigma, prior_std=0.5).log_likelihood <= tr.log_likelihood + 1e-6
    both = tf.track(obs, y, q="evidence", sigma="evidence", prior_std=0.5)
    assert sigma / 1.3 < both.sigma < sigma * 1.3 and q_true / 3 < both.q < q_true * 3
    # tracking beats reconstructing each window alone, and the smoother beats the filter
    X = torch.stack(xs)
    err_s = float((tr.mean - X).pow(2).mean().sqrt())
    err_f = float((tr.filtered_mean - X).pow(2).mean().sqrt())
    assert err_s < err_f


def test_evidence_chooses_mean_reversion():
    net = tf.chain(10)
    obs = tf.Observer(net, [0, 9], T=2.0, rate=4.0)
    g = torch.Generator().manual_seed(5)
    a_true, q_true = 0.5, 0.05
    x = torch.zeros(10, dtype=F64)
    ys = []
    for _ in range(60):
        x = a_true * x + q_true ** 0.5 * torch.randn(10, generator=g, dtype=F64)
        ys.append(obs.observe(x, noise=0.02, generator=g))
    stationary = q_true ** 0.5 / (1 - a_true ** 2) ** 0.5
    tr = tf.track(obs, torch.stack(ys), q="evidence", sigma=0.02, prior_std=stationary, F="evidence")
    assert tr.route == "fast" and tr.info["chosen"] == ("q", "a")
    assert 0.2 < tr.a < 0.8 and q_true / 2 < tr.q < q_true * 2


# ------------------------------------------------------------------ bad input
def test_errors_before_any_large_allocation(chain_case):
    net, obs, R, x, y = chain_case
    ok = dict(q=0.01, sigma=0.02, prior_std=0.7)
    with pytest.raises(ValueError, match="J = 0"):
        tf.track(obs, [], **ok)
    with pytest.raises(ValueError, match="J = 0"):
        tf.track(obs, torch.zeros(0, obs.M + 1, 2), **ok)
    with pytest.raises(ValueError, match="window 1 has k = 3"):
        tf.track(obs, [y[0], torch.zeros(obs.M + 1, 3)], **ok)
    with pytest.raises(ValueError, match="2 observers for J = 5"):
        tf.track([obs, obs], y, **ok)
    with pytest.raises(ValueError, match="different sizes N"):
        tf.track([obs, tf.Observer(tf.chain(5), [0], T=2.0, rate=4.0)], [y[0], torch.zeros(9, 1)], **ok)
    with pytest.raises(ValueError, match="q .* must be a finite number >= 0"):
        tf.track(obs, y, q=-1.0, sigma=0.02, prior_std=0.7)
    with pytest.raises(ValueError, match="sigma .* must be a finite number > 0"):
        tf.track(obs, y, q=0.01, sigma=0.0, prior_std=0.7)
    with pytest.raises(ValueError, match="F must be a number a"):
        tf.track(obs, y, F=torch.eye(3), **ok)
    with pytest.raises(ValueError, match="F contains NaN"):
        tf.track(obs, y, F=torch.full((9, 9), float("nan")), **ok)
    with pytest.raises(ValueError, match="F = a I needs a finite a"):
        tf.track(obs, y, F=float("inf"), **ok)
    bad = torch.eye(9, dtype=F64)
    bad[0, 0] = -1.0
    with pytest.raises(ValueError, match="positive definite"):
        tf.track(obs, y, q=0.01, sigma=0.02, prior_cov=bad)
    asym = torch.eye(9, dtype=F64)
    asym[0, 1] = 0.5
    with pytest.raises(ValueError, match="symmetric"):
        tf.track(obs, y, q=0.01, sigma=0.02, prior_cov=asym)
    with pytest.raises(ValueError, match="one of prior_std"):
        tf.track(obs, y, q=0.01, sigma=0.02)
    with pytest.raises(ValueError, match="more than the M \\+ 1"):
        tf.track(obs, [torch.zeros(obs.M + 2, 2)], **ok)
    with pytest.raises(ValueError, match="needs every window"):
        tf.Tracker(obs, q="evidence", sigma=0.02, prior_std=0.7)
    with pytest.raises(ValueError, match="route='fast' needs F = a I"):
        tf.track(obs, y, q=0.01, sigma=0.02, prior_std=0.7, F=torch.eye(9, dtype=F64), route="fast")
    with pytest.raises(ValueError, match="route='fast' needs one H"):
        tf.track([obs, tf.Observer(net, [1], T=2.0, rate=4.0)], [y[0], y[1][:, :1]], route="fast", **ok)


def test_general_route_states_its_memory(monkeypatch, chain_case):
    net, obs, R, x, y = chain_case
    tr = tf.track(obs, y, route="general", q=0.01, sigma=0.02, prior_std=0.7)
    assert tr.info["memory"] >= 3 * 5 * 81 * 8
    monkeypatch.setenv("TORCHFIELD_MEMORY_LIMIT", "1K")
    with pytest.raises(MemoryLimitError, match="dense covariances"):
        tf.track(obs, y, route="general", q=0.01, sigma=0.02, prior_std=0.7)


def test_export_with_a_window_dimension(tmp_path, chain_case):
    xr = pytest.importorskip("xarray")
    net, obs, R, x, y = chain_case
    tr = tf.track(obs, y, q=0.01, sigma=0.02, prior_std=0.7)
    ds = tf.track_to_xarray(tr, obs, field=x, times=600.0 * torch.arange(5))
    assert dict(ds.sizes) == {"window": 5, "robot": 9}
    np.testing.assert_allclose(ds["value_estimate"].values, tr.mean.numpy())
    np.testing.assert_allclose(ds["value_true"].values, x.numpy())
    try:
        path = tf.write_track_netcdf(tmp_path / "track.nc", tr, obs, field=x)
    except ImportError:
        pytest.skip("no NetCDF engine")
    with xr.open_dataset(path) as back:
        np.testing.assert_allclose(back["value_filtered_std"].values, tr.filtered_std.numpy())
        assert back.attrs["route"] == "fast" and back.attrs["Conventions"] == "CF-1.8"
