"""The :class:`Network` value (SPEC §1): robots, weighted edges and positions, the Laplacian,
connectivity, the lattice kinds' analytic spectrum (SPEC §4) and the accessible sets; with the
checks the constructors share.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch

from ..memory import check_memory, estimate_bytes
from ..validate import check_k
from .geometry import _LATTICE_EDGES, _LATTICE_POSITIONS, cycle_eigenvalues, path_eigenvalues

_F64 = torch.float64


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

    #: Whether this is a schedule of switching links (:class:`~torchfield.Schedule`): the one
    #: attribute consumers ask instead of the type.
    switching: ClassVar[bool] = False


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
        check_k(k, self.n)
        return torch.arange(int(k))

    def ratio(self, rho: float) -> torch.Tensor:
        """The first ``round(rho * N)`` robots (at least 1), for a sensor ratio ``0 < rho <= 1``."""
        return self.first(sensor_count(rho, self.n))

    def random(self, k: int, seed: int = 0) -> torch.Tensor:
        """``k`` distinct robots drawn uniformly with a seeded generator, sorted."""
        check_k(k, self.n)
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


def _positive_int(value, what: str, minimum: int = 1) -> int:
    scalar = isinstance(value, (int, float, np.integer, np.floating)) or (
        isinstance(value, (torch.Tensor, np.ndarray)) and value.ndim == 0)
    if isinstance(value, bool) or not scalar:
        raise TypeError(f"{what} must be an integer >= {minimum}, got {type(value).__name__} {value!r}")
    if int(value) != value or int(value) < minimum:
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
