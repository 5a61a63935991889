"""Communication networks of a robot swarm (SPEC §1).

A :class:`Network` is a small immutable value: the number of robots ``n``, an
undirected weighted edge list, robot ``positions`` (on the unit square for the generated
families, in the caller's units for :func:`from_edges`), and, for
the lattice families, the analytic spectrum and the shape that lets the
propagators diagonalise the Laplacian with a DCT or an FFT (SPEC §4).

Constructors: :func:`chain`, :func:`grid`, :func:`ring`, :func:`torus`,
:func:`random_geometric`, :func:`from_edges`, :func:`from_networkx`, and the degree-matched
random graphs :func:`random_regular`, :func:`configuration_model`, :func:`watts_strogatz`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from .memory import check_memory, estimate_bytes

__all__ = [
    "Network",
    "chain",
    "configuration_model",
    "cycle_eigenvalues",
    "from_edges",
    "from_networkx",
    "grid",
    "path_eigenvalues",
    "random_geometric",
    "random_regular",
    "ring",
    "torus",
    "watts_strogatz",
]

_F64 = torch.float64

#: The proximity rule's tolerance: robots whose distance is within ``RADIUS_RTOL * radius`` of
#: the radius are *at* the radius (SPEC §9). Positions computed in floating point put robots
#: that are meant to be exactly ``r`` apart a few ulps off it (on ``grid(10)`` the spacing
#: ``0.1`` comes out as ``0.10000000000000003`` for some pairs); 1e-9 is far above that
#: rounding and far below any distance that matters physically.
RADIUS_RTOL = 1e-9


def within_radius(d, radius: float, strict: bool = False):
    """The proximity rule on distances ``d`` (array or tensor, area units): which pairs link.

    ``strict=False`` (unit-disk links): ``d <= radius (1 + RADIUS_RTOL)``, robots at the
    radius are linked. ``strict=True`` (a weight that falls to 0 at the radius):
    ``d < radius (1 - RADIUS_RTOL)``, robots at the radius are not. Used by
    :func:`random_geometric` and :func:`~torchfield.motion.proximity_schedule` alike.
    """
    if strict:
        return d < radius * (1.0 - RADIUS_RTOL)
    return d <= radius * (1.0 + RADIUS_RTOL)


def _proximity_edges(pos: torch.Tensor, radius: float) -> torch.Tensor:
    """Edges (E, 2), ``i < j`` in lexicographic order, of the robots ``pos`` (n, 2) that the
    proximity rule links; distances ``sqrt(dx^2 + dy^2)`` computed pair by pair (cdist's
    matrix-product shortcut rounds a distance by far more than the rule's tolerance)."""
    n = len(pos)
    d = torch.cdist(pos, pos, compute_mode="donot_use_mm_for_euclid_dist")
    i, j = torch.triu_indices(n, n, offset=1)
    keep = within_radius(d[i, j], radius)
    return torch.stack([i[keep], j[keep]], 1)


def path_eigenvalues(n: int, dtype=_F64, device=None) -> torch.Tensor:
    """Laplacian eigenvalues of the path graph P_n, ``4 sin^2(pi j / 2n)``, j = 0..n-1 (ascending)."""
    j = torch.arange(n, dtype=dtype, device=device)
    return 4.0 * torch.sin(math.pi * j / (2 * n)) ** 2


def cycle_eigenvalues(n: int, dtype=_F64, device=None) -> torch.Tensor:
    """Laplacian eigenvalues of the cycle C_n in FFT-bin order, ``4 sin^2(pi j / n)``, j = 0..n-1."""
    j = torch.arange(n, dtype=dtype, device=device)
    return 4.0 * torch.sin(math.pi * j / n) ** 2


@dataclass(frozen=True, eq=False)
class Network:
    """An undirected, weighted communication graph on ``n`` robots.

    Attributes
    ----------
    n : int
        Number of robots N.
    edges : LongTensor (E, 2)
        Each undirected edge once, ``edges[e, 0] < edges[e, 1]``.
    weights : Tensor (E,), float64
        Positive edge weights (1 for the unweighted families).
    positions : Tensor (N, 2), float64
        Robot positions (x east, y north), SPEC §1: on the unit square for the generated
        networks; in the caller's units (e.g. metres) for :func:`from_edges`.
    name : str
        Human-readable name, e.g. ``"grid(10x10)"``.
    kind : str
        ``"chain"``, ``"grid"``, ``"ring"``, ``"torus"`` or ``"general"``. The lattice
        kinds have an analytic spectrum and a fast exact propagator.
    shape : tuple of int
        Lattice shape: ``(n,)`` for chain/ring, ``(l1, l2)`` for grid/torus
        (``l1`` robots per row along x, ``l2`` rows along y), ``()`` otherwise.

    Lattices build ``edges``, ``weights`` and ``positions`` on first use: the spectral
    analysis of a 10^8-robot grid needs only its shape, not 3 GB of edge list.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.grid(4)
    >>> net.n, net.kind, net.is_lattice, net.num_edges
    (16, 'grid', True, 24)
    >>> net.ratio(0.25).tolist(), net.laplacian(layout="dense").sum().item()
    ([0, 1, 2, 3], 0.0)
    """

    n: int
    _edges: torch.Tensor | None
    _weights: torch.Tensor | None
    _positions: torch.Tensor | None
    name: str
    kind: str = "general"
    shape: tuple = ()
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def _lazy(self, key: str, build):
        value = getattr(self, "_" + key)
        if value is None:
            value = self._cache.get(key)
            if value is None:
                value = self._cache[key] = build()
        return value

    @property
    def edges(self) -> torch.Tensor:
        return self._lazy("edges", lambda: _LATTICE_EDGES[self.kind](*_check_lattice(self, "edges")))

    @property
    def weights(self) -> torch.Tensor:
        return self._lazy("weights", lambda: torch.ones(len(self.edges), dtype=_F64))

    @property
    def positions(self) -> torch.Tensor:
        return self._lazy("positions",
                          lambda: _LATTICE_POSITIONS[self.kind](*_check_lattice(self, "positions")))

    # ------------------------------------------------------------------ matrices
    def laplacian(self, dtype=_F64, device=None, layout: str = "sparse") -> torch.Tensor:
        """The graph Laplacian ``L = Delta - A`` (N, N).

        ``layout="sparse"`` (default) gives a coalesced ``torch.sparse_coo_tensor``;
        ``layout="csr"`` a sparse CSR tensor; ``layout="dense"`` a strided tensor.
        """
        e = self.edges
        i, j = e[:, 0], e[:, 1]
        w = self.weights.to(dtype)
        deg = torch.zeros(self.n, dtype=dtype).index_add_(0, i, w).index_add_(0, j, w)
        diag = torch.arange(self.n)
        rows = torch.cat([i, j, diag])
        cols = torch.cat([j, i, diag])
        vals = torch.cat([-w, -w, deg])
        L = torch.sparse_coo_tensor(torch.stack([rows, cols]), vals, (self.n, self.n),
                                    check_invariants=False).coalesce()
        L = L.to(device) if device is not None else L
        if layout == "sparse":
            return L
        if layout == "csr":
            return to_csr(L)
        if layout == "dense":
            check_memory(estimate_bytes(self.n, self.n, itemsize=torch.finfo(dtype).bits // 8),
                         f"the dense {self.n} x {self.n} Laplacian of {self.name}",
                         hint="use layout='sparse' or 'csr'")
            return L.to_dense()
        raise ValueError(f"unknown layout {layout!r}; expected 'sparse', 'csr' or 'dense'")

    def dense_laplacian(self, dtype=_F64, device=None) -> torch.Tensor:
        """The Laplacian as a dense (N, N) tensor."""
        return self.laplacian(dtype, device, layout="dense")

    @property
    def degrees(self) -> torch.Tensor:
        """Weighted degree of each robot, (N,) float64."""
        w = self.weights
        return (
            torch.zeros(self.n, dtype=w.dtype)
            .index_add_(0, self.edges[:, 0], w)
            .index_add_(0, self.edges[:, 1], w)
        )

    @property
    def num_edges(self) -> int:
        if self._edges is None and self.is_lattice:  # without building a lazy edge list
            if self.kind in ("chain", "ring"):
                return self.n - (self.kind == "chain")
            l1, l2 = self.shape
            return 2 * self.n if self.kind == "torus" else (l1 - 1) * l2 + l1 * (l2 - 1)
        return int(self.edges.shape[0])

    # -------------------------------------------------------------- structure
    def components(self) -> int:
        """Number of connected components."""
        if self.is_lattice:  # connected by construction (and N may be too large for labels)
            return 1
        return int(self.component_labels().max()) + 1

    def component_labels(self) -> torch.Tensor:
        """(N,) long: each robot's connected component, numbered 0, 1, ... (cached)."""
        if "labels" not in self._cache:
            if self.is_lattice:  # connected by construction
                labels = np.zeros(self.n, dtype=np.int64)
            else:
                from scipy.sparse import coo_matrix
                from scipy.sparse.csgraph import connected_components

                e = self.edges.numpy()
                A = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(self.n, self.n))
                labels = connected_components(A, directed=False)[1]
            self._cache["labels"] = torch.as_tensor(labels, dtype=torch.long)
        return self._cache["labels"]

    @property
    def is_connected(self) -> bool:
        return self.components() == 1

    @property
    def is_lattice(self) -> bool:
        """True for chain, grid, ring and torus: analytic spectrum, DCT/FFT propagator."""
        return self.kind in ("chain", "grid", "ring", "torus")

    @property
    def is_weighted(self) -> bool:
        if self._weights is None and self.is_lattice:
            return False
        return bool((self.weights != 1).any())

    def analytic_eigenvalues(self, dtype=_F64, device=None) -> torch.Tensor | None:
        """Laplacian eigenvalues in the lattice's natural mode order, or ``None`` for general graphs.

        chain(n): ``lambda_j = 4 sin^2(pi j / 2n)``; grid(l1, l2): mode ``(b, a)`` at flat index
        ``b*l1 + a`` has ``lambda_a(l1) + lambda_b(l2)`` (SPEC §4); ring and torus the same with
        the cycle spectrum in FFT-bin order. Not sorted: the order matches the transform.
        """
        if self.kind == "chain":
            return path_eigenvalues(self.n, dtype, device)
        if self.kind == "ring":
            return cycle_eigenvalues(self.n, dtype, device)
        if self.kind in ("grid", "torus"):
            l1, l2 = self.shape
            f = path_eigenvalues if self.kind == "grid" else cycle_eigenvalues
            return (f(l2, dtype, device)[:, None] + f(l1, dtype, device)[None, :]).reshape(-1)
        return None

    def eigenvalues(self, dtype=_F64, device=None) -> torch.Tensor:
        """All Laplacian eigenvalues, ascending (N,): analytic where known, else ``eigvalsh``."""
        lam = self.analytic_eigenvalues(dtype, device)
        if lam is None:
            lam = torch.linalg.eigvalsh(self.dense_laplacian(dtype, device))
        return torch.sort(lam).values

    # ------------------------------------------------------------ accessible sets
    def first(self, k: int) -> torch.Tensor:
        """The first ``k`` robots ``0..k-1`` (SPEC §1: the paper's yellow region)."""
        _check_k(k, self.n)
        return torch.arange(int(k))

    def ratio(self, rho: float) -> torch.Tensor:
        """The first ``round(rho * N)`` robots (at least 1), for a sensor ratio ``0 < rho <= 1``."""
        return self.first(sensor_count(rho, self.n))

    def random(self, k: int, seed: int = 0) -> torch.Tensor:
        """``k`` distinct robots drawn uniformly with a seeded generator, sorted."""
        _check_k(k, self.n)
        g = torch.Generator().manual_seed(int(seed))
        return torch.sort(torch.randperm(self.n, generator=g)[: int(k)]).values

    def __repr__(self) -> str:
        return f"Network({self.name}, n={self.n}, edges={self.num_edges})"


def to_csr(L: torch.Tensor) -> torch.Tensor:
    """COO -> CSR, silencing torch's "sparse CSR support is in beta" warning (it is what we want)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return L.to_sparse_csr()


def sensor_count(rho: float, n: int) -> int:
    """``k = round(rho * N)``, at least 1 (SPEC §1); halves round to even, as Python's ``round``."""
    rho = float(rho)
    if not (0.0 < rho <= 1.0) or math.isnan(rho):
        raise ValueError(f"sensor ratio must satisfy 0 < ratio <= 1, got {rho}")
    return max(1, round(rho * n))


def _check_k(k, n):
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) and not (
        isinstance(k, float) and float(k).is_integer()
    ):
        raise TypeError(f"number of accessible robots k must be an integer, got {k!r}")
    if not 1 <= int(k) <= n:
        raise ValueError(f"number of accessible robots k must satisfy 1 <= k <= N={n}, got {k}")


def _positive_int(value, what: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or int(value) != value or int(value) < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_lattice(net: Network, what: str) -> tuple:
    """Refuse (MemoryLimitError) a lattice's edge list or positions too large to build; returns
    the shape. Edges: an int64 pair per edge, with the index grid, the stacked pairs and their
    sorted copy alive at once; positions: two float64 per robot, meshgrid and stack."""
    n = net.n
    if what == "edges":
        nbytes = estimate_bytes(n) + estimate_bytes(2 * n, 2, copies=3)
    else:
        nbytes = estimate_bytes(n, 2, copies=3)
    check_memory(nbytes, f"the {what} of {net.name} ({n} robots)",
                 hint="its spectral analysis needs only the shape; build fewer robots for a simulation")
    return net.shape


def _lattice_positions(l1: int, l2: int) -> torch.Tensor:
    """Cell centres of an l1 x l2 lattice on the unit square, row-major (SPEC §1)."""
    r, c = torch.meshgrid(torch.arange(l2, dtype=_F64), torch.arange(l1, dtype=_F64), indexing="ij")
    return torch.stack([(c.reshape(-1) + 0.5) / l1, (r.reshape(-1) + 0.5) / l2], dim=1)


def _lattice_edges(l1: int, l2: int, periodic: bool) -> torch.Tensor:
    idx = torch.arange(l1 * l2).reshape(l2, l1)
    pairs = [
        torch.stack([idx[:, :-1].reshape(-1), idx[:, 1:].reshape(-1)], 1),  # along x (rows)
        torch.stack([idx[:-1, :].reshape(-1), idx[1:, :].reshape(-1)], 1),  # along y (columns)
    ]
    if periodic:
        if l1 > 2:
            pairs.append(torch.stack([idx[:, -1], idx[:, 0]], 1))
        if l2 > 2:
            pairs.append(torch.stack([idx[-1, :], idx[0, :]], 1))
    return _canonical(torch.cat(pairs))


def _canonical(edges: torch.Tensor) -> torch.Tensor:
    return torch.sort(edges, dim=1).values


def grid(l1: int, l2: int | None = None) -> Network:
    """The l1 x l2 grid (4-neighbour lattice), robot ``i = r*l1 + c`` at ``((c+1/2)/l1, (r+1/2)/l2)``.

    Its Laplacian has the paper's block form [Lap_grid] with ``l2`` diagonal blocks of size ``l1``.

    Parameters
    ----------
    l1 : int
        Robots per row, along x (>= 1).
    l2 : int, optional
        Number of rows, along y (>= 1); default ``l1`` (a square grid).

    Returns
    -------
    Network
        Kind ``"grid"``, shape ``(l1, l2)``; its edges and positions are built on first use.

    Raises
    ------
    ValueError
        If a side is not a positive integer, or the grid has fewer than 2 robots.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.grid(3, 2)
    >>> net.n, net.shape, net.num_edges
    (6, (3, 2), 7)
    >>> [round(v, 4) for v in net.positions[1].tolist()]
    [0.5, 0.25]
    """
    l1 = _positive_int(l1, "grid side l1")
    l2 = l1 if l2 is None else _positive_int(l2, "grid side l2")
    if l1 * l2 < 2:
        raise ValueError("a grid needs at least 2 robots")
    return Network(l1 * l2, None, None, None, f"grid({l1}x{l2})", "grid", (l1, l2))


def torus(l1: int, l2: int | None = None) -> Network:
    """The l1 x l2 periodic grid (needs ``l1, l2 >= 3`` so that wrap edges are simple).

    Parameters
    ----------
    l1 : int
        Robots per row, along x (>= 3).
    l2 : int, optional
        Number of rows, along y (>= 3); default ``l1``.

    Returns
    -------
    Network
        Kind ``"torus"``, shape ``(l1, l2)``; every robot has 4 neighbours.

    Raises
    ------
    ValueError
        If a side is not an integer >= 3.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.torus(3)
    >>> net, net.degrees.unique().tolist()
    (Network(torus(3x3), n=9, edges=18), [4.0])
    """
    l1 = _positive_int(l1, "torus side l1", 3)
    l2 = l1 if l2 is None else _positive_int(l2, "torus side l2", 3)
    return Network(l1 * l2, None, None, None, f"torus({l1}x{l2})", "torus", (l1, l2))


def _serpentine_positions(n: int) -> torch.Tensor:
    """Chain positions: the sqrt(n) x sqrt(n) lattice in serpentine order, else a line (SPEC §1)."""
    side = math.isqrt(n)
    if side * side != n:
        x = (torch.arange(n, dtype=_F64) + 0.5) / n
        return torch.stack([x, torch.full_like(x, 0.5)], 1)
    lattice = _lattice_positions(side, side).reshape(side, side, 2)
    lattice[1::2] = lattice[1::2].flip(1)  # odd rows run right to left
    return lattice.reshape(n, 2)


def chain(n: int) -> Network:
    """The path graph ``0 - 1 - ... - (n-1)`` [Lap_chain], laid on the serpentine lattice (SPEC §1).

    Parameters
    ----------
    n : int
        Number of robots (>= 2).

    Returns
    -------
    Network
        Kind ``"chain"``, shape ``(n,)``.

    Raises
    ------
    ValueError
        If ``n`` is not an integer >= 2.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.chain(5)
    >>> net, net.degrees.tolist()
    (Network(chain(5), n=5, edges=4), [1.0, 2.0, 2.0, 2.0, 1.0])
    """
    n = _positive_int(n, "chain length n", 2)
    return Network(n, None, None, None, f"chain({n})", "chain", (n,))


def ring(n: int) -> Network:
    """The cycle graph on ``n >= 3`` robots, laid like a chain (serpentine lattice or a line).

    Parameters
    ----------
    n : int
        Number of robots (>= 3).

    Returns
    -------
    Network
        Kind ``"ring"``, shape ``(n,)``.

    Raises
    ------
    ValueError
        If ``n`` is not an integer >= 3.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.ring(6)
    >>> net.num_edges, net.eigenvalues().round(decimals=6).tolist()
    (6, [0.0, 1.0, 1.0, 3.0, 3.0, 4.0])
    """
    n = _positive_int(n, "ring length n", 3)
    return Network(n, None, None, None, f"ring({n})", "ring", (n,))


def _path_edges(n: int) -> torch.Tensor:
    i = torch.arange(n - 1)
    return torch.stack([i, i + 1], 1)


def _cycle_edges(n: int) -> torch.Tensor:
    i = torch.arange(n)
    return _canonical(torch.stack([i, (i + 1) % n], 1))


_LATTICE_EDGES = {
    "chain": _path_edges,
    "ring": _cycle_edges,
    "grid": lambda l1, l2: _lattice_edges(l1, l2, periodic=False),
    "torus": lambda l1, l2: _lattice_edges(l1, l2, periodic=True),
}
_LATTICE_POSITIONS = {
    "chain": _serpentine_positions,
    "ring": _serpentine_positions,
    "grid": _lattice_positions,
    "torus": _lattice_positions,
}


def random_geometric(n: int, radius: float, seed: int = 0, connected: bool = True,
                     max_tries: int = 100) -> Network:
    """A random geometric graph: ``n`` robots uniform on the unit square, edges within ``radius``.

    Robots at most ``radius`` apart are linked (:func:`within_radius`: a distance within
    ``RADIUS_RTOL * radius`` of the radius counts as the radius).

    With ``connected=True`` positions are redrawn (same seed stream) until the graph is
    connected, up to ``max_tries``; an observable reconstruction needs a connected swarm.

    Parameters
    ----------
    n : int
        Number of robots (>= 2).
    radius : float
        Communication radius on the unit square (> 0).
    seed : int
        Seed of the positions' generator (default 0).
    connected : bool
        Redraw until the graph is connected (default True).
    max_tries : int
        Most draws before giving up (default 100).

    Returns
    -------
    Network
        Kind ``"general"``, with unit weights and the drawn positions.

    Raises
    ------
    ValueError
        If ``n`` or ``radius`` is invalid, or no connected graph was drawn in ``max_tries``.
    MemoryLimitError
        If the ``n x n`` pairwise distances would not fit in memory.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.random_geometric(10, radius=0.5, seed=0)
    >>> net.n, net.kind, net.is_connected, net.positions.shape
    (10, 'general', True, torch.Size([10, 2]))
    """
    n = _positive_int(n, "number of robots n", 2)
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    # cdist's n x n distances, triu_indices' 2 x n(n-1)/2 indices and their mask
    check_memory(estimate_bytes(n, n, copies=2.2), f"random_geometric(n={n})'s pairwise distances",
                 hint="fewer robots")
    g = torch.Generator().manual_seed(int(seed))
    for _ in range(max_tries):
        pos = torch.rand(n, 2, generator=g, dtype=_F64)
        e = _proximity_edges(pos, radius)
        net = Network(n, e, torch.ones(len(e), dtype=_F64), pos,
                      f"rgg(n={n},r={radius:g},seed={seed})", "general", ())
        if not connected or (len(e) and net.is_connected):
            return net
    raise ValueError(
        f"no connected random geometric graph with n={n}, radius={radius} in {max_tries} draws; "
        "increase the radius or pass connected=False"
    )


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


# ------------------------------------------------------------- degree-matched random graphs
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
