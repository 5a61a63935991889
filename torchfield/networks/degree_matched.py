"""Degree-matched random graphs: :func:`configuration_model` (a given degree sequence),
:func:`random_regular` (every degree d) and :func:`watts_strogatz` (a network's edges
rewired at random, its edge count kept).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .custom import from_edges
from .network import Network, _positive_int


def _simple_from_stubs(stubs: np.ndarray, rng) -> np.ndarray | None:
    """Pair the stubs at random; the edge list (E, 2), or None on a self-loop or repeated pair."""
    rng.shuffle(stubs)
    e = np.sort(stubs.reshape(-1, 2), axis=1)
    if (e[:, 0] == e[:, 1]).any() or len(np.unique(e, axis=0)) != len(e):
        return None
    return e


def configuration_model(degrees, seed: int = 0, positions=None, connected: bool = True,
                        max_tries: int = 10_000, name: str | None = None) -> Network:
    """A uniformly random simple graph with the given degree sequence (robot i gets degree
    ``degrees[i]``): stubs paired at random, redrawn (same seeded stream) until the graph has no
    self-loop, no repeated edge and, with ``connected=True``, one component.

    ``positions`` (N, 2) keeps the robots where another network has them (e.g.
    ``configuration_model(grid(10).degrees, positions=grid(10).positions)``: the grid's robots
    and degrees, wired at random); default: on a line.

    Parameters
    ----------
    degrees : sequence of int or Tensor (N,)
        Degree of each robot (>= 0; their sum must be even).
    seed : int
        Seed of the pairing (default 0).
    positions : array-like (N, 2), optional
        Robot positions.
    connected : bool
        Redraw until the graph is connected (default True).
    max_tries : int
        Most draws before giving up (default 10000).
    name : str, optional
        Name of the network.

    Returns
    -------
    Network
        Kind ``"general"``, each robot with exactly its degree.

    Raises
    ------
    ValueError
        On an invalid degree sequence (odd sum, a degree >= N, a degree 0 with
        ``connected=True``), or when no admissible graph is drawn in ``max_tries``.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> base = tf.grid(3)
    >>> net = tf.configuration_model(base.degrees, seed=0, positions=base.positions)
    >>> torch.equal(net.degrees, base.degrees), net.is_connected
    (True, True)
    """
    d = np.asarray(torch.as_tensor(degrees).round().long() if isinstance(degrees, torch.Tensor)
                   else degrees)
    if d.ndim != 1 or d.size < 2 or d.dtype.kind not in "iuf" or (d != np.round(d)).any() or (d < 0).any():
        raise ValueError("degrees must be a 1-D list of integers >= 0 with at least 2 robots")
    d = d.astype(np.int64)
    n = int(d.size)
    if d.sum() % 2:
        raise ValueError(f"the degrees sum to {int(d.sum())}, an odd number: no graph has them")
    if d.max() >= n:
        raise ValueError(f"a degree of {int(d.max())} needs more than the {n} robots")
    if connected and (d == 0).any():
        raise ValueError("a robot of degree 0 cannot be connected; pass connected=False")
    rng = np.random.default_rng(int(seed))
    stubs = np.repeat(np.arange(n), d)
    label = name or f"config(n={n},seed={seed})"
    for _ in range(int(max_tries)):
        e = _simple_from_stubs(stubs.copy(), rng)
        if e is None:
            continue
        net = from_edges(e, n, positions=positions, name=label)
        if not connected or net.is_connected:
            return net
    raise ValueError(f"no {'connected ' if connected else ''}simple graph with this degree sequence in "
                     f"{max_tries} draws; pass connected=False or raise max_tries")


def random_regular(n: int, d: int, seed: int = 0, positions=None, connected: bool = True,
                   max_tries: int = 10_000) -> Network:
    """A uniformly random simple d-regular graph on n robots (``n d`` even), connected by default
    (:func:`configuration_model` with every degree d).

    Parameters
    ----------
    n : int
        Number of robots (>= 2).
    d : int
        Degree of every robot (>= 1, < n, with ``n d`` even).
    seed : int
        Seed of the pairing (default 0).
    positions : array-like (n, 2), optional
        Robot positions.
    connected : bool
        Redraw until the graph is connected (default True).
    max_tries : int
        Most draws before giving up (default 10000).

    Returns
    -------
    Network
        Kind ``"general"``.

    Raises
    ------
    ValueError
        As :func:`configuration_model`, or if ``n`` or ``d`` is not a positive integer.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.random_regular(8, 3, seed=0)
    >>> net.num_edges, net.degrees.unique().tolist(), net.is_connected
    (12, [3.0], True)
    """
    n = _positive_int(n, "number of robots n", 2)
    d = _positive_int(d, "degree d", 1)
    return configuration_model([d] * n, seed, positions, connected, max_tries,
                               name=f"rr(n={n},d={d},seed={seed})")


def watts_strogatz(base: Network, p: float, seed: int = 0, connected: bool = True,
                   max_tries: int = 1000) -> Network:
    """Watts-Strogatz rewiring of a network (a ring or a torus in the original model): each edge
    ``(i, j)`` in turn, with probability ``p``, keeps ``i`` and moves its other end to a robot
    drawn uniformly among those not yet joined to ``i``. The number of edges and the mean degree
    are kept; positions are the base network's. Redrawn until connected (``connected=True``).

    Parameters
    ----------
    base : Network
        The network to rewire.
    p : float
        Rewiring probability per edge, ``0 <= p <= 1``.
    seed : int
        Seed of the rewiring (default 0).
    connected : bool
        Redraw until the graph is connected (default True).
    max_tries : int
        Most draws before giving up (default 1000).

    Returns
    -------
    Network
        Kind ``"general"``, with unit weights and the base network's positions.

    Raises
    ------
    ValueError
        If ``p`` is outside [0, 1], or no connected rewiring is drawn in ``max_tries``.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.watts_strogatz(tf.ring(10), p=0.2, seed=0)
    >>> net.num_edges, float(net.degrees.mean()), net.is_connected
    (10, 2.0, True)
    """
    p = float(p)
    if not 0.0 <= p <= 1.0 or math.isnan(p):
        raise ValueError(f"rewiring probability p must satisfy 0 <= p <= 1, got {p}")
    n = base.n
    rng = np.random.default_rng(int(seed))
    base_e = base.edges.numpy()
    for _ in range(int(max_tries)):
        adj = [set() for _ in range(n)]
        for i, j in base_e:
            adj[i].add(j)
            adj[j].add(i)
        edges = [tuple(e) for e in base_e.tolist()]
        for idx, (i, j) in enumerate(edges):
            if rng.random() >= p:
                continue
            choices = np.setdiff1d(np.arange(n), [i, *adj[i]])
            if choices.size == 0:
                continue
            k = int(rng.choice(choices))
            adj[i].discard(j)
            adj[j].discard(i)
            adj[i].add(k)
            adj[k].add(i)
            edges[idx] = (i, k)
        net = from_edges(edges, n, positions=base.positions, name=f"ws({base.name},p={p:g},seed={seed})")
        if not connected or net.is_connected:
            return net
    raise ValueError(f"no connected rewiring of {base.name} with p={p:g} in {max_tries} draws")
