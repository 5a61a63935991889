"""Constrained sensor placement (SPEC §8): cost/budget, minimum distance, regions.

References: exhaustive enumeration of every k-set that meets the constraints (numpy), with
the per-robot Gramians of tests/test_placement.py (scipy expm), and distances from the robot
positions / a breadth-first search written here.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from test_placement import _set_values, _shares, _tol

import torchfield as tf
import torchfield.placement.api as core
from torchfield.placement import InfeasibleConstraintError, place_sensors


def _feasible_sets(n, k, ok):
    return np.array([s for s in itertools.combinations(range(n), k) if ok(s)])


def _best(Gi, sets, criterion):
    v, _ = _set_values(Gi, sets, criterion)
    b = int(np.argmax(v) if criterion != "aopt" else np.argmin(v))
    return v[b], sets[b]


def _hops(net):
    n = net.n
    adj = [[] for _ in range(n)]
    for a, b in net.edges.tolist():
        adj[a].append(b)
        adj[b].append(a)
    D = np.full((n, n), np.inf)
    for s in range(n):
        D[s, s], frontier = 0, [s]
        while frontier:
            nxt = []
            for u in frontier:
                for v in adj[u]:
                    if D[s, v] == np.inf:
                        D[s, v] = D[s, u] + 1
                        nxt.append(v)
            frontier = nxt
    return D


COST = np.random.default_rng(3).uniform(0.5, 2.0, 16)


@pytest.mark.parametrize("criterion", ["dopt", "aopt"])
def test_budget(criterion):
    net, _, Gi = _shares("rgg16")
    k, budget = 5, 4.5
    sets = _feasible_sets(16, k, lambda s: COST[list(s)].sum() <= budget)
    best, bset = _best(Gi, sets, criterion)
    p = place_sensors(net, k, criterion=criterion, cost=COST, budget=budget)
    S = p.accessible.numpy()
    assert COST[S].sum() <= budget
    tol = max(_tol(Gi, criterion, bset), _tol(Gi, criterion, S))
    if criterion == "dopt":
        assert p.value <= best + tol and p.bound >= best - tol
    else:
        assert p.value >= best - tol and p.bound <= best + tol
    assert p.gap >= 0 and "budget=4.5" in p.info["constraints"][0]
    # the unconstrained choice costs more (so the budget did bind)
    assert COST[place_sensors(net, k, criterion=criterion).accessible.numpy()].sum() > budget


def test_min_distance_euclidean_and_hops():
    net, _, Gi = _shares("grid4")
    X = net.positions.numpy()
    D = np.sqrt(((X[:, None] - X[None]) ** 2).sum(-1))
    k, d = 4, 0.3  # no two lattice neighbours (0.25 apart); diagonals (0.354) allowed
    sets = _feasible_sets(16, k, lambda s: all(D[a, b] >= d for a, b in itertools.combinations(s, 2)))
    best, bset = _best(Gi, sets, "dopt")
    p = place_sensors(net, k, min_distance=d)
    S = p.accessible.numpy()
    assert all(D[a, b] >= d for a, b in itertools.combinations(S, 2))
    tol = max(_tol(Gi, "dopt", bset), _tol(Gi, "dopt", S))
    assert p.value <= best + tol and p.bound >= best - tol
    assert "min_distance" in p.info["bound_reason"]
    # hops on the chain: no two chosen robots adjacent or two apart
    ch, _, Gc = _shares("chain16")
    H = _hops(ch)
    q = place_sensors(ch, 5, min_distance=3, distance="hops", criterion="aopt")
    Sq = q.accessible.numpy()
    assert all(H[a, b] >= 3 for a, b in itertools.combinations(Sq, 2))
    sets = _feasible_sets(16, 5, lambda s: all(H[a, b] >= 3 for a, b in itertools.combinations(s, 2)))
    best, bset = _best(Gc, sets, "aopt")
    tol = max(_tol(Gc, "aopt", bset), _tol(Gc, "aopt", Sq))
    assert q.value >= best - tol and q.bound <= best + tol


@pytest.mark.slow
def test_regions_and_fixed():
    net, _, Gi = _shares("grid4")
    left = [i for i in range(16) if i % 4 < 2]
    right = [i for i in range(16) if i % 4 >= 2]
    k = 5
    regions = [(left, 1), (right, 4)]
    ok = lambda s: sum(i in left for i in s) == 1 and 6 in s
    sets = _feasible_sets(16, k, ok)
    best, bset = _best(Gi, sets, "dopt")
    p = place_sensors(net, k, regions=regions, fixed=[6])
    S = p.accessible.tolist()
    assert sum(i in left for i in S) == 1 and 6 in S
    tol = max(_tol(Gi, "dopt", bset), _tol(Gi, "dopt", S))
    assert p.value <= best + tol and p.bound >= best - tol
    # every method keeps the constraints
    for method in ("greedy", "relaxation", "first", "random", "spread"):
        for crit in ("dopt", "eopt", "trace"):
            if method == "relaxation" and crit == "trace":
                continue
            r = place_sensors(net, k, criterion=crit, method=method, regions=regions, seed=1,
                              min_distance=0.3, cost=COST, budget=7.0)
            S = r.accessible.numpy()
            assert sum(i in left for i in S) == 1 and COST[S].sum() <= 7.0
            X = net.positions.numpy()
            assert all(np.hypot(*(X[a] - X[b])) >= 0.3 for a, b in itertools.combinations(S, 2))


@pytest.mark.parametrize("kwargs,constraint,match", [
    ({"cost": COST, "budget": 1.0}, "budget", "budget=1 is below the cost of the cheapest"),
    ({"budget": 3}, "budget", "budget=3 is below"),  # unit costs, k = 4
    ({"min_distance": 0.9}, "min_distance", "min_distance=0.9"),
    ({"min_distance": 5, "distance": "hops"}, "min_distance", "min_distance=5"),
    ({"min_distance": 0.3, "fixed": [0, 1]}, "min_distance", "fixed robots 0 and 1"),
    ({"regions": [([0, 1, 2], 4)]}, "regions", "regions\\[0\\] must give 4"),
    ({"regions": [([0, 1], 1), ([2, 3], 2)], "fixed": [0, 1]}, "regions", "fixed robots"),
    ({"regions": [(list(range(16)), 3)]}, "regions", "counts must add up to k"),
])
def test_infeasible_constraints_refused_before_the_search(monkeypatch, kwargs, constraint, match):
    def boom(*a, **k):
        raise AssertionError("the search started")

    monkeypatch.setattr(core, "_modal_bases", boom)  # nothing is built before the check
    t0 = time.perf_counter()
    with pytest.raises(InfeasibleConstraintError, match=match) as e:
        place_sensors(tf.grid(4), 4, **kwargs)
    assert e.value.constraint == constraint and isinstance(e.value, ValueError)
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.parametrize("kwargs,exc,match", [
    ({"cost": COST}, ValueError, "cost= needs budget="),
    ({"cost": COST[:5], "budget": 3.0}, ValueError, "one number per robot"),
    ({"cost": -COST, "budget": 3.0}, ValueError, "finite and >= 0"),
    ({"budget": "3"}, TypeError, "budget must be a number"),
    ({"min_distance": -1.0}, ValueError, "min_distance must be a finite number > 0"),
    ({"min_distance": 0.3, "distance": "manhattan"}, ValueError, "unknown distance"),
    ({"regions": [([0, 1], 1), ([1, 2], 1)]}, ValueError, "disjoint"),
    ({"regions": [([0, 1], -1)]}, ValueError, "count must be an integer"),
    ({"regions": [[0, 1]]}, ValueError, "must be a \\(robots, count\\) pair"),
    ({"min_distance": 0.3, "lazy": True}, ValueError, "lazy=True is not available"),
])
def test_bad_constraint_input(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        place_sensors(tf.grid(4), 4, **kwargs)


# ------------------------------------------------------------------ feasibility, exactly
def _random_swarm(seed, n):
    from torchfield.placement.constraints import Constraints  # noqa: F401  (imported by callers)

    rng = np.random.default_rng(seed)
    pos = rng.random((n, 2))
    net = tf.from_edges([(i, i + 1) for i in range(n - 1)], n, positions=pos)
    return rng, net, pos


def _max_packing(pos, d):
    """The most robots pairwise >= d apart, by trying every subset (largest first)."""
    n = len(pos)
    D = np.sqrt(((pos[:, None] - pos[None]) ** 2).sum(-1))
    for size in range(n, 0, -1):
        for s in itertools.combinations(range(n), size):
            if all(D[a, b] >= d for a, b in itertools.combinations(s, 2)):
                return size
    return 0


@pytest.mark.parametrize("seed", range(40))
def test_the_packing_bound_is_at_least_the_largest_packing(seed):
    """The occupied cells of side d / sqrt(2) bound the number of robots pairwise >= d apart
    (two robots in one cell are closer than d); checked against every subset of 9 robots."""
    from torchfield.placement.constraints import Constraints

    rng, net, pos = _random_swarm(seed, 9)
    d = float(rng.uniform(0.15, 0.7))
    c = Constraints(net, 1, list(range(9)), [], min_distance=d)
    free = list(range(9))
    assert c._packing_upper(free, c.conflict[np.ix_(free, free)]) >= _max_packing(pos, d)


@pytest.mark.parametrize("seed", range(10))
def test_the_packing_bound_holds_on_hexagonal_packings(seed):
    """36 robots on a hexagonal lattice of spacing d (1 + 1e-6), rotated and shifted at random:
    all 36 are pairwise >= d apart, the densest packing there is; the bound must reach 36."""
    from torchfield.placement.constraints import Constraints

    rng = np.random.default_rng(seed)
    d = 0.1
    hexagonal = np.array([[i + 0.5 * (j % 2), j * np.sqrt(3) / 2] for i in range(6)
                          for j in range(6)]) * d * (1 + 1e-6)
    th = rng.uniform(0, np.pi / 3)
    pos = hexagonal @ np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
    pos += rng.uniform(0.2, 0.3, 2)
    net = tf.from_edges([(i, i + 1) for i in range(35)], 36, positions=pos)
    c = Constraints(net, 1, list(range(36)), [], min_distance=d)
    assert not c.conflict.any()  # the case: every pair at least d apart
    free = list(range(36))
    assert c._packing_upper(free, c.conflict) >= 36


def _brute_feasible(c, n, k, fixed, cost, budget, regions):
    for s in itertools.combinations(range(n), k):
        if not set(fixed) <= set(s):
            continue
        if c.conflict is not None and c.conflict[np.ix_(s, s)].any():
            continue
        if budget is not None and float(cost[list(s)].sum()) > budget:
            continue
        if regions and any(sum(1 for j in s if j in m) != q for m, q in regions):
            continue
        return True
    return False


@pytest.mark.parametrize("seed", [*range(60), 72, 140])  # 72, 140: both greedy orders fail
def test_constraints_are_refused_exactly_when_no_set_meets_them(seed):
    """Random small problems (min_distance, budget, regions, fixed robots): the check refuses
    exactly the infeasible ones (against every k-set), and its witness meets them all. Seeds
    72 and 140 are feasible problems that only the depth-first search solves."""
    from torchfield.placement.constraints import Constraints

    n = 9
    rng, net, pos = _random_swarm(1000 + seed, n)
    k = int(rng.integers(2, 5))
    d = float(rng.uniform(0.2, 0.6))
    cost = rng.uniform(0.5, 2.0, n) if rng.random() < 0.5 else None
    budget = float(rng.uniform(0.5, 2.0) * k) if cost is not None else None
    regions = None
    if rng.random() < 0.5:
        perm = rng.permutation(n)
        regions = [(sorted(perm[:3].tolist()), int(rng.integers(0, 3))),
                   (sorted(perm[3:6].tolist()), int(rng.integers(0, 2)))]
    fixed = [int(rng.integers(n))] if rng.random() < 0.3 else []
    feasible = _brute_feasible(Constraints(net, 1, list(range(n)), [], min_distance=d),
                               n, k, fixed, cost, budget, regions)
    try:
        c = Constraints(net, k, list(range(n)), fixed, cost=cost, budget=budget, min_distance=d,
                        regions=regions)
    except InfeasibleConstraintError as e:
        assert not feasible, f"refused a feasible problem: {e}"
        assert "may still exist" not in str(e)  # 9 robots: the search is exhaustive
        return
    assert feasible
    assert c.satisfied(c.witness) and set(fixed) <= set(c.witness)
    assert c.complete(list(fixed)) is not None


def test_a_feasible_spacing_the_label_order_greedy_misses_is_placed():
    """Robot 0 in the middle conflicts with both ends; the ends are far enough apart. Taking
    robots in label order finds no pair; the set {1, 2} exists and is placed."""
    pos = [[0.5, 0.0], [0.0, 0.0], [1.0, 0.0]]
    net = tf.from_edges([(0, 1), (0, 2)], 3, positions=pos)
    p = place_sensors(net, 2, min_distance=0.6, T=5.0, rate=10.0)
    assert sorted(p.accessible.tolist()) == [1, 2]


def test_a_search_that_gives_up_says_the_set_may_still_exist(monkeypatch):
    """Greedy completions failing and the depth-first search cut to 2 nodes: the problem is
    undecided, and the refusal says so (and names the constraints)."""
    import torchfield.placement.constraints as cons
    from torchfield.placement.constraints import Constraints

    monkeypatch.setattr(cons, "SEARCH_NODES", 2)
    monkeypatch.setattr(Constraints, "_greedy_complete", lambda self, S, order=None: None)
    _, net, _ = _random_swarm(7, 30)
    with pytest.raises(InfeasibleConstraintError,
                       match=r"min_distance=0.1 .*gave up after 2 steps.*may still exist") as e:
        Constraints(net, 4, list(range(30)), [], min_distance=0.1)
    assert e.value.constraint == "together"
    monkeypatch.setattr(cons, "SEARCH_NODES", 10**5)  # searched to the end: a set exists
    assert Constraints(net, 4, list(range(30)), [], min_distance=0.1).witness is not None


def test_robots_exactly_min_distance_apart_are_far_enough():
    """grid(10)'s spacing 0.1 comes out a few ulps either side of 0.1; at min_distance = 0.1
    every robot may be read (the proximity rule's relative tolerance), at 0.1 (1 + 1e-6) none
    of the lattice neighbours together."""
    from torchfield.placement.constraints import Constraints

    net = tf.grid(10)
    c = Constraints(net, 100, list(range(100)), [], min_distance=0.1)
    assert not c.conflict.any() and sorted(c.witness) == list(range(100))
    strict = Constraints(net, 50, list(range(100)), [], min_distance=0.1 * (1 + 1e-6))
    assert {tuple(e) for e in np.argwhere(np.triu(strict.conflict)).tolist()} == \
        {tuple(e) for e in net.edges.tolist()}
