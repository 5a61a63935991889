"""The rank-r Gramian (torchfield.normal.lowrank): its bound holds against dense numpy."""

import numpy as np
import pytest
import torch
from conftest import dense_gramian

import torchfield as tf
from torchfield.normal.lowrank import LowRankGram, std_factor

F64 = torch.float64
T, RATE = 20.0, 10.0
CASES = {
    "grid-kernel": (lambda: tf.grid(8), [0, 9, 30, 47, 63], "spectral", "kernel"),
    "chain-kernel": (lambda: tf.chain(40), [0, 21], "spectral", "kernel"),
    "rgg-sweep": (lambda: tf.random_geometric(30, 0.35, seed=2), [0, 7, 19], "chebyshev", "sweep"),
}


def _setup(name):
    make, acc, prop, form = CASES[name]
    net = make()
    obs = tf.Observer(net, acc, T=T, rate=RATE, propagator=prop)
    G = dense_gramian(net.dense_laplacian().numpy(), np.asarray(acc), T, RATE)
    return net, obs, G, LowRankGram(obs.normal_equations(0.0, form), block=4)


@pytest.mark.parametrize("name", sorted(CASES))
def test_gap_bounds_the_distance_to_g_and_falls_with_rank(name):
    net, _obs, G, lr = _setup(name)
    gaps = []
    for target in (1e-2, 1e-5, 1e-8):
        lr.grow(target)
        V, th = lr.V[0].numpy(), lr.theta[0].numpy()
        np.testing.assert_allclose(V @ V.T, np.eye(lr.rank), atol=1e-12)
        true = np.linalg.norm(G - V.T @ np.diag(th) @ V, 2)
        gap = float(lr.gap[0])
        assert true <= gap <= max(target, 1e3 * true), (lr.rank, true, gap)
        gaps.append(gap)
    assert gaps[-1] < gaps[0]
    assert lr.rank < net.n  # the spectrum decays: far fewer than N vectors


@pytest.mark.parametrize("name", sorted(CASES))
def test_spectral_sums_and_variances_lie_within_their_brackets(name):
    net, _obs, G, lr = _setup(name)
    lr.grow(1e-6)
    g = np.clip(np.linalg.eigvalsh(G), 0, None)
    for lam in (1e-3, 1e-1):
        # t(lam) and log det: the Ritz values (and a zero complement) are low by <= deficit / lam
        gr = lr.eigenvalues()[0].numpy()
        t, tr = (g / (g + lam)).sum(), (gr / (gr + lam)).sum()
        assert tr <= t + 1e-12 and t - tr <= float(lr.deficit[0]) / lam
        ld, ldr = np.log1p(g / lam).sum(), np.log1p(gr / lam).sum()
        assert ldr <= ld + 1e-12 and ld - ldr <= float(lr.deficit[0]) / lam
        # diag((G + lam I)^-1) within the factor s^2 of the rank-r one
        d = np.diag(np.linalg.inv(G + lam * np.eye(net.n)))
        dr = lr.inverse_diagonal(torch.tensor([[lam]], dtype=F64))[0, 0].numpy()
        s = float(std_factor(lr.gap, lam)[0])
        assert np.all(d <= dr * s * s * (1 + 1e-12)) and np.all(d >= dr / (s * s) * (1 - 1e-12))
        np.testing.assert_allclose(lr.dense_inverse(lam)[0].numpy().diagonal(), dr, rtol=1e-12)


def test_products_coordinates_and_topology_batches():
    nets = [tf.grid(6), tf.grid(6)]
    acc = torch.tensor([[0, 14, 35], [3, 20, 28]])
    obs = tf.Observer(nets, acc, T=T, rate=RATE)
    lr = LowRankGram(obs.normal_equations(0.0, "kernel"), block=3).grow(1e-7)
    b = torch.randn(2, 4, 36, dtype=F64)
    c = lr.coordinates(b)
    assert c.shape == (2, 4, lr.rank + 1)
    np.testing.assert_allclose(c.norm(dim=-1).numpy(), b.norm(dim=-1).numpy(), rtol=1e-12)  # an isometry
    lam = torch.tensor([[1e-2, 1e-1, 1.0, 3e-3]] * 2, dtype=F64)
    x = lr.apply_inverse(b, lam)
    for g in range(2):
        G = dense_gramian(nets[g].dense_laplacian().numpy(), acc[g].numpy(), T, RATE)
        for j in range(4):
            ref = np.linalg.solve(G + float(lam[g, j]) * np.eye(36), b[g, j].numpy())
            rel = np.linalg.norm(x[g, j].numpy() - ref) / np.linalg.norm(ref)
            assert rel <= float(lr.gap[g]) / float(lam[g, j]) * 1.01 + 1e-12
    half = lr.apply_inverse(lr.apply_inverse(b, lam, 0.5), lam, 0.5)
    assert torch.allclose(half, x, rtol=1e-10, atol=1e-12)


def test_refusals():
    obs = tf.Observer(tf.grid(4), [0, 5], T=2.0)
    with pytest.raises(ValueError, match="float64"):
        LowRankGram(obs.astype(torch.float32).normal_equations(0.0, "kernel"))
    with pytest.raises(ValueError, match="max_rank"):
        LowRankGram(obs.normal_equations(0.0, "kernel"), max_rank=0)


@pytest.mark.parametrize("cap", [17, 26])
def test_the_bound_holds_when_the_cap_cuts_a_block(cap):
    net = tf.chain(40)
    obs = tf.Observer(net, [0, 21], T=20.0)
    G = dense_gramian(net.dense_laplacian().numpy(), np.asarray([0, 21]), 20.0, 10.0)
    lr = LowRankGram(obs.normal_equations(0.0, "sweep"), block=8, max_rank=cap).grow(1e-30)
    assert lr.rank == cap
    V, th = lr.V[0].numpy(), lr.theta[0].numpy()
    assert np.linalg.norm(G - V.T @ np.diag(th) @ V, 2) <= float(lr.gap[0])


def test_the_bound_covers_a_polynomial_propagators_tolerance():
    net = tf.random_geometric(30, 0.35, seed=2)
    acc = [0, 7, 19]
    obs = tf.Observer(net, acc, T=20.0, propagator="chebyshev", tol=1e-3)
    G = dense_gramian(net.dense_laplacian().numpy(), np.asarray(acc), 20.0, 10.0)  # the true G
    lr = LowRankGram(obs.normal_equations(0.0, "sweep"), block=4).grow(1e-8)
    V, th = lr.V[0].numpy(), lr.theta[0].numpy()
    assert np.linalg.norm(G - V.T @ np.diag(th) @ V, 2) <= float(lr.gap[0])


def test_the_spectrum_interface_names_the_route_and_its_limit():
    """LowRankGram and KernelSVDGram share the spectral methods (lowrank._LowRankSpectrum): the
    route, the name and the limit the warnings of choose_lam use."""
    _net, _obs, _G, lr = _setup("grid-kernel")
    lr.grow(rank=8)
    assert lr.route == "lowrank" and lr.name == f"rank-{lr.rank} Gramian"
    assert lr.limit == f"basis cap {lr.cap}" and lr.maxed == (lr.rank >= lr.cap)
    lr.grow(rank=lr.cap)
    assert lr.maxed
