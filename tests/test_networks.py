import math

import networkx as nx
import numpy as np
import pytest
import torch

import torchfield as tf


def paper_chain(n):
    """[Lap_chain]: 1 at both ends, 2 inside, -1 beside the diagonal."""
    L = np.diag(np.r_[1.0, np.full(n - 2, 2.0), 1.0]) - np.eye(n, k=1) - np.eye(n, k=-1)
    return L


def paper_grid(l1, l2):
    """[Lap_grid]: l2 diagonal blocks D1, D2, ..., D2, D1 of size l1, off-diagonal blocks -I."""
    def D(edge_deg):
        d = np.full(l1, edge_deg + 1.0)
        d[[0, -1]] = edge_deg
        return np.diag(d) - np.eye(l1, k=1) - np.eye(l1, k=-1)

    L = np.zeros((l1 * l2, l1 * l2))
    for b in range(l2):
        blk = D(2.0) if b in (0, l2 - 1) else D(3.0)
        L[b * l1:(b + 1) * l1, b * l1:(b + 1) * l1] = blk
        if b + 1 < l2:
            L[b * l1:(b + 1) * l1, (b + 1) * l1:(b + 2) * l1] = -np.eye(l1)
            L[(b + 1) * l1:(b + 2) * l1, b * l1:(b + 1) * l1] = -np.eye(l1)
    return L


@pytest.mark.parametrize("n", [2, 3, 10, 49])
def test_chain_laplacian_is_paper_form(n):
    L = tf.chain(n).laplacian()
    assert L.is_sparse
    np.testing.assert_array_equal(L.to_dense().numpy(), paper_chain(n))


@pytest.mark.parametrize("l1,l2", [(2, 2), (3, 3), (10, 10), (5, 3), (3, 7)])
def test_grid_laplacian_is_paper_block_form(l1, l2):
    np.testing.assert_array_equal(tf.grid(l1, l2).dense_laplacian().numpy(), paper_grid(l1, l2))


@pytest.mark.parametrize("net", [tf.chain(17), tf.grid(6, 4), tf.grid(5), tf.ring(9), tf.torus(3, 5),
                                 tf.torus(4)], ids=str)
def test_analytic_spectrum_matches_eigvalsh(net):
    exact = np.linalg.eigvalsh(net.dense_laplacian().numpy())
    np.testing.assert_allclose(net.eigenvalues().numpy(), exact, atol=1e-10, rtol=0)


def test_ring_and_torus_laplacians_are_circulant_degree_two_and_four():
    for net, deg in [(tf.ring(7), 2), (tf.torus(4, 3), 4)]:
        L = net.dense_laplacian().numpy()
        np.testing.assert_array_equal(np.diag(L), deg)
        np.testing.assert_allclose(L.sum(1), 0)


@pytest.mark.parametrize("net", [tf.chain(25), tf.grid(4, 6), tf.random_geometric(40, 0.3, seed=3)], ids=str)
def test_laplacian_is_symmetric_psd_with_zero_row_sums(net):
    L = net.dense_laplacian()
    assert torch.equal(L, L.T)
    assert torch.allclose(L.sum(1), torch.zeros(net.n, dtype=L.dtype))
    assert torch.linalg.eigvalsh(L).min() > -1e-12
    assert torch.equal(net.laplacian(layout="csr").to_dense(), L)


def test_grid_positions_follow_spec_labelling():
    net = tf.grid(4, 3)
    i = 2 * 4 + 1  # row 2, column 1
    assert net.positions[i].tolist() == [(1 + 0.5) / 4, (2 + 0.5) / 3]


def test_chain_is_serpentine_on_the_square_lattice():
    n, side = 36, 6
    pos = tf.chain(n).positions.numpy()
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    np.testing.assert_allclose(steps, 1 / side)  # chain neighbours are lattice neighbours
    grid_sites = {tuple(p) for p in np.round(tf.grid(side).positions.numpy(), 12)}
    assert {tuple(p) for p in np.round(pos, 12)} == grid_sites
    assert pos[side - 1, 0] > pos[0, 0] and pos[side, 0] == pos[side - 1, 0]  # row 1 turns back


def test_chain_falls_back_to_a_line():
    pos = tf.chain(10).positions
    assert torch.allclose(pos[:, 1], torch.full((10,), 0.5, dtype=pos.dtype))
    assert torch.allclose(pos[:, 0], (torch.arange(10) + 0.5).double() / 10)


def test_from_edges_weighted_laplacian_against_dense_construction():
    edges = [(0, 1), (1, 2), (2, 0), (2, 3)]
    w = [1.0, 2.5, 0.5, 4.0]
    net = tf.from_edges(edges, 4, weights=w)
    A = np.zeros((4, 4))
    for (i, j), wij in zip(edges, w):
        A[i, j] = A[j, i] = wij
    np.testing.assert_allclose(net.dense_laplacian().numpy(), np.diag(A.sum(1)) - A)
    assert net.is_weighted and net.is_connected


def test_from_networkx_matches_networkx_laplacian():
    g = nx.petersen_graph()
    for u, v in g.edges:
        g[u][v]["weight"] = 1.0 + (u + v) % 3
    net = tf.from_networkx(g)
    ref = nx.laplacian_matrix(g, nodelist=list(g.nodes), weight="weight").toarray()
    np.testing.assert_allclose(net.dense_laplacian().numpy(), ref)


@pytest.mark.parametrize("edges,n,kw,match", [
    ([], 3, {}, "at least one edge"),
    ([(0, 0)], 3, {}, "self-loops"),
    ([(0, 1), (1, 0)], 3, {}, "duplicate"),
    ([(0, 3)], 3, {}, "0..2"),
    ([(0, 1)], 2, {"weights": [-1.0]}, "> 0"),
    ([(0, 1)], 2, {"weights": [1.0, 2.0]}, "shape"),
])
def test_from_edges_rejects_bad_graphs(edges, n, kw, match):
    with pytest.raises(ValueError, match=match):
        tf.from_edges(edges, n, **kw)


def test_random_geometric_is_seeded_connected_and_respects_radius():
    a, b = tf.random_geometric(60, 0.25, seed=7), tf.random_geometric(60, 0.25, seed=7)
    assert torch.equal(a.edges, b.edges) and a.is_connected
    d = torch.cdist(a.positions, a.positions)
    i, j = a.edges.T
    assert (d[i, j] <= 0.25).all()
    mask = torch.triu(d <= 0.25, diagonal=1)
    assert int(mask.sum()) == a.num_edges  # every close pair is an edge


# Robots on a dyadic spacing: every coordinate and the distances 0.25 are exact in float64.
DYADIC = torch.tensor([[0.0, 0.0], [0.25, 0.0], [0.5, 0.0], [0.25, 0.25]], dtype=torch.float64)


def test_the_proximity_rule_links_robots_exactly_at_the_radius():
    from torchfield.networks import _proximity_edges

    assert _proximity_edges(DYADIC, 0.25).tolist() == [[0, 1], [1, 2], [1, 3]]  # d = r exactly
    assert _proximity_edges(DYADIC, 0.25 * (1 - 1e-6)).tolist() == []  # just below: no link
    # sqrt(2) * 0.25 for (0, 3) and (2, 3): linked only once the radius reaches it
    assert len(_proximity_edges(DYADIC, 0.25 * math.sqrt(2) * (1 + 1e-7))) == 5


def test_the_proximity_rule_absorbs_the_rounding_of_a_lattice_spacing():
    """grid(10)'s spacing 0.1 is 0.1000000000000000055... and some coordinate differences
    round above 0.1: the rule's relative tolerance (RADIUS_RTOL) still links all 180 pairs."""
    from torchfield.networks import RADIUS_RTOL, _proximity_edges, within_radius

    net = tf.grid(10)
    p = net.positions.numpy()
    i, j = net.edges.numpy().T
    d = np.hypot(*(p[i] - p[j]).T)
    assert (d > 0.1).any()  # the case: a plain d <= r would drop these links
    got = _proximity_edges(net.positions, 0.1)
    assert {tuple(e) for e in got.tolist()} == {tuple(e) for e in net.edges.tolist()}
    # the tolerance is relative to the radius and tight: 10 x RADIUS_RTOL beyond is no link
    assert not within_radius(np.float64(1.0 + 10 * RADIUS_RTOL), 1.0)
    assert within_radius(np.float64(1.0 + 0.5 * RADIUS_RTOL), 1.0)
    assert not within_radius(np.float64(1.0 - 0.5 * RADIUS_RTOL), 1.0, strict=True)


def test_random_geometric_links_by_the_proximity_rule_on_its_positions():
    net = tf.random_geometric(50, 0.2, seed=2)
    p = net.positions.numpy()
    d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))  # pair by pair, numpy
    want = {(a, b) for a in range(50) for b in range(a + 1, 50) if d[a, b] <= 0.2 * (1 + 1e-9)}
    assert {tuple(e) for e in net.edges.tolist()} == want


def test_disconnected_components_counted():
    net = tf.from_edges([(0, 1), (2, 3)], 5)
    assert net.components() == 3 and not net.is_connected


def test_accessible_sets():
    net = tf.grid(10)
    assert torch.equal(net.first(30), torch.arange(30))
    assert len(net.ratio(0.3)) == 30 and len(net.ratio(0.001)) == 1
    r = net.random(12, seed=1)
    assert len(r.unique()) == 12 and torch.equal(r, net.random(12, seed=1))
    # round half to even (SPEC §1's round, as Python's): 2.5 -> 2, 3.5 -> 4; never below 1
    assert [tf.sensor_count(r, n) for r, n in [(0.25, 10), (0.35, 10), (0.3, 100), (1e-3, 10), (1.0, 7)]] \
        == [2, 4, 30, 1, 7]


@pytest.mark.parametrize("call,match", [
    (lambda n: n.first(0), "1 <= k"),
    (lambda n: n.first(101), "1 <= k"),
    (lambda n: n.ratio(1.5), "0 < ratio"),
    (lambda n: n.ratio(0.0), "0 < ratio"),
    (lambda n: n.first(2.5), "integer"),
])
def test_accessible_errors(call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call(tf.grid(10))


def test_bad_sizes():
    for f, arg in [(tf.grid, 0), (tf.chain, 1), (tf.ring, 2), (tf.torus, 2)]:
        with pytest.raises(ValueError):
            f(arg)
    assert math.isclose(float(tf.chain(2).eigenvalues()[1]), 2.0)


# ------------------------------------------------------------------ weights must be > 0
def test_symmetrize_refuses_a_negative_direction_before_summing():
    g = nx.DiGraph()
    g.add_edge(0, 1, weight=2.0)
    g.add_edge(1, 0, weight=-1.5)  # summed, the pair would pass as 0.5
    g.add_edge(1, 2, weight=1.0)
    with pytest.raises(ValueError, match=r"edge \(1, 0\) has weight -1\.5: edge weights must be finite and > 0"):
        tf.from_networkx(g, directed="symmetrize")
    # positive directions are still summed: the Laplacian of the undirected sum
    g[1][0]["weight"] = 1.5
    L = tf.from_networkx(g, directed="symmetrize").dense_laplacian().numpy()
    np.testing.assert_array_equal(L, [[3.5, -3.5, 0], [-3.5, 4.5, -1], [0, -1, 1]])
    g[1][0]["weight"] = 0.0  # one direction may be 0: the pair keeps the other's weight
    L = tf.from_networkx(g, directed="symmetrize").dense_laplacian().numpy()
    np.testing.assert_array_equal(L, [[2, -2, 0], [-2, 3, -1], [0, -1, 1]])
    g[1][0]["weight"] = float("inf")
    with pytest.raises(ValueError, match=r"edge \(1, 0\) has weight inf: edge weights must be finite and > 0$"):
        tf.from_networkx(g, directed="symmetrize")


@pytest.mark.parametrize("w, words", [(-1.0, r"weight -1: .*Laplacian needs weights >= 0"),
                                      (0.0, r"weight 0: .*zero-weight edge is no edge"),
                                      (float("nan"), r"weight nan: edge weights must be finite"),
                                      ("heavy", r"'weight' attribute 'heavy' that is not a number")])
def test_from_networkx_names_the_bad_edge(w, words):
    g = nx.Graph()
    g.add_edge("a", "b", weight=1.0)
    g.add_edge("b", "c", weight=w)
    with pytest.raises(ValueError, match=r"^edge \('b', 'c'\) has .*" + words):
        tf.from_networkx(g)


def test_from_edges_names_the_first_bad_edge_as_given():
    with pytest.raises(ValueError, match=r"edge \(3, 1\) has weight -2 \(2 edges in all\): edge weights must "
                                         r"be finite and > 0"):
        tf.from_edges([(0, 1), (3, 1), (2, 3)], 4, weights=[1.0, -2.0, -0.5])


# --------------------------------------------------------- degree-matched random graphs
def test_configuration_model_keeps_each_robots_degree_and_is_seeded():
    from torchfield.networks import configuration_model

    g = tf.grid(6)
    a = configuration_model(g.degrees, seed=3, positions=g.positions)
    b = configuration_model(g.degrees, seed=3, positions=g.positions)
    assert torch.equal(a.degrees, g.degrees) and a.is_connected
    assert torch.equal(a.edges, b.edges) and torch.equal(a.positions, g.positions)
    assert not torch.equal(a.edges, configuration_model(g.degrees, seed=4).edges)
    e = a.edges
    assert (e[:, 0] != e[:, 1]).all() and len(torch.unique(e, dim=0)) == len(e)
    with pytest.raises(ValueError, match="odd number"):
        configuration_model([1, 1, 1])
    with pytest.raises(ValueError, match="degree of 3 needs more than the 3 robots"):
        configuration_model([3, 1, 2])


def test_random_regular_and_watts_strogatz():
    from torchfield.networks import random_regular, watts_strogatz

    r = random_regular(30, 4, seed=1)
    assert r.is_connected and bool((r.degrees == 4).all()) and r.num_edges == 60
    with pytest.raises(ValueError, match="odd number"):
        random_regular(5, 3)
    base = tf.torus(5)
    assert torch.equal(watts_strogatz(base, 0.0).edges, base.edges)
    w = watts_strogatz(base, 0.3, seed=2)
    assert w.num_edges == base.num_edges and w.is_connected
    assert float(w.degrees.mean()) == pytest.approx(float(base.degrees.mean()))
    assert not torch.equal(w.edges, base.edges)
    assert torch.equal(w.edges, watts_strogatz(base, 0.3, seed=2).edges)
    with pytest.raises(ValueError, match="0 <= p <= 1"):
        watts_strogatz(base, 1.5)
