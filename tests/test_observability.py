"""Observability and noise robustness (SPEC §4, §5), checked against independent numpy/scipy.

The references build Laplacians from scratch (tridiagonal paths, Kronecker sums for grids) and
diagonalise them with numpy/scipy, so none of them shares code with torchfield.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchfield as tf
from torchfield.analysis import energy_figure, metrics_vs_error_figure, trace_bounds_figure
from torchfield.observability import (
    gramian,
    gramian_diagonal,
    gramian_trace,
    laplacian_energy,
    observability_metrics,
    trace_bounds,
)

REL = 1e-10


# ----------------------------------------------------------------- independent references
def path_laplacian(n):
    L = np.zeros((n, n))
    i = np.arange(n - 1)
    L[i, i + 1] = L[i + 1, i] = -1.0
    L[np.diag_indices(n)] = -L.sum(1)
    return L


def grid_laplacian(l1, l2):
    """Kronecker sum, row-major robot r*l1 + c (SPEC §1)."""
    return np.kron(np.eye(l2), path_laplacian(l1)) + np.kron(path_laplacian(l2), np.eye(l1))


def reference_laplacian(net):
    if net.kind == "chain":
        return path_laplacian(net.n)
    if net.kind == "grid":
        return grid_laplacian(*net.shape)
    L = np.zeros((net.n, net.n))
    for (i, j), w in zip(net.edges.numpy(), net.weights.numpy()):
        L[i, j] = L[j, i] = -w
    L[np.diag_indices(net.n)] = -L.sum(1)
    return L


def c_of(w, T):
    """int_0^T exp(-2 w t) dt in numpy (w may carry ~1e-16 rounding around the zero mode)."""
    w = np.asarray(w, float)
    safe = np.where(w == 0, 1.0, w)
    return np.where(w == 0, T, -np.expm1(-2 * safe * T) / (2 * safe))


def dense_diagonal(L, T):
    w, V = np.linalg.eigh(L)
    return (V**2) @ c_of(w, T)


def quad_gramian(L, acc, T):
    """W_O(0, T) by adaptive quadrature of expm(-L t) C^T C expm(-L t)."""
    def f(t):
        E = scipy.linalg.expm(-L * t)[acc]
        return E.T @ E

    W, _ = scipy.integrate.quad_vec(f, 0.0, T, epsabs=1e-14, epsrel=1e-13, limit=2000)
    return W


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# --------------------------------------------------------------------- exact trace, fast
DENSE_NETS = [tf.chain(2), tf.chain(3), tf.chain(17), tf.chain(400), tf.grid(1, 30), tf.grid(30, 1),
              tf.grid(2, 1), tf.grid(10), tf.grid(7, 13), tf.grid(20, 31), tf.ring(12), tf.torus(5, 7),
              tf.random_geometric(40, 0.3, seed=3)]


@pytest.mark.parametrize("net", DENSE_NETS, ids=lambda n: n.name)
def test_fast_diagonal_matches_dense_eigh(net):
    w, V = np.linalg.eigh(reference_laplacian(net))
    for T in (0.3, 50.0):
        d_ref = (V**2) @ c_of(w, T)
        assert rel(gramian_diagonal(net, T).numpy(), d_ref) < REL
        k = max(1, net.n // 3)
        for acc in (net.first(k), net.random(k, seed=1)):
            ref = d_ref[acc.numpy()].sum()
            assert abs(float(gramian_trace(net, acc, T)) - ref) < REL * ref


@pytest.mark.parametrize("shape", [(2500,), (50, 50), (25, 100)])
def test_fast_trace_at_n2500_matches_separable_eigh(shape):
    """N = 2500 against scipy eigh of the 1-D factors (the lattice eigenbasis is a Kronecker product)."""
    T = 50.0
    if len(shape) == 1:
        n = shape[0]
        w, V = scipy.linalg.eigh_tridiagonal(np.r_[1.0, np.full(n - 2, 2.0), 1.0], -np.ones(n - 1))
        d_ref = (V**2) @ c_of(w, T)
        net = tf.chain(n)
    else:
        l1, l2 = shape
        w1, V1 = np.linalg.eigh(path_laplacian(l1))
        w2, V2 = np.linalg.eigh(path_laplacian(l2))
        C = c_of(w2[:, None] + w1[None, :], T)  # (b, a)
        d_ref = ((V2**2) @ C @ (V1**2).T).reshape(-1)
        net = tf.grid(l1, l2)
    for acc in (net.first(750), net.random(750, seed=7), net.random(1, seed=2)):
        ref = d_ref[acc.numpy()].sum()
        assert abs(float(gramian_trace(net, acc, T)) - ref) < REL * ref


@pytest.mark.slow
@pytest.mark.parametrize("net", [tf.chain(2500), tf.grid(50, 50), tf.grid(25, 100)], ids=lambda n: n.name)
def test_fast_trace_at_n2500_matches_full_dense_eigh(net):
    d_ref = dense_diagonal(reference_laplacian(net), 50.0)
    for acc in (net.first(750), net.random(750, seed=7)):
        ref = d_ref[acc.numpy()].sum()
        assert abs(float(gramian_trace(net, acc, 50.0)) - ref) < REL * ref


def test_fast_trace_at_a_million_robots_matches_direct_sum():
    """No eigenvectors formed at N = 1e6; rows checked by the plain O(N) sum over modes."""
    T, n = 50.0, 10**6
    net = tf.chain(n)
    j = np.arange(n)
    c = c_of(4 * np.sin(np.pi * j / (2 * n)) ** 2, T)
    s2 = np.where(j == 0, 1.0 / n, 2.0 / n)
    d = gramian_diagonal(net, T).numpy()
    for i in (0, 1, n // 3, n - 1):
        ref = np.sum(s2 * np.cos(np.pi * j * (i + 0.5) / n) ** 2 * c)
        assert abs(d[i] - ref) < REL * ref
    assert abs(d.sum() - c.sum()) < REL * c.sum()  # all robots read: tr M = sum c


def test_trace_batch_of_accessible_sets():
    net = tf.grid(6, 4)
    d_ref = dense_diagonal(grid_laplacian(6, 4), 10.0)
    sets = torch.stack([net.first(5), net.random(5, seed=1), net.random(5, seed=2)])
    got = gramian_trace(net, sets, 10.0)
    assert got.shape == (3,)
    np.testing.assert_allclose(got.numpy(), d_ref[sets.numpy()].sum(1), rtol=REL)
    mask = torch.zeros(net.n, dtype=torch.bool)
    mask[[0, 7, 23]] = True
    assert abs(float(gramian_trace(net, mask, 10.0)) - d_ref[[0, 7, 23]].sum()) < REL * d_ref.sum()


# ------------------------------------------------------------------------------ Theorem 1
@pytest.mark.parametrize("net", [tf.chain(30), tf.grid(6, 5), tf.grid(8), tf.ring(10),
                                 tf.random_geometric(25, 0.35, seed=1)], ids=lambda n: n.name)
def test_bounds_match_numpy_spectrum(net):
    T = 7.0
    c = np.sort(c_of(np.linalg.eigvalsh(reference_laplacian(net)), T))
    ks = np.arange(1, net.n + 1)
    lower, upper = trace_bounds(net, ks.tolist(), T)
    np.testing.assert_allclose(lower.numpy(), np.cumsum(c)[ks - 1], rtol=1e-12)
    np.testing.assert_allclose(upper.numpy(), np.cumsum(c[::-1])[ks - 1], rtol=1e-12)
    lo, up = trace_bounds(net, 3, T)
    assert lo.shape == () and up.shape == ()
    assert float(lo) == pytest.approx(c[:3].sum(), rel=1e-12)


# Equality holds at k = N (and can for degenerate spectra): allow float64 rounding, no more.
ROUND = 1e-12


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), kind=st.sampled_from(["chain", "grid"]),
       T=st.floats(min_value=1e-3, max_value=500.0))
def test_bounds_enclose_exact_trace(data, kind, T):
    if kind == "chain":
        net = tf.chain(data.draw(st.integers(2, 300), label="n"))
    else:
        l1 = data.draw(st.integers(1, 25), label="l1")
        l2 = data.draw(st.integers(2 if l1 == 1 else 1, 25), label="l2")
        net = tf.grid(l1, l2)
    k = data.draw(st.integers(1, net.n), label="k")
    if data.draw(st.booleans(), label="random set"):
        acc = data.draw(st.lists(st.integers(0, net.n - 1), min_size=k, max_size=k, unique=True), label="acc")
    else:
        acc = list(range(k))
    exact = float(gramian_trace(net, acc, T))
    lower, upper = (float(b) for b in trace_bounds(net, k, T))
    assert lower <= exact * (1 + ROUND)
    assert exact <= upper * (1 + ROUND)
    assert lower <= upper * (1 + ROUND)


# --------------------------------------------------------------------------- bad input
def test_clear_errors():
    net = tf.chain(10)
    for k in (0, 11, [1, 11], [-1]):
        with pytest.raises(ValueError, match="1 <= k <= N=10"):
            trace_bounds(net, k, 5.0)
    with pytest.raises(TypeError, match="integer"):
        trace_bounds(net, 2.5, 5.0)
    with pytest.raises(ValueError, match="empty"):
        trace_bounds(net, [], 5.0)
    for T in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="horizon T"):
            trace_bounds(net, 3, T)
        with pytest.raises(ValueError, match="horizon T"):
            gramian_trace(net, [0, 1], T)
    with pytest.raises(ValueError, match="empty"):
        gramian_trace(net, [], 5.0)
    with pytest.raises(ValueError, match="out of range"):
        gramian_trace(net, [3, 10], 5.0)
    with pytest.raises(ValueError, match="duplicate"):
        gramian_trace(net, [3, 3], 5.0)
    with pytest.raises(TypeError, match="Network"):
        laplacian_energy(np.eye(3))


# --------------------------------------------------------------------- Laplacian energy
def lyapunov_energy(L):
    """H2^2 on the subspace orthogonal to 1: A P + P A^T + I = 0 with A = -U^T L U."""
    n = len(L)
    Q, _ = np.linalg.qr(np.c_[np.ones(n), np.eye(n)[:, : n - 1]])
    U = Q[:, 1:]
    P = scipy.linalg.solve_continuous_lyapunov(-U.T @ L @ U, -np.eye(n - 1))
    return np.trace(P)


@pytest.mark.parametrize("n", [2, 3, 10, 57, 300])
def test_chain_energy_closed_form(n):
    w = np.linalg.eigvalsh(path_laplacian(n))[1:]
    assert laplacian_energy(tf.chain(n)) == pytest.approx((n * n - 1) / 12, rel=1e-15)
    assert laplacian_energy(tf.chain(n)) == pytest.approx(np.sum(0.5 / w), rel=1e-11)


@pytest.mark.parametrize("net", [tf.chain(12), tf.grid(4, 3), tf.grid(9), tf.ring(11), tf.torus(4, 6),
                                 tf.random_geometric(30, 0.35, seed=2)], ids=lambda n: n.name)
def test_energy_matches_lyapunov(net):
    assert laplacian_energy(net) == pytest.approx(lyapunov_energy(reference_laplacian(net)), rel=1e-9)


def test_energy_grows_with_n_and_grid_beats_chain():
    sides = [2, 3, 4, 6, 10, 20, 40]
    hc = [laplacian_energy(tf.chain(s * s)) for s in sides]
    hg = [laplacian_energy(tf.grid(s)) for s in sides]
    assert all(np.diff(hc) > 0) and all(np.diff(hg) > 0)
    assert all(g < c for g, c in zip(hg, hc))
    # grid energy at N = 100 against numpy's spectrum of the Kronecker-sum Laplacian
    assert hg[4] == pytest.approx(np.sum(0.5 / np.linalg.eigvalsh(grid_laplacian(10, 10))[1:]), rel=1e-11)


def test_disconnected_energy_raises():
    two_pieces = tf.from_edges([(0, 1), (1, 2), (3, 4)], 5)
    with pytest.raises(ValueError, match="disconnected.*2 components"):
        laplacian_energy(two_pieces)


# ---------------------------------------------------------------------- dense Gramians
@pytest.mark.parametrize("net,acc,T", [(tf.chain(6), [0, 1], 50.0), (tf.grid(4, 3), [0, 5, 11], 50.0),
                                       (tf.random_geometric(10, 0.5, seed=4), [2, 3], 3.0)],
                         ids=["chain", "grid", "rgg"])
def test_continuous_gramian_matches_quadrature(net, acc, T):
    L = reference_laplacian(net)
    W = gramian(tf.Observer(net, acc, T=T)).numpy()
    assert rel(W, quad_gramian(L, acc, T)) < 1e-10
    assert np.allclose(W, W.T, rtol=0, atol=0)


def test_continuous_gramian_matches_van_loan():
    """Van Loan: expm([[L, C^T C], [0, -L]] T) holds W_O(0, T) in its blocks."""
    net, acc, T = tf.grid(3, 4), [1, 6], 1.5
    L = grid_laplacian(3, 4)
    n = len(L)
    Q = np.zeros((n, n))
    Q[acc, acc] = 1.0
    F = scipy.linalg.expm(np.block([[L, Q], [np.zeros((n, n)), -L]]) * T)
    W_ref = F[n:, n:].T @ F[:n, n:]
    assert rel(gramian(tf.Observer(net, acc, T=T)).numpy(), W_ref) < 1e-11


def test_trace_of_dense_gramian_is_the_fast_trace():
    net, acc = tf.grid(7, 5), tf.grid(7, 5).random(9, seed=3)
    W = gramian(tf.Observer(net, acc, T=20.0))
    ref = dense_diagonal(grid_laplacian(7, 5), 20.0)[acc.numpy()].sum()
    assert abs(float(torch.trace(W)) - ref) < REL * ref


def test_sampled_gramian_and_its_convergence_to_continuous():
    net, acc, T = tf.chain(8), [0, 1, 2], 10.0
    L = path_laplacian(8)
    G10 = gramian(tf.Observer(net, acc, T=T, rate=10.0), sampled=True).numpy()
    E = scipy.linalg.expm(-L / 10.0)
    G_ref, S = np.zeros_like(L), np.eye(8)
    for m in range(101):
        w = 0.05 if m in (0, 100) else 0.1
        G_ref += w * S[acc].T @ S[acc]
        S = E @ S
    assert rel(G10, G_ref) < 1e-11
    # Trapezoid rule: G - W_O = O(1/rate^2); halving the step quarters the error.
    W = quad_gramian(L, acc, T)
    errs = [np.abs(gramian(tf.Observer(net, acc, T=T, rate=r), sampled=True).numpy() - W).max()
            for r in (40.0, 80.0)]
    assert 3.9 < errs[0] / errs[1] < 4.1


def test_batched_gramian_matches_single():
    nets = [tf.chain(16), tf.grid(4)]
    Wb = gramian(tf.Observer(nets, [0, 1, 2], T=5.0))
    assert Wb.shape == (2, 16, 16)
    for g, net in enumerate(nets):
        assert rel(Wb[g].numpy(), quad_gramian(reference_laplacian(net), [0, 1, 2], 5.0)) < 1e-10


# ----------------------------------------------------------------------------- metrics
def test_metrics_against_numpy():
    net, acc, lam = tf.grid(4, 3), [0, 1, 2, 3, 4, 5], 1e-6
    obs = tf.Observer(net, acc, T=5.0, rate=10.0)
    m = observability_metrics(obs, lam)
    L = grid_laplacian(4, 3)
    eW = np.linalg.eigvalsh(quad_gramian(L, acc, 5.0))
    E = scipy.linalg.expm(-L / 10.0)
    G, S = np.zeros_like(L), np.eye(12)
    for i in range(51):
        G += (0.05 if i in (0, 50) else 0.1) * S[acc].T @ S[acc]
        S = E @ S
    eG = np.linalg.eigvalsh(G)
    assert m["W_trace"] == pytest.approx(eW.sum(), rel=1e-10)
    assert m["W_lambda_max"] == pytest.approx(eW[-1], rel=1e-10)
    assert m["W_rank"] == np.linalg.matrix_rank(quad_gramian(L, acc, 5.0))
    assert m["G_lambda_min"] == pytest.approx(eG[0] + lam, rel=1e-8)
    assert m["G_cond"] == pytest.approx((eG[-1] + lam) / (eG[0] + lam), rel=1e-6)
    assert m["G_logdet"] == pytest.approx(np.sum(np.log(eG + lam)), rel=1e-9)
    assert m["G_effective_rank"] == int((eG > lam).sum())
    assert m["G_resolved"] and m["G_rank"] == 12
    lam2 = 1.2 * eG[5]  # an eigenvalue of G in (lam2 / 2, lam2): the count must exclude it
    assert observability_metrics(obs, lam2)["G_effective_rank"] == int((eG > lam2).sum())


def test_w_o_of_the_paper_grid_is_beyond_float64():
    """The 10x10 grid with k = 30: W_O's small eigenvalues sit below the rounding floor."""
    obs = tf.Observer(tf.grid(10), tf.grid(10).first(30))
    m = observability_metrics(obs, 1e-6)
    assert not m["W_resolved"] and m["W_cond"] > 1e15
    assert m["W_rank"] < 100
    from conftest import dense_gramian

    eG = np.linalg.eigvalsh(dense_gramian(tf.grid(10).dense_laplacian().numpy(), np.arange(30), 50.0, 10.0))
    assert m["G_resolved"] and m["G_cond"] == pytest.approx((eG[-1] + 1e-6) / (max(eG[0], 0) + 1e-6), rel=1e-6)
    mb = observability_metrics(tf.Observer([tf.chain(100), tf.grid(10)], tf.grid(10).first(30)), 1e-6)
    assert mb["G_logdet"][1] == pytest.approx(m["G_logdet"], rel=1e-12)
    assert mb["W_trace"][0] > mb["W_trace"][1]


# ----------------------------------------------------------------------------- figures
def _strict_json(path):
    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    with open(path) as f:
        return json.load(f, parse_constant=no_constants)


def _is_png(path):
    with open(path, "rb") as f:
        return f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_trace_bounds_figure_files(tmp_path):
    out = trace_bounds_figure(tmp_path, n=100, ratios=[0.1, 0.3, 1.0], T=50.0)
    assert _is_png(out["files"]["png"])
    data = _strict_json(out["files"]["json"])
    assert data["k"] == [10, 30, 100]
    lines = Path(out["files"]["csv"]).read_text().strip().splitlines()
    assert len(lines) == 4 and lines[0].startswith("ratio,k,chain_lower")
    for name, L in (("chain", path_laplacian(100)), ("grid", grid_laplacian(10, 10))):
        d = dense_diagonal(L, 50.0)
        np.testing.assert_allclose(data[name]["exact"], [d[:k].sum() for k in (10, 30, 100)], rtol=REL)
        for lo, ex, up in zip(data[name]["lower"], data[name]["exact"], data[name]["upper"]):
            assert lo <= ex * (1 + ROUND) and ex <= up * (1 + ROUND)
    assert all(c > g for c, g in zip(data["chain"]["exact"], data["grid"]["exact"]))


def test_energy_figure_files(tmp_path):
    out = energy_figure(tmp_path, sizes=[100, 4, 400])
    data = _strict_json(out["files"]["json"])
    assert data["n"] == [4, 100, 400] and _is_png(out["files"]["png"])
    assert data["chain"] == pytest.approx([(n * n - 1) / 12 for n in (4, 100, 400)], rel=1e-15)
    assert data["grid"][1] == pytest.approx(np.sum(0.5 / np.linalg.eigvalsh(grid_laplacian(10, 10))[1:]), rel=1e-11)
    assert all(g < c for g, c in zip(data["grid"], data["chain"]))
    with pytest.raises(ValueError, match="perfect square"):
        energy_figure(tmp_path, sizes=[10])


def test_metrics_vs_error_figure_files(tmp_path):
    threads = torch.get_num_threads()
    out = metrics_vs_error_figure(tmp_path, n=100, ratios=[0.3, 0.6])
    assert torch.get_num_threads() == threads  # its one-thread section restores the setting
    data = _strict_json(out["files"]["json"])
    assert _is_png(out["files"]["png"]) and data["k"] == [30, 60]
    c, g = data["chain"], data["grid"]
    # the paper's point, and this figure's: the larger trace, the far worse reconstruction
    assert c["W_trace"][0] > 2 * g["W_trace"][0] and c["error"][0] > 10 * g["error"][0]
    d = dense_diagonal(path_laplacian(100), 50.0)
    assert c["W_trace"][0] == pytest.approx(d[:30].sum(), rel=1e-9)
    assert all(e_small > e_big for e_small, e_big in zip(c["error"], c["error"][1:]))
    assert len(Path(out["files"]["csv"]).read_text().strip().splitlines()) == 1 + 2 * 2


@pytest.mark.parametrize("net", [tf.chain(300), tf.grid(20, 31), tf.grid(3, 100)], ids=lambda n: n.name)
def test_blocked_paths_match_dense(net, monkeypatch):
    """The block loops that keep N = 1e8 in memory, exercised at small N with tiny blocks."""
    import torchfield.observability as obsmod

    monkeypatch.setattr(obsmod, "_BLOCK", 64)
    L = reference_laplacian(net)
    assert rel(gramian_diagonal(net, 50.0).numpy(), dense_diagonal(L, 50.0)) < REL
    c = np.sort(c_of(np.linalg.eigvalsh(L), 50.0))
    lower, upper = trace_bounds(net, [1, 7, net.n], 50.0)
    np.testing.assert_allclose(lower.numpy(), np.cumsum(c)[[0, 6, net.n - 1]], rtol=1e-12)
    np.testing.assert_allclose(upper.numpy(), np.cumsum(c[::-1])[[0, 6, net.n - 1]], rtol=1e-12)


def test_metrics_count_the_unobservable_robots():
    net = tf.from_edges([(0, 1), (1, 2), (3, 4)], 5)
    m = observability_metrics(tf.Observer(net, [0], T=2.0), 1e-3)
    assert m["unobservable"] == 2 and m["W_lambda_min"] <= 1e-12
    assert observability_metrics(tf.Observer(tf.grid(3), [0], T=2.0), 1e-3)["unobservable"] == 0


def test_a_sensor_received_only_at_t0_reads_itself_alone():
    # the links have not acted at t = 0: robot 0's lone first sample says nothing of 1 and 2
    # (G = w_0 e_0 e_0^T exactly), while one later sample reaches its whole component
    net = tf.from_edges([(0, 1), (1, 2)], 3)
    only_first = torch.zeros(21, 1, dtype=torch.bool)
    only_first[0] = True
    obs = tf.Observer(net, [0], T=2.0, rate=10.0, mask=only_first)
    assert tf.unobservable_robots(obs).tolist() == [[False, True, True]]
    G = gramian(obs, sampled=True).numpy()  # zero off robot 0 to rounding (a closed form less terms)
    assert G[0, 0] == pytest.approx(0.05) and np.abs(G - np.diag([G[0, 0], 0, 0])).max() <= 1e-15
    with pytest.raises(ValueError, match="no accessible"):
        tf.reconstruct(obs, obs.observe(torch.ones(3, dtype=torch.float64)), lam=1e-3)
    second = only_first.clone()
    second[1] = True
    assert not tf.unobservable_robots(tf.Observer(net, [0], T=2.0, rate=10.0, mask=second)).any()
