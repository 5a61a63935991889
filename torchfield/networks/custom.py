"""Networks of your own (SPEC §1): :func:`from_edges` from an edge list on robots
``0..n-1``, :func:`from_networkx` from a networkx graph; both refuse a bad weight naming its
edge.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .geometry import _canonical
from .network import Network, _positive_int

_F64 = torch.float64


def _weight_message(edge: str, w: float, count: int = 1) -> str:
    more = f" ({count} edges in all)" if count > 1 else ""
    why = (" (a graph Laplacian needs weights >= 0, and a zero-weight edge is no edge: leave it out)"
           if math.isfinite(w) else "")
    return f"edge {edge} has weight {w:g}{more}: edge weights must be finite and > 0{why}"


def from_edges(edges, n: int, weights=None, positions=None, name: str = "custom",
               allow_empty: bool = False) -> Network:
    """A network from an edge list ``[(i, j), ...]`` on robots ``0..n-1``, optionally weighted.

    Duplicate edges (in either direction) are rejected, as are self-loops, out-of-range
    indices and non-positive weights. Without ``positions`` robots sit on a line.

    Parameters
    ----------
    edges : array-like (E, 2)
        Integer robot labels, each undirected edge once (either direction).
    n : int
        Number of robots (>= 1).
    weights : array-like (E,), optional
        Edge weights, finite and > 0 (default 1).
    positions : array-like (n, 2), optional
        Robot positions, finite, in any units (e.g. metres; default: the unit square). The
        positions only place robots on maps and in fields; the Laplacian depends on the
        links alone. Functions that assume the unit square (``gaussian_field``'s default
        domain) say so.
    name : str
        Name of the network (default ``"custom"``).
    allow_empty : bool
        Accept an empty edge list: robots out of range of each other, as an interval of a
        switching schedule (:func:`~torchfield.schedule.switching`) may have. Default False.

    Returns
    -------
    Network
        Kind ``"general"``.

    Raises
    ------
    TypeError
        If an endpoint is not an integer label.
    ValueError
        On an empty edge list, an endpoint outside ``0..n-1``, a self-loop, a duplicate edge,
        a bad weight, or ``weights``/``positions`` of the wrong shape.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.from_edges([(0, 1), (1, 2)], n=3, weights=[1.0, 2.0])
    >>> net.laplacian(layout="dense").tolist()
    [[1.0, -1.0, 0.0], [-1.0, 3.0, -2.0], [0.0, -2.0, 2.0]]
    """
    n = _positive_int(n, "number of robots n", 1)
    raw = np.asarray(edges)
    if raw.size:
        if raw.dtype.kind not in "iuf":
            raise TypeError(f"edge endpoints must be integer robot labels, got {raw.dtype} values")
        flat = raw.reshape(-1).astype(float)
        frac = ~np.isfinite(flat) | (flat != np.round(flat))
        if frac.any():
            raise TypeError("edge endpoints must be integer robot labels; got non-integer values "
                            f"such as {flat[frac][:3].tolist()}")
        if flat.size % 2:
            raise ValueError(f"edges must be pairs (i, j); got {flat.size} endpoint values")
    e = torch.as_tensor(raw.astype(np.int64).reshape(-1, 2))
    if e.numel() == 0 and not allow_empty:
        raise ValueError("a network needs at least one edge (got an empty edge list; robots out of "
                         "range of each other, inside a schedule, take allow_empty=True)")
    if (e < 0).any() or (e >= n).any():
        raise ValueError(f"edge endpoints must lie in 0..{n - 1}")
    if (e[:, 0] == e[:, 1]).any():
        raise ValueError("self-loops are not allowed in a communication graph")
    e = _canonical(e)
    if len(torch.unique(e, dim=0)) != len(e):
        raise ValueError("duplicate edges in the edge list")
    if weights is None:
        w = torch.ones(len(e), dtype=_F64)
    else:
        w = torch.as_tensor(np.asarray(weights, dtype=np.float64))
        if w.shape != (len(e),):
            raise ValueError(f"weights must have shape ({len(e)},), got {tuple(w.shape)}")
        bad = ~(torch.isfinite(w) & (w > 0))
        if bad.any():
            first = int(bad.nonzero()[0, 0])
            i, j = (int(x) for x in raw.astype(np.int64).reshape(-1, 2)[first])
            raise ValueError(_weight_message(f"({i}, {j})", float(w[first]), int(bad.sum())))
    if positions is None:
        pos = torch.stack([(torch.arange(n, dtype=_F64) + 0.5) / n, torch.full((n,), 0.5, dtype=_F64)], 1)
    else:
        pos = torch.as_tensor(np.asarray(positions, dtype=np.float64))
        if pos.shape != (n, 2):
            raise ValueError(f"positions must have shape ({n}, 2), got {tuple(pos.shape)}")
        if not torch.isfinite(pos).all():
            raise ValueError(f"positions contain {int((~torch.isfinite(pos)).any(1).sum())} robot(s) "
                             "with NaN or inf coordinates")
    return Network(n, e, w, pos, name, "general", ())


def from_networkx(g, weight: str = "weight", pos: str = "pos", name: str | None = None,
                  directed: str = "error") -> Network:
    """A network from a ``networkx`` graph; nodes are relabelled ``0..n-1`` in ``g.nodes`` order.

    Edge attribute ``weight`` (default 1) and node attribute ``pos`` (optional) are used. The
    consensus model needs an undirected graph: a directed one is refused unless
    ``directed="symmetrize"``, which joins i and j when either edge exists (weights of the
    two directions summed). Every weight must be finite and > 0 (a Laplacian needs
    ``w >= 0``; one direction of a symmetrised pair may be 0); a bad one is refused naming its
    edge, before any two directions are summed.

    Needs the optional ``networkx`` package (``pip install torchfield[graphs]``).

    Parameters
    ----------
    g : networkx.Graph or networkx.DiGraph
        The graph; multigraphs are refused.
    weight : str
        Edge attribute holding the weight (default ``"weight"``; missing means 1).
    pos : str
        Node attribute holding the position (default ``"pos"``; used only if every node has it).
    name : str, optional
        Name of the network (default ``"networkx(n)"``).
    directed : str
        ``"error"`` (default) or ``"symmetrize"``, for a directed ``g``.

    Returns
    -------
    Network
        Kind ``"general"``, as built by :func:`from_edges`.

    Raises
    ------
    ValueError
        On a directed graph with ``directed="error"``, a multigraph, a weight that is not a
        finite number > 0, or any input :func:`from_edges` refuses.

    Examples
    --------
    >>> import networkx as nx, torchfield as tf
    >>> net = tf.from_networkx(nx.cycle_graph(5))
    >>> net, net.kind
    (Network(networkx(5), n=5, edges=5), 'general')
    """
    if directed not in ("error", "symmetrize"):
        raise ValueError(f"directed must be 'error' or 'symmetrize', got {directed!r}")
    if g.is_directed():
        if directed == "error":
            raise ValueError("the graph is directed, but the consensus Laplacian needs an undirected "
                             "one; pass directed='symmetrize' to join i and j when either edge exists")
        sym = {}
        for u, v, d in g.edges(data=True):
            # Check each direction before the two are summed: 2.0 and -1.5 must not pass as 0.5.
            w = _edge_weight(u, v, d, weight, allow_zero=True)  # 0 one way, > 0 the other: fine
            key = (u, v) if (u, v) in sym or (v, u) not in sym else (v, u)
            sym[key] = sym.get(key, 0.0) + w
        import networkx as nx

        h = nx.Graph()
        h.add_nodes_from(g.nodes(data=True))
        h.add_weighted_edges_from(((u, v, w) for (u, v), w in sym.items()), weight=weight)
        g = h
    if g.is_multigraph():
        raise ValueError("multigraphs are not supported: merge parallel edges into one weighted edge")
    nodes = list(g.nodes)
    index = {v: i for i, v in enumerate(nodes)}
    edges = [(index[u], index[v]) for u, v in g.edges]
    weights = [_edge_weight(u, v, d, weight) for u, v, d in g.edges(data=True)]
    have_pos = all(pos in g.nodes[v] for v in nodes)
    positions = [g.nodes[v][pos] for v in nodes] if have_pos else None
    return from_edges(edges, len(nodes), weights, positions, name or f"networkx({len(nodes)})")


def _edge_weight(u, v, data: dict, key: str, allow_zero: bool = False) -> float:
    """The weight of networkx edge (u, v): a finite number > 0 (>= 0 with ``allow_zero``), or a
    ValueError naming the edge."""
    raw = data.get(key, 1.0)
    try:
        w = float(raw)
    except (TypeError, ValueError):
        raise ValueError(f"edge ({u!r}, {v!r}) has a {key!r} attribute {raw!r} that is not a number") from None
    if not (math.isfinite(w) and (w > 0 or (allow_zero and w == 0))):
        raise ValueError(_weight_message(f"({u!r}, {v!r})", w))
    return w
