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
import torchfield.placement._core as core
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
