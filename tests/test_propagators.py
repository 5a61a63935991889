import contextlib
import logging
import warnings

import numpy as np
import pytest
import torch
from conftest import dense_gramian, dense_series, requires_cuda

import torchfield as tf
from torchfield.propagators import chebyshev_coefficients, resolve_propagator, rk4_substeps

NETS = [tf.chain(30), tf.grid(6), tf.grid(7, 4), tf.ring(20), tf.torus(5, 4),
        tf.random_geometric(30, 0.35, seed=2), tf.from_edges([(0, 1), (1, 2), (2, 3), (3, 0), (1, 3)], 4,
                                                          weights=[1.0, 0.5, 2.0, 1.5, 0.25])]
EXACT = ["expm", "eigh", "spectral", "chebyshev"]


@pytest.mark.parametrize("net", NETS, ids=str)
@pytest.mark.parametrize("prop", EXACT + ["rk4"])
def test_propagators_match_dense_scipy_expm(net, prop):
    acc = net.random(min(5, net.n - 1), seed=1)
    x0 = torch.randn(3, net.n, dtype=torch.float64)
    T, rate = (1.5 if prop == "rk4" else 3.0), 10.0
    fallback = prop == "spectral" and not (net.is_lattice and not net.is_weighted)
    with pytest.warns(UserWarning, match="running 'eigh'") if fallback else contextlib.nullcontext():
        y = tf.Observer(net, acc, T=T, rate=rate, propagator=prop).observe(x0).numpy()
    ref = dense_series(net.dense_laplacian().numpy(), acc.numpy(), x0.numpy(), T, rate)
    err = np.abs(y - ref).max() / np.abs(ref).max()
    assert err <= 1e-10, f"{prop} on {net.name}: rel. error {err:.2e}"


@pytest.mark.parametrize("net", [tf.chain(100), tf.grid(10), tf.grid(12, 8)], ids=str)
def test_exact_propagators_agree_over_the_paper_horizon(net):
    x0 = tf.gaussian_field(net.positions)
    ys = [tf.Observer(net, net.first(30), propagator=p).observe(x0) for p in EXACT]
    for y in ys[1:]:
        assert (y - ys[0]).abs().max() <= 1e-10 * ys[0].abs().max()


def test_rk4_error_bound_holds_and_substeps_are_minimal_enough():
    net = tf.grid(5)
    x0 = torch.randn(net.n, dtype=torch.float64)
    ref = tf.Observer(net, torch.arange(net.n), T=5.0, propagator="expm").observe(x0)
    for tol in (1e-6, 1e-9):
        # The full state, not just the accessible robots, against the stated bound.
        obs = tf.Observer(net, torch.arange(net.n), T=5.0, propagator="rk4", tol=tol)
        err = (obs.observe(x0) - ref).norm(dim=-1).max() / x0.norm()
        assert err <= tol
        # Gershgorin bound 2 * max degree = 8 for a grid.
        assert obs.propagator.substeps == rk4_substeps(8.0, 0.1, 50, tol)
    assert rk4_substeps(8.0, 0.1, 50, 1e-12) > rk4_substeps(8.0, 0.1, 50, 1e-6) > 1


def test_chebyshev_expansion_and_its_error_bound():
    # The coefficients reproduce exp(-alpha (1 + t)) on [-1, 1] (closed form of the series).
    alpha = 2.5
    c = chebyshev_coefficients(alpha, 1, 1e-15).numpy()
    t = np.linspace(-1, 1, 201)
    series = np.polynomial.chebyshev.chebval(t, c)
    assert np.abs(series - np.exp(-alpha * (1 + t))).max() <= 1e-15 * 10
    # The stated bound on the full state over every sample for every unit field (the columns
    # of the propagated identity: the worst case up to sqrt(N)), weighted graph included, and
    # a degree that grows with tol. Rounding (~1e-13) is far below these tolerances.
    for net in (tf.random_geometric(40, 0.3, seed=3),
                tf.from_edges([(0, 1), (1, 2), (2, 3), (3, 0), (1, 3)], 4, weights=[9.0, 0.5, 20.0, 1.5, 7.0])):
        x0 = torch.eye(net.n, dtype=torch.float64)
        ref = tf.Observer(net, torch.arange(net.n), T=5.0, propagator="expm").observe(x0)
        degrees = []
        for tol in (1e-4, 1e-8):
            obs = tf.Observer(net, torch.arange(net.n), T=5.0, propagator="chebyshev", tol=tol)
            err = (obs.observe(x0) - ref).norm(dim=-1).max()
            assert err <= tol
            degrees.append(obs.propagator.degree)
        assert degrees[0] < degrees[1]


@pytest.mark.parametrize("tol", [0.0, -1e-3, float("nan"), float("inf"), "1e-9"])
@pytest.mark.parametrize("prop", ["rk4", "chebyshev"])
def test_polynomial_propagators_reject_a_bad_tol(prop, tol):
    with pytest.raises(ValueError, match=f"{prop} tol must be a finite number > 0"):
        tf.Observer(tf.grid(3), [0], T=1.0, propagator=prop, tol=tol)


@pytest.mark.parametrize("prop", ["eigh", "spectral", "expm"])
def test_sampled_gramian_matches_dense_sum(prop):
    net = tf.grid(5, 4)
    acc = net.random(6, seed=4)
    T, rate = 4.0, 5.0
    G = tf.Observer(net, acc, T=T, rate=rate, propagator=prop).gramian().numpy()
    ref = dense_gramian(net.dense_laplacian().numpy(), acc.numpy(), T, rate)
    np.testing.assert_allclose(G, ref, atol=1e-11 * np.abs(ref).max())


def test_topology_batch_equals_one_network_at_a_time():
    nets = [tf.chain(36), tf.grid(6), tf.ring(36), tf.random_geometric(36, 0.35, seed=5)]
    x0 = torch.randn(4, 2, 36, dtype=torch.float64)
    for prop in ["eigh", "expm", "rk4", "chebyshev"]:
        kw = {"tol": 1e-12} if prop == "rk4" else {}
        y = tf.Observer(nets, torch.arange(8), T=1.0, propagator=prop, **kw).observe(x0)
        assert y.shape == (4, 2, 11, 8)
        for g, net in enumerate(nets):
            yg = tf.Observer(net, torch.arange(8), T=1.0, propagator="expm").observe(x0[g])
            assert (y[g] - yg).abs().max() <= 1e-10 * yg.abs().max()


def test_topology_batch_with_per_topology_accessible_sets():
    nets = [tf.grid(6), tf.grid(6)]
    acc = torch.stack([torch.arange(6), torch.arange(30, 36)])
    x0 = torch.randn(36, dtype=torch.float64)
    y = tf.Observer(nets, acc, T=1.0, propagator="spectral").observe(x0)  # same lattice: DCT path
    assert y.shape == (2, 11, 6)
    for g in range(2):
        ref = tf.Observer(nets[g], acc[g], T=1.0, propagator="expm").observe(x0)
        assert torch.allclose(y[g], ref, atol=1e-12)


def test_auto_picks_an_exact_fast_propagator():
    assert resolve_propagator("auto", [tf.grid(10)]) == "eigh"
    assert resolve_propagator("auto", [tf.grid(64)]) == "lattice"
    assert resolve_propagator("auto", [tf.random_geometric(1500, 0.05, seed=0, connected=False)]) == "eigh"
    assert resolve_propagator("auto", [tf.chain(5000), tf.grid(50, 100)]) == "chebyshev"
    assert resolve_propagator("spectral", [tf.chain(10), tf.grid(2, 5)]) == "eigh"


def test_unknown_propagator_is_named():
    with pytest.raises(ValueError, match="unknown propagator 'magic'"):
        tf.Observer(tf.grid(3), [0], propagator="magic")


def test_float32_agrees_with_float64():
    net = tf.grid(8)
    x0 = tf.gaussian_field(net.positions)
    for prop in ["eigh", "spectral", "expm", "rk4", "chebyshev"]:
        T = 1.0 if prop == "rk4" else 5.0
        y32 = tf.Observer(net, net.first(16), T=T, propagator=prop, dtype=torch.float32).observe(x0)
        y64 = tf.Observer(net, net.first(16), T=T, propagator=prop).observe(x0)
        assert y32.dtype == torch.float32
        assert (y32.double() - y64).abs().max() < 1e-5


@requires_cuda
@pytest.mark.gpu
@pytest.mark.parametrize("prop", ["eigh", "spectral", "expm", "rk4", "chebyshev"])
def test_cuda_matches_cpu(prop):
    net = tf.grid(8)
    x0 = torch.randn(4, net.n, dtype=torch.float64)
    yc = tf.Observer(net, net.first(10), T=2.0, propagator=prop, device="cuda").observe(x0)
    assert yc.device.type == "cuda"
    y = tf.Observer(net, net.first(10), T=2.0, propagator=prop).observe(x0)
    assert torch.allclose(yc.cpu(), y, atol=1e-11)


def test_whole_row_reads_match_a_dense_reference_in_any_order():
    """Grids read on whole rows take a cheaper read/scatter (an R x l2 product instead of the
    full inverse transform); the series and the adjoint must not change."""
    from conftest import dense_series

    net = tf.grid(5, 4)
    acc = torch.tensor([[12, 10, 11, 13, 14, 4, 0, 1, 2, 3], [15, 16, 17, 18, 19, 5, 6, 7, 8, 9]])
    obs = tf.Observer([net, net], acc, T=2.0, propagator="spectral")
    assert obs.propagator._rows is not None
    x = torch.randn(2, 3, net.n, dtype=torch.float64)
    y = obs.observe(x)
    for g in range(2):
        ref = dense_series(net.dense_laplacian().numpy(), acc[g].numpy(), x[g].numpy(), 2.0, 10.0)
        np.testing.assert_allclose(y[g].numpy(), ref, atol=1e-13)
        np.testing.assert_allclose(obs.select(g).observe(x[g]).numpy(), ref, atol=1e-13)
    r = torch.randn_like(y)
    x3, r3, *_ = obs._pair(x, r, 0.0, None)
    lhs, rhs = (obs.forward(x3) * r3).sum(), (x3 * obs.adjoint(r3)).sum()
    assert abs(float(lhs - rhs)) <= 1e-12 * float(lhs.abs())
    assert tf.Observer(net, [0, 1, 2], T=1.0, propagator="spectral").propagator._rows is None


@pytest.mark.parametrize("args", [(8.0, 0.1, 500, 1e-11), (8.0, 0.1, 500, 1e-9), (16.0, 0.1, 200, 1e-6),
                                  (3.0, 0.5, 100, 1e-8)])
def test_rk4_substeps_match_a_brute_force_scan_over_every_sample(args):
    """The closed-form search over m (one extremum of a difference of exponentials) picks
    the same sub-step count as scanning all (lambda, m) pairs."""
    import math

    from torchfield.propagators import rk4_substeps

    lam_max, h, M, tol = args
    lam = torch.linspace(0.0, lam_max, 2049, dtype=torch.float64)
    m = torch.arange(1, M + 1, dtype=torch.float64)
    exact = torch.exp(-lam[:, None] * h * m[None, :])
    s = max(1, math.ceil(lam_max * h / 2.5))
    while True:
        z = -lam * h / s
        R = 1 + z * (1 + z / 2 * (1 + z / 3 * (1 + z / 4)))
        if (R[:, None] ** (s * m[None, :]) - exact).abs().max() <= tol:
            break
        s = math.ceil(s * 1.25)
    assert rk4_substeps(lam_max, h, M, tol) == s


# ------------------------------------------------ the data term b0 by weighted_time_sum
# Observer.data_rhs (b0 = sum_m w_m exp(-L t_m) C^T y_m, SPEC §3) takes the propagator's
# weighted_time_sum where it has one; the adjoint sweep is the reference.
def _sweep_rhs(obs, y3):
    return obs.adjoint(obs.weighted(y3))


def _rel(a, b):
    return float(((a - b).abs().max() / b.abs().max()).detach())


RHS_CASES = [  # (network, accessible, propagator, the lattice layout expected: None = general)
    (tf.chain(30), [0, 1, 2, 7, 20], "spectral", None),
    (tf.grid(7, 5), list(range(14)), "spectral", "rows"),  # 2 whole rows, in order
    (tf.grid(7, 5), [3, 1, 0, 2, 6, 5, 4, 13, 12, 11, 10, 9, 8, 7], "spectral", "rows"),  # out of order
    (tf.grid(10), list(range(0, 100, 5)), "spectral", "cols"),  # every 5th robot: 2 columns
    (tf.grid(8, 6), [1, 3, 6, 17, 20, 22, 40, 45], "spectral", "rows"),  # scattered in 3 rows
    (tf.grid(8, 6), [0, 9, 14, 20, 27, 33, 41, 46], "spectral", None),  # 6 rows: general is cheaper
    (tf.grid(6, 6), [0, 7, 14, 21, 28, 35], "spectral", None),  # the diagonal: general is cheaper
    (tf.ring(20), [1, 5, 7], "spectral", None),
    (tf.torus(5, 4), [0, 1, 2, 3, 4, 7], "spectral", "rows"),
    (tf.torus(4, 6), list(range(0, 24, 4)), "spectral", "cols"),
    (tf.random_geometric(30, 0.35, seed=2), [0, 4, 9, 17], "eigh", None),
    (tf.grid(6, 5), [2, 11, 23], "eigh", None),
]


@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("case", RHS_CASES, ids=lambda c: f"{c[0].name}-{c[2]}-{c[3]}")
@pytest.mark.parametrize("small_chunks", [False, True])
def test_weighted_time_sum_equals_the_adjoint_sweep(case, B, small_chunks, monkeypatch):
    """b0 from the GEMM routes equals the sweep to rounding, with chunks over fields and
    samples that do not divide B or M + 1 (M = 37) when ``small_chunks``."""
    import torchfield.propagators as tp

    net, acc, prop, layout = case
    if small_chunks:
        monkeypatch.setattr(tp, "RHS_ELEMENTS", 700)
        monkeypatch.setattr(tp, "RHS_CACHE_ELEMENTS", 700)
    obs = tf.Observer(net, torch.tensor(acc), T=3.7, rate=10.0, propagator=prop)
    lines = getattr(obs.propagator, "_lines", None)
    assert (lines.axis if lines is not None else None) == layout
    y3 = torch.randn(1, B, obs.M + 1, obs.k, dtype=torch.float64)
    s = obs.propagator.weighted_time_sum(y3, obs.weights)
    assert s is not None and s.shape == (1, B, net.n)
    ref = _sweep_rhs(obs, y3)
    assert _rel(obs.data_rhs(y3), ref) <= 1e-12
    assert _rel(obs.propagator.decode(s), ref) <= 1e-12


def _grid_batch():
    """Three topologies of one grid read on 2 whole rows, 3 columns + 2, and 12 scattered robots."""
    net = tf.grid(6, 5)
    acc = torch.stack([torch.arange(12),                                   # 2 whole rows
                       torch.tensor([0, 6, 12, 18, 24, 1, 7, 13, 19, 25, 2, 3]),  # 3 columns + 2
                       torch.randperm(30, generator=torch.Generator().manual_seed(3))[:12]])
    obs = tf.Observer([net] * 3, acc, T=2.3, rate=10.0, propagator="spectral")
    assert obs.propagator._lines is not None
    return net, acc, obs


@pytest.mark.parametrize("small_chunks", [False, True])
def test_weighted_time_sum_for_topology_batches_with_different_accessible_sets(small_chunks,
                                                                               monkeypatch):
    import torchfield.propagators as tp

    if small_chunks:
        monkeypatch.setattr(tp, "RHS_ELEMENTS", 500)
        monkeypatch.setattr(tp, "RHS_CACHE_ELEMENTS", 500)
    _, _, obs = _grid_batch()
    graphs = [tf.random_geometric(25, 0.4, seed=s) for s in range(3)]
    acc_e = torch.stack([torch.arange(5), torch.arange(10, 15), torch.tensor([0, 3, 9, 16, 24])])
    obs_e = tf.Observer(graphs, acc_e, T=2.3, rate=10.0, propagator="eigh")
    for o in (obs, obs_e):
        y3 = torch.randn(3, 4, o.M + 1, o.k, dtype=torch.float64)
        ref = _sweep_rhs(o, y3)
        assert _rel(o.data_rhs(y3), ref) <= 1e-12
        for g in range(3):  # and each topology alone, through select()
            assert _rel(o.select(g).data_rhs(y3[g : g + 1]), ref[g : g + 1]) <= 1e-12


@pytest.mark.parametrize("net,acc", [(tf.grid(4, 3), [4, 5, 6, 7]), (tf.grid(4, 3), [1, 6, 11]),
                                     (tf.torus(3, 4), [0, 3, 6, 9])], ids=str)
def test_weighted_time_sum_matches_dense_scipy_expm(net, acc):
    """Independent reference: b0 = sum_m w_m expm(-L t_m) C^T y_m with scipy, in float64."""
    import scipy.linalg
    from conftest import trapezoid

    T, rate = 1.7, 10.0
    obs = tf.Observer(net, torch.tensor(acc), T=T, rate=rate, propagator="spectral")
    y = np.random.default_rng(0).standard_normal((2, obs.M + 1, len(acc)))
    L = net.dense_laplacian().numpy()
    w = trapezoid(obs.M, rate)
    ref = sum(w[m] * y[:, m] @ scipy.linalg.expm(-L * m / rate)[acc] for m in range(obs.M + 1))
    b = obs.data_rhs(torch.tensor(y)[None])[0].numpy()
    np.testing.assert_allclose(b, ref, rtol=0, atol=1e-13 * np.abs(ref).max())


@pytest.mark.parametrize("prop,acc,layout", [("spectral", list(range(16)), "rows"),  # in order
                                             ("spectral", [1, 3, 6, 17, 20, 22], "rows"),  # scattered
                                             ("spectral", [0, 9, 19, 33, 50], None),
                                             ("eigh", [0, 9, 19, 33, 50], None)])
def test_weighted_time_sum_float32_and_autograd(prop, acc, layout):
    net = tf.grid(8)
    obs = tf.Observer(net, torch.tensor(acc), T=5.0, propagator=prop)
    lines = getattr(obs.propagator, "_lines", None)
    assert (lines.axis if lines is not None else None) == layout
    obs32 = obs.astype(torch.float32)
    y3 = torch.randn(1, 3, obs.M + 1, obs.k, dtype=torch.float64)
    b64 = obs.data_rhs(y3)
    b32 = obs32.data_rhs(y3.float())
    assert b32.dtype == torch.float32 and _rel(b32.double(), b64) <= 1e-5
    # Differentiable in y like the sweep (plain torch ops), and usable under inference_mode.
    v = torch.randn_like(b64)
    ya, yb = y3.clone().requires_grad_(True), y3.clone().requires_grad_(True)
    (ga,) = torch.autograd.grad((obs.data_rhs(ya) * v).sum(), ya)
    (gb,) = torch.autograd.grad((_sweep_rhs(obs, yb) * v).sum(), yb)
    assert _rel(ga, gb) <= 1e-12
    fresh = tf.Observer(net, torch.tensor(acc), T=5.0, propagator=prop)
    with torch.inference_mode():
        yi = y3.clone()
        assert _rel(fresh.data_rhs(yi), b64) <= 1e-12
    assert _rel(fresh.data_rhs(ya), b64) <= 1e-12  # caches built under inference mode still serve


@pytest.mark.parametrize("prop", ["expm", "chebyshev"])
def test_non_modal_propagators_keep_the_sweep(prop):
    obs = tf.Observer(tf.grid(5), [0, 1, 2], T=2.0, propagator=prop)
    y3 = torch.randn(1, 2, obs.M + 1, obs.k, dtype=torch.float64)
    assert obs.propagator.weighted_time_sum(y3, obs.weights) is None
    assert torch.equal(obs.data_rhs(y3), _sweep_rhs(obs, y3))


# ------------------------------------------- the reads y_m = C exp(-L t_m) x0 by time_reads
# Observer.forward takes the propagator's time_reads (the transpose of weighted_time_sum: the
# same routes and chunks) where it has one; the block sweep (forward_block) is the reference.
def _sweep_reads(obs, x3):
    P = obs.propagator
    c, s, out, m = P.block_size(x3.shape[1]), P.encode(x3), [], 0
    while m <= obs.M:
        reads, s = P.forward_block(s, min(c, obs.M + 1 - m))
        out.append(reads)
        m += reads.shape[2]
    return torch.cat(out, 2)


def _budget(monkeypatch, elements):
    import torchfield.propagators as tp

    if elements is not None:
        monkeypatch.setattr(tp, "RHS_ELEMENTS", elements)
        monkeypatch.setattr(tp, "RHS_CACHE_ELEMENTS", elements)


@pytest.mark.parametrize("B", [1, 5])
@pytest.mark.parametrize("case", RHS_CASES, ids=lambda c: f"{c[0].name}-{c[2]}-{c[3]}")
@pytest.mark.parametrize("budget", [None, 200, 700, 1100])
def test_time_reads_equal_the_forward_sweep(case, B, budget, monkeypatch):
    """The reads of every sample from the GEMM routes equal the block sweep to rounding, with
    chunks over fields and samples that do not divide B or M + 1 = 38 at the small budgets."""
    net, acc, prop, layout = case
    _budget(monkeypatch, budget)
    obs = tf.Observer(net, torch.tensor(acc), T=3.7, rate=10.0, propagator=prop)
    lines = getattr(obs.propagator, "_lines", None)
    assert (lines.axis if lines is not None else None) == layout
    x3 = torch.randn(1, B, net.n, dtype=torch.float64)
    ref = _sweep_reads(obs, x3)
    y = obs.propagator.time_reads(obs.propagator.encode(x3), obs.M)
    assert y is not None and y.shape == (1, B, obs.M + 1, obs.k)
    assert _rel(y, ref) <= 1e-12
    assert _rel(obs.forward(x3), ref) <= 1e-12
    # the transpose of weighted_time_sum: <y(x), r> = <x, b(r)> with unit weights
    r = torch.randn_like(ref)
    b = obs.propagator.decode(obs.propagator.weighted_time_sum(r, torch.ones(obs.M + 1, dtype=r.dtype)))
    lhs, rhs = float((y * r).sum()), float((x3 * b).sum())
    assert abs(lhs - rhs) <= 1e-12 * (y.abs() * r.abs()).sum()


def test_small_budgets_give_chunks_that_divide_neither_the_fields_nor_the_samples(monkeypatch):
    """The budgets of test_time_reads_equal_the_forward_sweep do cut ragged chunks."""
    _budget(monkeypatch, 200)
    P = tf.Observer(tf.grid(6, 5), torch.tensor([2, 11, 23]), T=3.7, propagator="eigh").propagator
    chunks = {(b0, b1, m0, m1) for b0, b1, m0, m1, _ in P._modal_plan(5, 38)}
    assert {(b0, b1) for b0, b1, _, _ in chunks} == {(0, 2), (2, 4), (4, 5)}
    assert {(m0, m1) for *_, m0, m1 in chunks} == {(m, min(38, m + 6)) for m in range(0, 38, 6)}
    _budget(monkeypatch, 1100)  # lines of width 14: all 38 samples, 2 fields a chunk
    P = tf.Observer(tf.grid(7, 5), torch.arange(14), T=3.7, propagator="spectral").propagator
    assert {(b0, b1) for _, b0, b1, *_ in P._line_plan(5, 38, "cpu")} == {(0, 2), (2, 4), (4, 5)}
    _budget(monkeypatch, 300)  # 21 samples a chunk, one field
    assert {(m0, m1) for _, _, _, m0, m1, *_ in P._line_plan(5, 38, "cpu")} == {(0, 21), (21, 38)}


@pytest.mark.parametrize("budget", [None, 500])
def test_time_reads_for_topology_batches_with_different_accessible_sets(budget, monkeypatch):
    _budget(monkeypatch, budget)
    _, _, obs = _grid_batch()
    chains = tf.Observer([tf.chain(30)] * 3, torch.stack([torch.arange(4), torch.arange(10, 14),
                                                          torch.tensor([0, 9, 17, 29])]),
                         T=2.3, propagator="spectral")  # one spectrum, broadcast over G
    assert chains.propagator._lines is None and chains.propagator.mu.stride(0) == 0
    graphs = [tf.random_geometric(25, 0.4, seed=s) for s in range(3)]
    acc_e = torch.stack([torch.arange(5), torch.arange(10, 15), torch.tensor([0, 3, 9, 16, 24])])
    obs_e = tf.Observer(graphs, acc_e, T=2.3, rate=10.0, propagator="eigh")
    for o in (obs, chains, obs_e):
        x3 = torch.randn(3, 7, o.n, dtype=torch.float64)
        ref = _sweep_reads(o, x3)
        assert o.propagator.time_reads(o.propagator.encode(x3), o.M) is not None
        assert _rel(o.forward(x3), ref) <= 1e-12
        for g in range(3):  # and each topology alone, through select()
            assert _rel(o.select(g).forward(x3[g : g + 1]), ref[g : g + 1]) <= 1e-12


@pytest.mark.parametrize("net,acc,prop", [(tf.grid(4, 3), [4, 5, 6, 7], "spectral"),    # a row
                                          (tf.grid(4, 3), [1, 6, 11, 5], "spectral"),   # scattered
                                          (tf.grid(5, 3), [0, 5, 10, 2, 12], "spectral"),  # columns
                                          (tf.torus(3, 4), [0, 3, 6, 9], "spectral"),
                                          (tf.chain(9), [8, 0, 4], "spectral"),
                                          (tf.random_geometric(12, 0.5, seed=1), [3, 7], "eigh")],
                         ids=str)
def test_time_reads_match_dense_scipy_expm(net, acc, prop):
    """Independent reference: y_m = C expm(-L t_m) x0 with scipy, in float64."""
    T, rate = 1.7, 10.0
    obs = tf.Observer(net, torch.tensor(acc), T=T, rate=rate, propagator=prop)
    assert obs.propagator.time_reads(obs.propagator.encode(torch.zeros(1, 1, net.n,
                                                                       dtype=torch.float64)), obs.M) is not None
    x0 = np.random.default_rng(0).standard_normal((2, net.n))
    ref = dense_series(net.dense_laplacian().numpy(), np.array(acc), x0, T, rate)
    y = obs.observe(torch.tensor(x0)).numpy()
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-13 * np.abs(ref).max())


@pytest.mark.parametrize("prop,acc,layout", [("spectral", list(range(16)), "rows"),  # in order
                                             ("spectral", [1, 3, 6, 17, 20, 22], "rows"),  # scattered
                                             ("spectral", list(range(0, 64, 8)), "cols"),
                                             ("spectral", [0, 9, 19, 33, 50], None),
                                             ("eigh", [0, 9, 19, 33, 50], None)])
@pytest.mark.parametrize("budget", [None, 300])
def test_time_reads_float32_autograd_and_inference(prop, acc, layout, budget, monkeypatch):
    _budget(monkeypatch, budget)
    net = tf.grid(8)
    obs = tf.Observer(net, torch.tensor(acc), T=5.0, propagator=prop)
    lines = getattr(obs.propagator, "_lines", None)
    assert (lines.axis if lines is not None else None) == layout
    x3 = torch.randn(1, 3, net.n, dtype=torch.float64)
    y64 = obs.forward(x3)
    assert _rel(y64, _sweep_reads(obs, x3)) <= 1e-12
    y32 = obs.astype(torch.float32).forward(x3.float())
    assert y32.dtype == torch.float32 and _rel(y32.double(), y64) <= 1e-5
    # The gradient through forward is the adjoint: autograd's equals obs.adjoint, and the
    # taped and untaped routes agree.
    r = torch.randn_like(y64)
    x = x3.clone().requires_grad_(True)
    y = obs.forward(x)
    assert y.requires_grad and _rel(y, y64) <= 1e-15
    (g,) = torch.autograd.grad((y * r).sum(), x)
    adj = obs.adjoint(r)
    assert _rel(g, adj) <= 1e-12
    assert abs(float((y64 * r).sum() - (x3 * adj).sum())) <= 1e-12 * float((y64 * r).abs().sum())
    # observe(adjoint=False) (autograd through forward) and observe(adjoint=True) agree
    grads = []
    for adjoint in (False, True):
        xo = x3[0].clone().requires_grad_(True)
        (gx,) = torch.autograd.grad((obs.observe(xo, adjoint=adjoint) * r[0]).sum(), xo)
        grads.append(gx)
    assert _rel(grads[0], grads[1]) <= 1e-12
    # J through forward: autograd's gradient equals the hand adjoint's
    yd = obs.observe(torch.randn(net.n, dtype=torch.float64))
    xj = torch.randn(net.n, dtype=torch.float64)
    gj = []
    for adjoint in (False, True):
        xo = xj.clone().requires_grad_(True)
        (gx,) = torch.autograd.grad(obs.objective(xo, yd, 1e-3, adjoint=adjoint), xo)
        gj.append(gx)
    assert _rel(gj[0], gj[1]) <= 1e-12 and _rel(gj[1], obs.gradient(xj, yd, 1e-3)) <= 1e-12
    # Under inference_mode / no_grad, with caches first built there, then used on a tape.
    fresh = tf.Observer(net, torch.tensor(acc), T=5.0, propagator=prop)
    with torch.inference_mode():
        assert _rel(fresh.forward(x3.clone()), y64) <= 1e-15
    with torch.no_grad():
        assert _rel(fresh.forward(x), y64) <= 1e-15
    (g2,) = torch.autograd.grad((fresh.forward(x) * r).sum(), x)
    assert _rel(g2, adj) <= 1e-12


def test_time_reads_many_fields():
    """A large batch (many field chunks at the default budgets) on the lines and modal routes."""
    net = tf.grid(10)
    for acc in (torch.arange(0, 100, 10), torch.tensor([3, 17, 42, 58, 71, 99])):
        obs = tf.Observer(net, acc, T=4.1, propagator="spectral")
        x3 = torch.randn(1, 300, net.n, dtype=torch.float64)
        assert _rel(obs.forward(x3), _sweep_reads(obs, x3)) <= 1e-12


@pytest.mark.parametrize("prop", ["expm", "chebyshev", "rk4"])
def test_non_modal_propagators_keep_the_forward_sweep(prop):
    kw = {"tol": 1e-6} if prop == "rk4" else {}
    obs = tf.Observer(tf.grid(5), [0, 1, 2], T=2.0, propagator=prop, **kw)
    x3 = torch.randn(1, 2, obs.n, dtype=torch.float64)
    assert obs.propagator.time_reads(obs.propagator.encode(x3), obs.M) is None
    assert torch.equal(obs.forward(x3), _sweep_reads(obs, x3))


def test_matrix_exp_of_a_lone_matrix_is_accurate():
    """torch's matrix_exp errs by ~1e-11 on a single matrix of norm ~0.04 (a wrong Taylor
    coefficient on its batch-of-one path); torchfield's wrapper and the expm propagator do not."""
    import scipy.linalg

    from torchfield.propagators import matrix_exp

    gen = torch.Generator().manual_seed(0)
    for theta in (0.01, 0.04, 0.3, 2.0):
        A = torch.randn(5, 5, generator=gen, dtype=torch.float64)
        A = (A + A.T) / 2
        A = A / torch.linalg.matrix_norm(A, 1) * theta
        ref = scipy.linalg.expm(A.numpy())
        assert np.abs(matrix_exp(A[None])[0].numpy() - ref).max() < 4e-16 * max(1.0, np.abs(ref).max())
    net = tf.from_edges([(1, 0), (2, 1)], 3, weights=[1.0317504317986874, 1.2691865967027955])
    P = tf.Observer(net, [1, 2], T=0.01, rate=100.0, propagator="expm").propagator
    ref = scipy.linalg.expm(-net.dense_laplacian().numpy() / 100.0)
    assert np.abs(P.phi[0].numpy() - ref).max() < 1e-15


def test_eigh_keeps_a_slow_mode_apart_from_the_kernel():
    """Two cliques joined by a 1e-14 link, plus a separate pair: a non-zero eigenvalue far below
    eps ||L|| sits among the kernel's. The exact kernel put into eigh's basis must not replace
    that slow mode: the basis stays orthonormal and the series equal scipy's expm."""
    import scipy.linalg

    edges, w = [], []
    for base in (0, 6):
        edges += [(base + i, base + j) for i in range(6) for j in range(i + 1, 6)]
        w += [100.0] * 15
    edges += [(5, 6), (12, 13)]
    w += [1e-14, 1.0]
    net = tf.from_edges(edges, 14, weights=w)
    obs = tf.Observer(net, [0, 12], T=5.0, propagator="eigh")
    V = obs.propagator.V[0]
    assert float((V.T @ V - torch.eye(14, dtype=V.dtype)).abs().max()) < 1e-14
    x = torch.randn(14, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    L = net.dense_laplacian().numpy()
    ref = np.stack([scipy.linalg.expm(-L * m / 10)[[0, 12]] @ x.numpy() for m in range(51)])
    np.testing.assert_allclose(obs.observe(x).numpy(), ref, rtol=0, atol=1e-11)



def test_the_decay_table_is_kept_once_per_series_length_and_reads_are_contiguous():
    """The modal route's exp(-lambda t_m) table is cached once (its chunks, which depend on the
    batch size, are slices of it), and the reads come back contiguous."""
    net = tf.chain(300)
    obs = tf.Observer(net, torch.arange(0, 300, 3), T=50.0)
    P = obs.propagator
    for B in (1, 84, 97, 139):
        y = obs.observe(torch.randn(B, 300, dtype=torch.float64))
        assert y.is_contiguous()
        obs.adjoint(y[None])  # the internal layout (G, B, M+1, k)
    assert [k for k in P._ops if isinstance(k, tuple) and k[0] == "decay"] == [("decay", 501)]


# ------------------------------------------------------------- slow polynomial work, refused
STIFF = tf.from_edges([(0, 1), (1, 2)], 3, weights=[1.0, 1e6])  # h ||L|| = 2e5 at 10 Hz


def test_rk4_on_stiff_links_is_refused_when_built_with_its_count_and_the_exact_way():
    with pytest.raises(ValueError) as info:
        tf.Observer(STIFF, [0], T=5.0, propagator="rk4")
    msg = str(info.value)
    substeps = rk4_substeps(2.0 * (1e6 + 1.0), 0.1, 50, 1e-11)  # Gershgorin: 2 max degree
    assert substeps >= 80_000 and f"{substeps} sub-steps" in msg and "one sweep" in msg
    assert "propagator='eigh' (or 'auto') or 'expm'" in msg and "allow_slow=True" in msg


def test_reconstruct_with_a_slow_polynomial_is_refused_before_it_sweeps():
    # the chebyshev degree on stiff links, and rk4's sub-steps on grid(5): each sweep is cheap
    # enough to build and observe, the ~55 sweeps of a matrix-free solve are not
    cheb = tf.Observer(STIFF, [0], T=5.0, propagator="chebyshev")
    degree = len(chebyshev_coefficients(0.5 * 2.0 * (1e6 + 1.0) * 0.1, 50, 1e-13)) - 1
    assert cheb.propagator.degree == degree > 1000
    y = torch.randn(51, 1, dtype=torch.float64)
    with pytest.raises(ValueError, match=f"degree {degree} .*'eigh' \\(or 'auto'\\) or 'expm'"):
        tf.reconstruct(cheb, y, lam=1e-6)
    grid = tf.grid(5)
    rk4 = tf.Observer(grid, range(8), T=5.0, propagator="rk4")
    y = torch.randn(51, 8, dtype=torch.float64)
    with pytest.raises(ValueError) as info:
        tf.reconstruct(rk4, y, lam=1e-6)
    msg = str(info.value)
    assert f"{rk4.propagator.substeps} sub-steps" in msg and f"{2 * 25 + 5} sweeps" in msg
    assert "'eigh' (or 'auto'), 'spectral' or 'expm'" in msg and "method='direct'" in msg
    # a solve capped at one iteration is cheap again, and runs (not converged: capped)
    with pytest.warns(tf.AccuracyWarning):
        tf.reconstruct(rk4, y, lam=1e-6, method="cg", max_iter=1)


def test_a_float32_polynomial_solve_counts_its_refinement():
    # float32 with float64 refinement: every outer step runs up to REFINE_INNER_ITER float32 CG
    # iterations, so the same grid that float64 solves in seconds is refused in float32
    from torchfield.solvers import REFINE_INNER_ITER, REFINE_OUTER_ESTIMATE

    o = tf.Observer(tf.grid(6), range(11), T=5.0, rate=10.0, propagator="chebyshev", dtype=torch.float32)
    y = torch.randn(51, 11)
    sweeps = REFINE_OUTER_ESTIMATE * (2 + 2 * REFINE_INNER_ITER)
    with pytest.raises(ValueError, match=f"with float64 refinement .*{sweeps} sweeps"):
        tf.reconstruct(o, y, lam=1e-6)


def test_a_small_rk4_problem_still_runs_and_matches_eigh():
    net = tf.from_edges([(0, 1), (1, 2), (2, 3), (1, 4), (4, 5)], 6, weights=[1.0, 2.0, 0.5, 1.5, 1.0])
    x = torch.tensor([0.3, -1.0, 2.0, 0.1, 1.5, -0.4], dtype=torch.float64)
    exact = tf.Observer(net, [0, 3], T=2.0, rate=10.0, propagator="eigh")
    y = exact.observe(x, noise=0.01, generator=torch.Generator().manual_seed(3))
    ref = tf.reconstruct(exact, y, lam=1e-3)
    for prop in ("rk4", "chebyshev"):
        res = tf.reconstruct(tf.Observer(net, [0, 3], T=2.0, rate=10.0, propagator=prop), y, lam=1e-3)
        assert bool(res.converged) and res.info["route"] == "cg/sweep"
        np.testing.assert_allclose(res.x0.numpy(), ref.x0.numpy(), rtol=0, atol=1e-7)


def test_allow_slow_runs_the_work_with_its_estimate_logged_and_a_progress_bar(monkeypatch, caplog, capsys):
    import torchfield.propagators as propagators_module

    monkeypatch.setattr(propagators_module, "SLOW_SECONDS", 1e-6)  # as if every sweep were slow
    net = tf.chain(6)
    with pytest.raises(ValueError, match="allow_slow=True"):
        tf.Observer(net, [0], T=1.0, propagator="rk4")
    with pytest.raises(TypeError, match="allow_slow must be True or False"):
        tf.Observer(net, [0], T=1.0, propagator="rk4", allow_slow="yes")
    monkeypatch.setenv("TORCHFIELD_PROGRESS", "1")
    with caplog.at_level(logging.WARNING, logger="torchfield"):
        obs = tf.Observer(net, [0], T=1.0, propagator="rk4", allow_slow=True)
        y = obs.observe(torch.ones(6, dtype=torch.float64))
        res = tf.reconstruct(obs, y, lam=1e-3)
    assert bool(res.converged)
    assert "estimated at" in caplog.text and "(allow_slow=True)" in caplog.text
    assert "rk4 forward sweep" in capsys.readouterr().err
    assert obs.propagator.select(0).allow_slow


def test_a_schedule_counts_the_work_of_its_intervals():
    sched = tf.switching([tf.chain(3), STIFF], [0.0, 1.0])
    with pytest.raises(ValueError, match="propagator='rk4'.*2 intervals"):
        tf.Observer(sched, [0], T=5.0, propagator="rk4")
    assert tf.Observer(tf.switching([tf.chain(3), tf.chain(3)], [0.0, 1.0]), [0], T=2.0,
                       propagator="rk4").propagator.sweep_seconds() > 0


# ------------------------------------------------------------------ the name asked for
def test_spectral_off_a_lattice_warns_and_reports_what_ran():
    rgg = tf.random_geometric(12, 0.5, seed=1)
    with pytest.warns(UserWarning, match="fast transform for unweighted chains, rings, grids and tori"):
        obs = tf.Observer(rgg, [0], T=1.0, propagator="spectral")
    assert obs.propagator.name == obs.propagator_name == "eigh" and obs.propagator.requested == "spectral"
    weighted = tf.from_edges([(0, 1), (1, 2)], 3, weights=[1.0, 2.0])
    with pytest.warns(UserWarning, match="running 'eigh'"):
        tf.Observer(weighted, [0], T=1.0, propagator="spectral")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a lattice takes the transform: no warning
        lattice = tf.Observer(tf.grid(4), [0], T=1.0, propagator="spectral").propagator
        auto = tf.Observer(tf.grid(4), [0], T=1.0).propagator
        # a schedule with one lattice interval takes its transform there
        tf.Observer(tf.switching([tf.chain(12), rgg], [0.0, 0.5]), [0], T=1.0, propagator="spectral")
    assert (lattice.name, lattice.requested) == ("spectral", "spectral")
    assert (auto.name, auto.requested) == ("eigh", "auto")
    with pytest.warns(UserWarning, match="no interval of switching"):
        tf.Observer(tf.switching([rgg, tf.random_geometric(12, 0.6, seed=2)], [0.0, 0.5]), [0],
                    T=1.0, propagator="spectral")
