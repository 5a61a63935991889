"""Propagators: one sample step ``exp(-L h)``, ``h = 1/rate``, for a batch of topologies (SPEC §2, §4).

Every propagator works on a *state* that it alone interprets (physical values, modal
coordinates, a sparse-friendly layout) for a batch of ``G`` topologies on the same ``N``
robots and ``B`` fields per topology, and offers:

- ``encode(x)`` / ``decode(s)``: fields ``x`` of shape (G, B, N) to and from the state;
- ``step(s)``: ``exp(-L h)`` applied once. It is self-adjoint (``L`` is symmetric), so the
  same step serves the forward sweep and the discrete adjoint recursion of SPEC §3;
- ``read(s)``: the accessible robots' values ``C x``, shape (G, B, k);
- ``scatter(r)``: the state of ``C^T r`` for ``r`` of shape (G, B, k);
- ``gramian(M)``: the sampled Gramian of SPEC §3 in closed form where the propagator
  knows the spectrum, else ``None`` (the Observer then probes it column by column);
  ``modal_gramian(M)`` the same in the state's (modal) coordinates, cheaper to form.
- ``weighted_time_sum(y, w)``: the state of ``sum_m w_m exp(-L t_m) C^T y_m`` (the data
  part of the normal equations, SPEC §3) by a few large matrix products where the propagator
  knows the spectrum, else ``None`` (the Observer then runs the adjoint sweep);
  ``time_reads(s, M)`` its transpose, the reads ``C exp(-L t_m) x`` of every sample
  ``m = 0..M`` at once (else ``None``: the Observer steps the forward sweep).

The registry (:data:`PROPAGATORS`, :func:`make_propagator`):

``expm``      dense ``torch.matrix_exp(-L h)``; exact; O(N^2) per step; moderate N.
``rk4``       classical RK4 on the sparse Laplacian (for linear autonomous ODEs it equals
              the 4th-order Taylor polynomial, evaluated by Horner in 4 sparse products),
              with sub-steps chosen from the spectrum bound so that the propagated state's
              error is at most ``tol`` (default 1e-11) relative to ``||x0||`` at every sample
              over [0, T]; O(E) per sub-step; any N. Stiff links (large ``h ||L||``) need many
              sub-steps: work estimated above :data:`SLOW_SECONDS` is refused where an exact
              propagator fits (:func:`check_work`; ``allow_slow=True`` runs it).
``chebyshev`` the truncated Chebyshev expansion of ``exp(-L h)`` on the sparse Laplacian
              (Bessel coefficients, degree chosen so that the error is at most ``tol``,
              default 1e-13, relative to ``||x0||`` at every sample over [0, T]); O(E) per
              degree, ~10-30 degrees per sample (more as ``||L|| h`` grows: about
              ``sqrt(||L|| h)`` times a few); any N, any graph; refused as rk4 is.
``eigh``      exact through the eigendecomposition ``L = V diag(lambda) V^T``; the state is
              modal, a step is elementwise; O(N k) per step; moderate N.
``spectral``  exact: for chains and grids the orthonormal DCT-II (SPEC §4), for rings and
              tori the discrete Hartley transform (a real orthonormal Fourier basis), both on
              ``torch.fft`` at O(N log N) per step for any N; ``eigh`` for other graphs, with a
              warning (ask for ``eigh`` or ``auto`` there).
``auto``      the fastest choice accurate to rounding: ``eigh`` up to :data:`EIGH_MAX_N` robots, then
              ``spectral`` for lattices; for other graphs ``eigh`` up to
              :data:`EIGH_GENERAL_MAX_N`, then ``chebyshev``.

No propagator differentiates through ``torch.linalg.eigh`` (its backward is undefined for
the repeated eigenvalues that grids have): the spectrum is a constant of the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from .dct import dct, idct
from .networks import Network, cycle_eigenvalues, path_eigenvalues, to_csr
from .progress import progress_bar
from .sampling import trapezoid_weights
from .threads import is_small, single_threaded
from .timekernel import sampled_kernel

__all__ = [
    "EIGH_MAX_N",
    "PROPAGATORS",
    "ChebyshevPropagator",
    "EighPropagator",
    "ExpmPropagator",
    "LatticePropagator",
    "Propagator",
    "RK4Propagator",
    "chebyshev_coefficients",
    "check_solve_work",
    "check_work",
    "make_propagator",
    "resolve_propagator",
    "rk4_substeps",
    "solve_sweeps",
    "sweep_reads",
    "sweep_sums",
    "trapezoid_weights",
]

#: ``auto`` uses the dense eigendecomposition up to this many robots (measured crossover,
#: scripts/bench_core.py): above it, the O(N^2) memory of V and O(N k) reads lose to
#: O(N log N) transforms on lattices.
EIGH_MAX_N = 1024

#: For graphs without a fast transform (general graphs, mixed topology batches) ``auto``
#: still prefers ``eigh`` up to this many robots.
EIGH_GENERAL_MAX_N = 4096


def _acc_index(acc: torch.Tensor, shape) -> torch.Tensor:
    """acc (G, k) shaped to gather from / scatter into a tensor of ``shape`` (G, ..., N)."""
    G, k = acc.shape
    return acc.reshape(G, *([1] * (len(shape) - 2)), k).expand(*shape[:-1], k)


def _gather(x: torch.Tensor, acc: torch.Tensor) -> torch.Tensor:
    """x (G, ..., N), acc (G, k) -> x[g, ..., acc[g]] of shape (G, ..., k)."""
    return torch.gather(x, -1, _acc_index(acc, x.shape))


def _scatter(r: torch.Tensor, acc: torch.Tensor, n: int) -> torch.Tensor:
    """r (G, ..., k) -> C^T r of shape (G, ..., N)."""
    out = torch.zeros(*r.shape[:-1], n, dtype=r.dtype, device=r.device)
    return out.scatter_(-1, _acc_index(acc, out.shape), r)


#: Elements of the (G, B, c, N) block of states that a blocked sweep may hold at once.
BLOCK_ELEMENTS = 1 << 22

#: Cached operators (block powers, read columns, the modal Gramian) kept per propagator.
_CACHE_ENTRIES = 8

#: Elements of the largest temporary that :meth:`Propagator.weighted_time_sum` and
#: :meth:`Propagator.time_reads` may hold at once (per chunk of fields and samples; 2^22 is
#: 32 MiB in float64).
RHS_ELEMENTS = 1 << 22

#: On CPU the lattice routes of :meth:`LatticePropagator.weighted_time_sum` and
#: :meth:`LatticePropagator.time_reads` work on chunks of series of about this many elements,
#: which stay in cache (their passes are memory-bound).
RHS_CACHE_ELEMENTS = 1 << 18

#: Elementwise passes of the modal time products and of a gradient (the sensor rows ``C V``
#: on the states and on the time sums, the residuals and their weights) over at most this many
#: elements run on one thread on the CPU (:func:`serial`): they are memory-bound, so a second
#: thread saves microseconds at best, and where the cores are busy each such pass waits for
#: both threads to be scheduled; the products themselves keep every thread
#: (docs/benchmarks.md, "One gradient against its GEMM floor").
SERIAL_ELEMENTS = 1 << 20


def serial(like: torch.Tensor, elements: int) -> bool:
    """True where an elementwise pass over ``elements`` values of ``like``'s device should run
    on one thread (:data:`SERIAL_ELEMENTS`; for :func:`~torchfield.threads.single_threaded`)."""
    return like.device.type == "cpu" and elements <= SERIAL_ELEMENTS


# Shared by the two directions of the time products (weighted_time_sum and its transpose
# time_reads): the chunks, the decay factors and the assembly of the (G, B, M+1, k) reads.
def _spans(n: int, c: int) -> list[tuple[int, int]]:
    """``range(n)`` in consecutive ``(start, stop)`` chunks of at most ``c``."""
    return [(a, min(n, a + c)) for a in range(0, n, c)]


#: Elements of the decay table ``exp(-lambda_n t_m)`` a modal propagator keeps between calls.
DECAY_CACHE_ELEMENTS = 1 << 23


def _decay(lam: torch.Tensor, m0: int, m1: int, h: float, weights=None, times=None) -> torch.Tensor:
    """``[w_m] exp(-lam_n t_m)`` for ``t_m = m h`` (or ``times[m]``, sample times of any
    spacing, SPEC §13), ``m0 <= m < m1``: (..., c, N) for lam (..., N)."""
    t = (torch.arange(m0, m1, dtype=lam.dtype, device=lam.device) * h if times is None
         else times[m0:m1].to(lam.dtype))
    E = torch.exp(-t[:, None] * lam[..., None, :])
    return E if weights is None else E * weights[m0:m1, None]


class _Tiles:
    """The reads (G, B, M+1, k) of :meth:`Propagator.time_reads`, put together from tiles
    (g, b, c, k) at offsets (g0, b0, m0). Where autograd records nothing they are written into
    one preallocated tensor; on a tape they are concatenated instead (each in-place slice copy
    would clone the whole gradient once per tile in the backward pass)."""

    def __init__(self, shape, like: torch.Tensor):
        self.taped = torch.is_grad_enabled() and like.requires_grad
        self.out = None if self.taped else torch.empty(shape, dtype=like.dtype, device=like.device)
        self.tiles: dict = {}

    def put(self, g0: int, b0: int, m0: int, tile: torch.Tensor):
        if not self.taped and tuple(tile.shape) == tuple(self.out.shape) and tile.is_contiguous():
            self.out = tile  # one tile is the whole: no copy
        elif self.taped:
            self.tiles.setdefault(g0, {}).setdefault(b0, {})[m0] = tile
        else:
            g, b, c, _ = tile.shape
            self.out[g0:g0 + g, b0:b0 + b, m0:m0 + c] = tile

    def result(self) -> torch.Tensor:
        if not self.taped:
            return self.out
        cat = lambda parts, dim: parts[0] if len(parts) == 1 else torch.cat(parts, dim)
        return cat([cat([cat([t for _, t in sorted(by_m.items())], 2)
                         for _, by_m in sorted(by_b.items())], 1)
                    for _, by_b in sorted(self.tiles.items())], 0)


class Propagator:
    """Base class: ``exp(-L h)`` for ``G`` topologies on ``N`` robots with accessible sets ``acc``."""

    name = "base"
    #: the name it was asked for (``"auto"``, ``"spectral"``, ...), set by make_propagator
    requested: str | None = None
    exact = True
    #: True where the state lives in a modal basis L = V diag(mu) V^T (eigh, spectral): the modal
    #: and kernel forms of G and the kernel-SVD route of the lam rules apply
    modal = False
    #: False where no single step exp(-L h) exists (a switching schedule): whole-series routes only
    has_step = True
    #: multiply-adds of one sweep per field, where a sweep is long enough to show its progress
    sweep_work = 0.0
    _batched: tuple = ("acc",)  # tensors with a leading topology dimension, sliced by select()

    def __init__(self, networks: list[Network], acc: torch.Tensor, h: float, dtype, device):
        self.networks = list(networks)
        self.n = networks[0].n
        self.G = len(networks)
        self.acc = acc.to(device)
        self.k = acc.shape[1]
        self.h = float(h)
        self.dtype = dtype
        self.device = device

    # Physical-space defaults; modal propagators override encode/decode.
    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return x

    def decode(self, s: torch.Tensor) -> torch.Tensor:
        return s

    def read(self, s: torch.Tensor) -> torch.Tensor:
        return _gather(self.decode(s), self.acc)

    def scatter(self, r: torch.Tensor) -> torch.Tensor:
        return self.encode(_scatter(r, self.acc, self.n))

    def step(self, s: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def gramian(self, M: int) -> torch.Tensor | None:
        """The sampled Gramian in closed form, (G, N, N), or None when there is none."""
        return None

    def sweep_bar(self, samples: int, what: str):
        """A progress bar over the samples of a sweep long enough to watch (``sweep_work``
        above ``RK4_WARN_WORK``: rk4 with many sub-steps; or work above :data:`SLOW_SECONDS`
        run anyway, :func:`check_work`); shown as torchfield's other bars are (on a terminal,
        or with ``$TORCHFIELD_PROGRESS=1``), else a no-op."""
        if self.sweep_work <= RK4_WARN_WORK and not getattr(self, "_watched", False):
            return progress_bar(0, what, False)
        return progress_bar(samples, f"{self.name} {what} sweep")

    def sample_seconds(self, B: int = 1) -> float:
        """A lower estimate of the seconds that one sample of a sweep of ``B`` fields takes
        where that can be long (the polynomial propagators, :func:`check_work`); 0 for the
        exact propagators, whose steps are a few large tensor operations."""
        return 0.0

    def sweep_seconds(self, B: int = 1) -> float:
        """A lower estimate of the seconds of one sweep (M + 1 samples) of ``B`` fields."""
        return 0.0

    def work_description(self) -> str:
        """The work of a sweep in counts, for the messages of :func:`check_work`."""
        return f"{self.name}: a few tensor operations per sample"

    #: True where the user asked for work estimated above SLOW_SECONDS (``allow_slow=True``)
    allow_slow = False

    def _norm_L(self) -> float:
        """An upper bound on ``||L||_2`` over the batch (Gershgorin: twice the largest
        weighted degree)."""
        return 2.0 * max(float(net.degrees.max()) for net in self.networks)

    def product_error(self, T: float) -> float:
        """An absolute bound on ``||Phi(t) - exp(-L t)||_2`` over ``0 <= t <= T`` for the
        propagator as computed (docs/accuracy.md, "What the bound covers"), beyond the relative
        rounding of G that the certificate counts anyway.

        A spectrum computed in working precision (``eigh``, ``expm``'s Pade step, the
        polynomial steps) is exact only to about ``eps ||L||`` *absolute*, and over time ``t``
        that moves ``exp(-lam t)`` by up to ``t eps ||L||`` for the slowest modes: for stiff
        links (weights spanning many decades) this dominates every other error. The bound is
        ``(8 + sqrt N) eps ||L|| T`` (the backward error of a symmetric eigensolver, carried
        through the contractive flow). Exact closed-form spectra override it."""
        eps = torch.finfo(self.dtype).eps
        return (8 + math.sqrt(self.n)) * eps * self._norm_L() * float(T)

    def modal_gramian(self, M: int) -> torch.Tensor | None:
        """The sampled Gramian in the coordinates of the state (``encode``), or None."""
        return None

    # Blocked sweeps: ``c`` samples per call. The defaults loop over ``step``; the exact
    # propagators override them with a few large tensor ops (same arithmetic, far fewer
    # kernel launches), holding at most ``c`` states per field whatever M is.
    def block_size(self, B: int) -> int:
        return 1

    def forward_block(self, s, c: int):
        """Reads of ``c`` consecutive samples starting at state ``s``: ((G, B, c, k), state c steps on)."""
        reads = []
        for j in range(c):
            if j:
                s = self.step(s)
            reads.append(self.read(s))
        return torch.stack(reads, dim=2), self.step(s)

    def adjoint_block(self, p, q):
        """``Phi^c p + sum_j Phi^j C^T q_j`` for ``q`` of shape (G, B, c, k): c steps of the recursion."""
        for j in range(q.shape[2] - 1, -1, -1):
            p = self.step(p) + self.scatter(q[:, :, j]) if p is not None else self.scatter(q[:, :, j])
        return p

    def weighted_time_sum(self, y3: torch.Tensor, weights: torch.Tensor,
                          times: torch.Tensor | None = None) -> torch.Tensor | None:
        """``sum_m w_m exp(-L t_m) C^T y_m`` in state coordinates (G, B, N), or None.

        ``y3`` (G, B, M+1, k) are series on ``t_m = m h`` (or on ``times`` (M+1,), sorted sample
        times of any spacing, SPEC §13) and ``weights`` (M+1,) the quadrature weights (SPEC §3).
        Propagators that know their spectrum contract time and sensors with matrix products
        instead of stepping one sample at a time; None means "no such route": the caller runs
        the adjoint sweep, which gives the same sum."""
        return None

    def time_reads(self, s: torch.Tensor, M: int, times: torch.Tensor | None = None
                   ) -> torch.Tensor | None:
        """The reads ``y_m = C exp(-L t_m) x`` (G, B, M+1, k) of the state ``s = encode(x)``, or None.

        The transpose of :meth:`weighted_time_sum` (with unit weights): the same routes and
        chunks, run the other way. None means "no such route": the caller runs the forward
        sweep (:meth:`forward_block`), which gives the same reads."""
        return None

    #: Propagators that step sample times of any spacing (:meth:`step_by`, SPEC §13).
    irregular_times = False

    def step_by(self, s: torch.Tensor, dt: float) -> torch.Tensor:
        """``exp(-L dt)`` applied once for a step ``dt`` (s) of its own: the sweeps over sample
        times of any spacing (SPEC §13). Refused by the propagators whose step is tied to
        ``h = 1/rate`` (rk4, chebyshev: their sub-steps and degree are chosen for it)."""
        raise ValueError(f"the {self.name!r} propagator steps a fixed interval h = 1/rate; per-robot "
                         "or irregular sample times need 'eigh', 'spectral' or 'expm'")

    def _cached(self, key, build):
        """``build()`` once per key: operators that depend only on the propagator, not on data.

        Built outside inference mode and autograd, so that a first call made under
        ``torch.inference_mode()`` does not leave tensors that a later taped call cannot save.
        At most ``_CACHE_ENTRIES`` block-length (int) keys are kept, as block lengths vary with
        the batch size; other keys (the modal Gramian) are not evicted."""
        cache = self.__dict__.setdefault("_ops", {})
        if key not in cache:
            blocks = [k for k in cache if isinstance(k, int)]
            if isinstance(key, int) and len(blocks) >= _CACHE_ENTRIES:
                for k in blocks:
                    del cache[k]
            with torch.inference_mode(False), torch.no_grad():
                cache[key] = build()
        return cache[key]

    def select(self, g: int) -> Propagator:
        """The same propagator restricted to topology ``g`` (shares its tensors)."""
        g = range(self.G)[g]  # negative indices; IndexError when out of range
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new.__dict__.pop("_ops", None)  # cached block operators of the whole batch
        for name in self._batched:
            setattr(new, name, getattr(self, name)[g : g + 1])
        new.networks = [self.networks[g]]
        new.G = 1
        return new

    def __repr__(self):
        return f"{type(self).__name__}(G={self.G}, N={self.n}, k={self.k}, h={self.h:g})"


def sweep_reads(P: Propagator, s: torch.Tensor, M: int, times: torch.Tensor | None = None
                ) -> torch.Tensor:
    """The reads (G, B, M+1, k) of samples 0..M from the state ``s``: the propagator's
    :meth:`~Propagator.time_reads` where it has one, else the forward sweep a block at a time
    (with ``times``, sample times of any spacing: one :meth:`~Propagator.step_by` per interval)."""
    y = P.time_reads(s, M) if times is None else P.time_reads(s, M, times=times)
    if y is not None:
        return y
    if times is not None:
        t = times.double().cpu().tolist()
        reads = []
        for m in range(M + 1):
            step = t[m] - (t[m - 1] if m else 0.0)
            if step > 0:
                s = P.step_by(s, step)
            reads.append(P.read(s))
        return torch.stack(reads, dim=2)
    c = P.block_size(s.shape[1])
    out, m = [], 0
    bar = P.sweep_bar(M + 1, "forward")
    while m <= M:
        reads, s = P.forward_block(s, min(c, M + 1 - m))
        out.append(reads)
        m += reads.shape[2]
        bar.update(reads.shape[2])
    bar.close()
    return torch.cat(out, dim=2)


def sweep_sums(P: Propagator, r3: torch.Tensor, weights: torch.Tensor,
               times: torch.Tensor | None = None) -> torch.Tensor:
    """``sum_m w_m exp(-L t_m) C^T r_m`` in state coordinates for series r3 (G, B, M+1, k): the
    propagator's :meth:`~Propagator.weighted_time_sum` where it has one, else the backward
    recursion ``p_m = exp(-L h) p_{m+1} + w_m C^T r_m`` a block of samples at a time, holding
    one state per field plus at most one block (with ``times``, sample times of any spacing:
    one :meth:`~Propagator.step_by` per interval)."""
    s = P.weighted_time_sum(r3, weights) if times is None else P.weighted_time_sum(r3, weights,
                                                                                  times=times)
    if s is not None:
        return s
    r3 = r3 * weights[:, None]
    if times is not None:  # the recursion p_m = exp(-L (t_{m+1} - t_m)) p_{m+1} + C^T r_m
        t = times.double().cpu().tolist()
        p = None
        for m in range(len(t) - 1, -1, -1):
            q = P.scatter(r3[:, :, m])
            p = q if p is None else P.step_by(p, t[m + 1] - t[m]) + q
        if t[0] > 0:
            p = P.step_by(p, t[0])
        return p
    c = P.block_size(r3.shape[1])
    p, end = None, r3.shape[2]
    bar = P.sweep_bar(end, "adjoint")
    while end > 0:
        start = max(0, end - c)
        p = P.adjoint_block(p, r3[:, :, start:end])
        bar.update(end - start)
        end = start
    bar.close()
    return p


def matrix_exp(A: torch.Tensor) -> torch.Tensor:
    """``torch.linalg.matrix_exp`` of a batch (G, N, N), accurate to rounding for any G.

    torch's kernel evaluates a single matrix (G = 1) by Taylor polynomials of degree 4 and 8
    with a wrong coefficient (pytorch/pytorch#196592): for norms around 0.01 to 0.05 the
    result errs by up to ~1e-11 in float64 (measured in tests/test_propagators.py), while a
    batch of two takes the correct path. A lone matrix is therefore evaluated beside a copy."""
    if A.dim() == 3 and A.shape[0] == 1:
        return torch.linalg.matrix_exp(A.expand(2, -1, -1))[:1].clone()
    return torch.linalg.matrix_exp(A)


def _dense_laplacians(networks, dtype, device) -> torch.Tensor:
    return torch.stack([net.dense_laplacian(dtype, device) for net in networks])


class ExpmPropagator(Propagator):
    """Dense one-step matrix ``Phi = exp(-L h)`` by ``torch.matrix_exp``; a step is ``x Phi``."""

    name = "expm"
    _batched = ("acc", "phi")

    def __init__(self, networks, acc, h, dtype, device):
        super().__init__(networks, acc, h, dtype, device)
        self.phi = matrix_exp(-self.h * _dense_laplacians(networks, dtype, device))

    def step(self, s):
        return torch.matmul(s, self.phi)  # Phi symmetric: (Phi x^T)^T = x Phi

    irregular_times = True

    def step_by(self, s, dt):
        """``exp(-L dt)`` by ``torch.matrix_exp`` of its own, kept for the last
        :data:`_CACHE_ENTRIES` x 64 distinct steps (a jittered log repeats few of them)."""
        ops = self.__dict__.setdefault("_ops", {})  # dropped by select(), as the batch's are
        cache = ops.setdefault("steps", {})
        phi = cache.get(dt)
        if phi is None:
            if len(cache) >= 64 * _CACHE_ENTRIES:
                cache.pop(next(iter(cache)))
            with torch.inference_mode(False), torch.no_grad():
                if "laplacians" not in ops:
                    ops["laplacians"] = _dense_laplacians(self.networks, self.dtype, self.device)
                phi = cache[dt] = matrix_exp(-float(dt) * ops["laplacians"])
        return torch.matmul(s, phi)

    def block_size(self, B):
        # The block holds C Phi^j for j < c: (G, N, c * k).
        return int(max(1, min(32, BLOCK_ELEMENTS // max(1, self.G * self.k * self.n))))

    def _read_ops(self, c):
        """(C Phi^j)^T for j = 0..c-1 as (G, N, c*k), and Phi^c; cached per block length.

        The (N, c*k) layout makes the forward read one matmul and the adjoint one matmul with
        the transposed operand, neither of which copies the block."""
        def build():
            # Phi^j is symmetric, so its accessible columns (C Phi^j)^T = Phi^j C^T: advance
            # only those k columns (N^2 k per power), never the N x N powers themselves.
            cols = [_scatter(torch.eye(self.k, dtype=self.dtype, device=self.device)
                             .expand(self.G, -1, -1), self.acc, self.n).transpose(1, 2)]
            for _ in range(c - 1):
                cols.append(self.phi @ cols[-1])
            # One N x N power to jump a block: log2(c) products once, not c steps per block.
            R = torch.stack(cols, 2).reshape(self.G, self.n, c * self.k)  # (G, N, c, k) flattened
            return R, torch.linalg.matrix_power(self.phi, c)

        return self._cached(c, build)

    def forward_block(self, s, c):
        R, power = self._read_ops(c)
        G, B, _ = s.shape
        return torch.matmul(s, R).reshape(G, B, c, self.k), torch.matmul(s, power)

    def adjoint_block(self, p, q):
        G, B, c, k = q.shape
        R, power = self._read_ops(c)
        acc = torch.matmul(q.reshape(G, B, c * k), R.transpose(1, 2))
        return acc if p is None else acc + torch.matmul(p, power)


#: rk4 warns when one sweep of one field costs more multiply-adds than this.
RK4_WARN_WORK = 1e9

#: Work of a polynomial propagator estimated above this many seconds is refused where an exact
#: propagator fits (N <= EIGH_GENERAL_MAX_N), unless asked for with ``allow_slow=True``.
SLOW_SECONDS = 10.0

#: The least one small torch operation costs on a CPU (dispatch and a pass over a short
#: vector), seconds: a floor, so that the estimates of :func:`check_work` err on the fast side.
#: Measured per operation of an rk4 stage (a sparse product, a scaling, a subtraction) on 25
#: robots: about 15 us on one thread of a 2-core machine busy with other processes.
OP_SECONDS = 3e-6

#: The least one multiply-add of a sparse product costs (seconds), also a floor.
MULADD_SECONDS = 1e-9


def solve_sweeps(n: int, max_iter: int | None = None) -> int:
    """Sweeps a matrix-free solve of ``(G + lam I) x = b`` on ``n`` robots is estimated to take:
    two (a forward and an adjoint sweep) per conjugate-gradient iteration, one iteration per
    unknown (CG's bound in exact arithmetic; at least 10, at most 200 or ``max_iter``), and 5
    for the right-hand side, the certificate and the objective. Ill-conditioned problems take
    more (measured: 1.7 to 3.7 sweeps per robot on 25 and 30 robots); large ones often fewer."""
    iters = min(max(int(n), 10), 200)
    if max_iter is not None:
        iters = min(iters, int(max_iter))
    return 2 * iters + 5


def check_solve_work(P: Propagator, what: str, max_iter: int | None = None,
                     sweeps: int | None = None) -> None:
    """:func:`check_work` for a matrix-free solve (``sweeps``, default :func:`solve_sweeps`
    sweeps of one field); where forming G instead (the dense form probes it with two sweeps of
    N fields, in chunks of 256) is estimated under :data:`SLOW_SECONDS`, the refusal names that
    way too."""
    n = P.n
    probe = 2 * math.ceil(n / 256) * P.sweep_seconds(min(n, 256))
    hint = "; or method='direct', which forms G from two sweeps of N fields" if probe <= SLOW_SECONDS else ""
    check_work(P, solve_sweeps(n, max_iter) if sweeps is None else sweeps, what, hint=hint)


def check_work(P: Propagator, sweeps: int, what: str, B: int = 1, hint: str = "") -> None:
    """Refuse ``sweeps`` sweeps of ``B`` fields through ``P`` when they are estimated at more than
    :data:`SLOW_SECONDS` and an exact propagator would do the same in milliseconds.

    The estimate (:meth:`Propagator.sweep_seconds`) is a floor: operations at
    :data:`OP_SECONDS`, multiply-adds at :data:`MULADD_SECONDS`. Where the propagator was built
    with ``allow_slow=True``, or N is beyond the exact propagators' reach
    (:data:`EIGH_GENERAL_MAX_N`), the work runs: its estimate is logged once and the sweeps
    show a progress bar (on a terminal or with ``$TORCHFIELD_PROGRESS=1``).

    Raises
    ------
    ValueError
        Naming the estimate (sub-steps or degree per sample, sparse products per sweep, sweeps)
        and the exact propagators that fit (and ``hint``, another way out, where given).
    """
    per_sweep = P.sweep_seconds(B)
    seconds = sweeps * per_sweep
    name = getattr(P, "requested", None) or P.name
    if not seconds > SLOW_SECONDS:
        return
    work = P.work_description()
    cost = (f"{what} with propagator={name!r} is estimated at {seconds:.3g} s or more on a CPU "
            f"({work}; {sweeps} sweep{'s' if sweeps != 1 else ''} of {per_sweep:.2g} s or more)")
    if P.allow_slow or P.n > EIGH_GENERAL_MAX_N:
        import logging

        logged = P.__dict__.setdefault("_logged", set())
        if what not in logged:
            logged.add(what)
            logging.getLogger("torchfield").warning("%s: running it%s", cost,
                                                    " (allow_slow=True)" if P.allow_slow else "")
        P._watched = True
        return
    lattice = all(net.is_lattice and not net.is_weighted for net in P.networks)
    exact = ["'eigh' (or 'auto')", *(["'spectral'"] if lattice else []), "'expm'"]
    raise ValueError(
        f"{cost}. The exact propagators do this in milliseconds on N = {P.n} robots: "
        f"propagator={', '.join(exact[:-1])} or {exact[-1]}{hint}. To run {name!r} anyway, with a "
        f"progress bar, pass allow_slow=True (Observer(..., propagator={name!r}, allow_slow=True))")


def rk4_substeps(lam_max: float, h: float, M: int, tol: float, max_substeps: int = 100_000) -> int:
    """Fewest RK4 sub-steps per sample interval ``h`` keeping the propagated error below ``tol``.

    For symmetric ``L`` the error of ``m`` samples on an eigenmode ``lambda`` is
    ``|R(-lambda h / s)^(s m) - exp(-lambda h m)|`` with ``R`` the RK4 stability polynomial;
    its maximum over ``lambda in [0, lam_max]`` and ``m = 1..M`` bounds the 2-norm error
    relative to ``||x0||``. ``lambda`` is sampled finely (the error is smooth in it); ``m`` is
    scanned in chunks, so memory stays O(2049 * chunk) whatever M is.
    """
    lam = torch.linspace(0.0, float(lam_max), 2049, dtype=torch.float64)
    s = max(1, math.ceil(lam_max * h / 2.5))  # stability: |lambda dt| < 2.78 for RK4
    M = max(M, 1)
    while s <= max_substeps:
        z = -lam * h / s
        R = 1 + z * (1 + z / 2 * (1 + z / 3 * (1 + z / 4)))
        if (R <= 0).any():  # never for |z| <= 2.5, where R > 0.27
            s = math.ceil(s * 1.25)
            continue
        # err(m) = |e^(A m) - e^(B m)|, A = s log R, B = -lambda h: a difference of two
        # exponentials has one extremum, at m* = log(B / A) / (A - B); so the maximum over
        # m = 1..M is at m = 1, M or an integer next to m* (O(2049) work, any M).
        A, B = s * torch.log(R), -lam * h
        with torch.no_grad():
            ratio = torch.where((A < 0) & (B < 0) & (A != B), B / A, torch.ones_like(A))
            mstar = torch.where(ratio > 0, torch.log(ratio) / torch.where(A != B, A - B, 1.0), 1.0)
            mstar = mstar.nan_to_num(1.0).clamp(1, M)
            cands = torch.stack([torch.ones_like(A), torch.full_like(A, float(M)), mstar.floor(),
                                 mstar.ceil().clamp(max=M)])
            err = float((torch.exp(A * cands) - torch.exp(B * cands)).abs().max())
        if err <= tol:
            return s
        s = math.ceil(s * 1.25)
    raise ValueError(f"RK4 needs more than {max_substeps} sub-steps for tol={tol}; use 'spectral' or 'expm'")


class _SparsePropagator(Propagator):
    """Shared by the polynomial propagators: the block-diagonal sparse (CSR) Laplacian of all
    ``G`` topologies and the state layout (G*N, B), so one sparse product serves every
    topology and field. Subclasses choose their polynomial from ``lam_max`` (Gershgorin)."""

    _batched = ()
    #: torch operations per sparse product of a step (the product and its vector updates)
    _ops_per_product = 1

    def __init__(self, networks, acc, h, dtype, device, T: float = 50.0, tol: float = 1e-11,
                 lam_max: float | None = None, allow_slow: bool = False):
        super().__init__(networks, acc, h, dtype, device)
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (0 < tol < math.inf):
            raise ValueError(f"{self.name} tol must be a finite number > 0, got {tol!r}")
        if not isinstance(allow_slow, bool):
            raise TypeError(f"{self.name} allow_slow must be True or False, got {allow_slow!r}")
        self.allow_slow = allow_slow
        n = self.n
        blocks = [net.laplacian(dtype) for net in networks]
        idx = torch.cat([b.indices() + g * n for g, b in enumerate(blocks)], dim=1)
        val = torch.cat([b.values() for b in blocks])
        L = torch.sparse_coo_tensor(idx, val, (self.G * n, self.G * n), check_invariants=False).coalesce()
        self.L = to_csr(L).to(device)
        # Gershgorin: the spectrum of L lies in [0, 2 * max weighted degree] (of the whole
        # batch; select() passes it on so that a topology keeps the batch's polynomial).
        if lam_max is None:
            lam_max = 2.0 * max(float(net.degrees.max()) for net in networks)
        self.lam_max = float(lam_max)
        self.M = max(1, round(T / h))
        self.T, self.tol = float(T), float(tol)

    def encode(self, x):
        G, B, n = x.shape
        return x.permute(0, 2, 1).reshape(G * n, B)

    def decode(self, s):
        B = s.shape[1]
        return s.reshape(self.G, self.n, B).permute(0, 2, 1)

    def _norm_L(self) -> float:
        return self.lam_max

    def product_error(self, T: float) -> float:
        """The stated ``tol`` of the polynomial, plus the rounding of its steps."""
        return self.tol + super().product_error(T)

    @property
    def products_per_sample(self) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample_seconds(self, B: int = 1) -> float:
        """A floor on one step's seconds for ``B`` fields: its sparse products, each with its
        vector updates at :data:`OP_SECONDS` an operation, and their multiply-adds."""
        p = self.products_per_sample
        return p * (self._ops_per_product * OP_SECONDS + self.L._nnz() * B * MULADD_SECONDS)

    def sweep_seconds(self, B: int = 1) -> float:
        return (self.M + 1) * self.sample_seconds(B)

    def work_description(self) -> str:
        """The work of a sweep in counts: the polynomial per sample, products per sweep."""
        return (f"{self._polynomial()} per sample, {self.products_per_sample * (self.M + 1):.3g} "
                f"sparse products per sweep of {self.M + 1} samples")

    def _small(self, s) -> bool:
        """Steps on tensors this small run on one thread (torchfield.threads): a sub-step is
        a few microseconds of work, less than the hand-off to other threads."""
        return is_small(self.L, s)

    def select(self, g):
        # Rebuild: the block-diagonal matrix cannot be sliced cheaply. The same polynomial
        # (spectrum bound) as the batch, so that the result is the batch's topology g exactly.
        g = range(self.G)[g]
        new = type(self)([self.networks[g]], self.acc[g : g + 1], self.h, self.dtype,
                         self.device, T=self.T, tol=self.tol, lam_max=self.lam_max,
                         allow_slow=self.allow_slow)
        new.requested = self.requested
        return new


class RK4Propagator(_SparsePropagator):
    """Batched classical RK4, ``substeps`` per sample interval, on the sparse Laplacian."""

    name = "rk4"
    exact = False
    _ops_per_product = 3  # a stage: the sparse product, its scaling, the subtraction

    def __init__(self, networks, acc, h, dtype, device, T: float = 50.0, tol: float = 1e-11,
                 lam_max: float | None = None, allow_slow: bool = False):
        super().__init__(networks, acc, h, dtype, device, T=T, tol=tol, lam_max=lam_max,
                         allow_slow=allow_slow)
        self.substeps = rk4_substeps(self.lam_max, h, self.M, tol)
        self.dt = h / self.substeps
        work = 4 * self.substeps * self.M * max(1, self.L._nnz())  # one sweep, multiply-adds
        self.sweep_work = work
        if work > RK4_WARN_WORK:
            import logging

            logging.getLogger("torchfield").warning(
                "rk4 needs %d sub-steps per sample for tol=%g: about %.1e multiply-adds per sweep "
                "and field (a CG solve takes hundreds of sweeps). 'chebyshev' reaches the same "
                "tol with a few sparse products per sample; 'spectral' is exact for chains, "
                "grids, rings and tori", self.substeps, tol, work)

    @property
    def products_per_sample(self) -> int:
        return 4 * self.substeps

    def _polynomial(self) -> str:
        return f"{self.substeps} sub-steps of 4 sparse products (h ||L|| <= {self.h * self.lam_max:.3g})"

    def step(self, s):
        dt = self.dt
        with single_threaded(self._small(s)):
            for _ in range(self.substeps):
                y = s
                for j in (4, 3, 2, 1):  # Horner: (I - dt L (I - dt L/2 (I - dt L/3 (I - dt L/4))))
                    y = s - (dt / j) * torch.sparse.mm(self.L, y)
                s = y
        return s

    def __repr__(self):
        return super().__repr__()[:-1] + f", substeps={self.substeps})"


def chebyshev_coefficients(alpha: float, M: int, tol: float, max_degree: int = 10_000) -> torch.Tensor:
    """Coefficients ``c_0..c_d`` (float64) of ``exp(-alpha (1 + t)) = sum_j c_j T_j(t)`` on [-1, 1].

    ``c_0 = e^-alpha I_0(alpha)``, ``c_j = 2 (-1)^j e^-alpha I_j(alpha)`` (the Bessel generating
    function). The degree ``d`` is the least with ``M * sum_{j>d} |c_j| <= tol``: since
    ``|T_j| <= 1`` on the spectrum, one step then errs by at most ``tol / M`` in the 2-norm and
    M steps by at most ``tol`` relative to ``||x0||``.
    """
    from scipy.special import ive  # exponentially scaled: e^-alpha I_j(alpha), no overflow

    j = torch.arange(0, max_degree + 2, dtype=torch.float64)
    c = torch.as_tensor(ive(j.numpy(), alpha), dtype=torch.float64) * 2.0 * (-1.0) ** j
    c[0] /= 2.0
    # tail[d] = sum_{j>d} |c_j|; for large alpha the terms fall like exp(-j^2 / (2 alpha)).
    tail = c.abs().flip(0).cumsum(0).flip(0)[1:]
    ok = torch.nonzero(M * tail <= tol)
    if ok.numel() == 0:
        raise ValueError(f"Chebyshev needs a degree above {max_degree} for tol={tol}")
    return c[: int(ok[0]) + 1]


class ChebyshevPropagator(_SparsePropagator):
    """``exp(-L h)`` by its truncated Chebyshev expansion on the sparse Laplacian.

    With ``L = (lam_max / 2)(I + L~)`` the spectrum of ``L~`` is in [-1, 1] and
    ``exp(-L h) = sum_j c_j T_j(L~)`` with Bessel coefficients (:func:`chebyshev_coefficients`);
    the three-term recurrence costs one sparse product per degree. For the paper's grids
    (``lam_max h <= 0.8``) degree 11 bounds the truncation error by 1e-13 over M = 500
    samples, where RK4 needs ~470 sparse products per sample for 1e-11. Rounding adds to
    ``tol``: about 1e-13 to 1e-11 in float64 (more for large ``lam_max h``), ~1e-6 in float32.
    The polynomial is symmetric in ``L``, so the adjoint recursion uses the same step.
    """

    name = "chebyshev"
    exact = False
    _ops_per_product = 7  # a degree: the product, the recurrence's 4 vector ops, the sum's 2

    def __init__(self, networks, acc, h, dtype, device, T: float = 50.0, tol: float = 1e-13,
                 lam_max: float | None = None, allow_slow: bool = False):
        super().__init__(networks, acc, h, dtype, device, T=T, tol=tol, lam_max=lam_max,
                         allow_slow=allow_slow)
        self.coef = chebyshev_coefficients(0.5 * self.lam_max * h, self.M, tol).tolist()
        self.degree = len(self.coef) - 1
        self._scale = 2.0 / self.lam_max  # L~ = scale * L - I

    @property
    def products_per_sample(self) -> int:
        return max(1, self.degree)

    def _polynomial(self) -> str:
        return f"degree {self.degree} (one sparse product a degree; ||L|| h / 2 <= {0.5 * self.lam_max * self.h:.3g})"

    def step(self, s):
        c, scale = self.coef, self._scale
        if len(c) == 1:
            return c[0] * s
        with single_threaded(self._small(s)):
            t_prev, t = s, scale * torch.sparse.mm(self.L, s) - s
            out = c[0] * t_prev + c[1] * t
            for cj in c[2:]:
                t_prev, t = t, 2.0 * (scale * torch.sparse.mm(self.L, t) - t) - t_prev
                out = out + cj * t
        return out

    def __repr__(self):
        return super().__repr__()[:-1] + f", degree={self.degree})"


class _ModalPropagator(Propagator):
    """Shared by the exact spectral propagators: modal state, elementwise step, closed-form Gramian."""

    modal = True

    _batched = ("acc", "mu", "decay")

    def _set_spectrum(self, lam: torch.Tensor):
        self.mu = lam  # (G, N) Laplacian eigenvalues, in the order of the modal coordinates
        self.decay = torch.exp(-self.h * lam)[:, None, :]

    def step(self, s):
        return s * self.decay

    irregular_times = True

    def step_by(self, s, dt):
        """``exp(-L dt)`` on modal states: elementwise, exact for any step (SPEC §13)."""
        return s * torch.exp(-float(dt) * self.mu)[:, None, :]

    def block_size(self, B):
        return int(max(1, min(64, BLOCK_ELEMENTS // max(1, self.G * B * self.n))))

    def _powers(self, c):
        """``exp(-lam h j)`` for j < c as (G, 1, c, N); cached per block length (flat in M)."""
        def build():
            j = torch.arange(c, dtype=self.dtype, device=self.device)
            return torch.exp(-self.h * j[:, None] * self.mu[:, None, :])[:, None]

        return self._cached(c, build)

    def forward_block(self, s, c):
        P = self._powers(c + 1)
        return self.read(s[:, :, None, :] * P[:, :, :c]), s * P[:, :, c]

    def adjoint_block(self, p, q):
        c = q.shape[2]
        P = self._powers(c + 1)
        acc = (self.scatter(q) * P[:, :, :c]).sum(2)
        return acc if p is None else acc + p * P[:, :, c]

    def _times_decay(self, lam, times):
        """The decay table ``exp(-lambda_n t_m)`` of sample times ``times`` (any spacing), or None
        where it would not fit in :data:`DECAY_CACHE_ELEMENTS`; the last one is kept (with the
        times it belongs to: an observer passes the same tensor every call)."""
        if lam.shape[0] * self.n * times.shape[0] > DECAY_CACHE_ELEMENTS:
            return None
        ops = self.__dict__.setdefault("_ops", {})
        kept = ops.get("decay_at")
        if kept is None or kept[0] is not times:
            with torch.inference_mode(False), torch.no_grad():
                kept = ops["decay_at"] = (times, _decay(lam, 0, times.shape[0], self.h, times=times))
        return kept[1]

    def _modal_plan(self, B: int, T1: int, times=None):
        """The chunks of the general modal route, shared by both directions: yields
        ``(b0, b1, m0, m1, E)`` over chunks of fields and samples (samples outer), with
        ``E = exp(-lambda_n t_m)`` of shape (G|1, c, N) (one spectrum for a lattice batch).

        A chunk's temporaries, (G, cb, k, N) and (G, cb, k, c), stay within :data:`RHS_ELEMENTS`.
        Where the whole table fits in :data:`DECAY_CACHE_ELEMENTS` it is computed once and kept:
        its exponentials cost a third of a gradient's two GEMMs (N = 1024, k = 102, M + 1 = 501)."""
        lam = self.mu[:1] if self.mu.stride(0) == 0 else self.mu  # a lattice batch: one spectrum
        G, k, n = self.G, self.k, self.n
        cb = max(1, min(B, RHS_ELEMENTS // (G * k * n)))
        ct = max(1, min(T1, RHS_ELEMENTS // max(lam.shape[0] * n, G * cb * k)))
        # one table per series length (the chunks, which vary with B, are slices of it)
        if times is not None:
            full = self._times_decay(lam, times)
        else:
            full = (self._cached(("decay", T1), lambda: _decay(lam, 0, T1, self.h))
                    if lam.shape[0] * n * T1 <= DECAY_CACHE_ELEMENTS else None)
        for m0, m1 in _spans(T1, ct):
            E = full[..., m0:m1, :] if full is not None else _decay(lam, m0, m1, self.h, times=times)
            for b0, b1 in _spans(B, cb):
                yield b0, b1, m0, m1, E

    def weighted_time_sum(self, y3, weights, times=None):
        """``V^T sum_m w_m exp(-L t_m) C^T y_m`` in modal coordinates (G, B, N) (SPEC §3; on
        ``times`` of any spacing, SPEC §13, the same products with the table at those times).

        Per mode n, ``s[n] = sum_j V[acc_j, n] P[j, n]`` with the time contracted first,
        ``P[j, n] = sum_m y_m[j] w_m exp(-lambda_n t_m)``: one (B k x c) @ (c x N) product per
        topology and chunk of c samples, then an elementwise product with ``C V`` summed over
        the k sensors. The same ~k (M+1) N multiply-adds per field as the sweep's scatters, in
        large GEMMs instead of M+1 small transforms; exact (no low-rank shortcut in time).
        Temporaries are chunked over fields and samples to at most :data:`RHS_ELEMENTS`
        (:meth:`_modal_plan`). Plain torch ops: differentiable in ``y3``, any device and dtype.
        """
        Vc = self._cached("modes", self.accessible_modes)[:, None]  # (G, 1, k, N)
        unit = bool((weights == 1).all())  # the adjoint of pre-weighted residuals
        sums = {}
        for b0, b1, m0, m1, E in self._modal_plan(y3.shape[1], y3.shape[2], times):
            # the weights on the series (k c per field) rather than on the table (c N)
            yw = y3[:, b0:b1, m0:m1]
            if not unit:
                with single_threaded(serial(yw, yw.numel())):
                    yw = yw * weights[m0:m1, None]
            P = torch.matmul(yw.transpose(-1, -2), E[:, None])  # on every thread
            with single_threaded(serial(P, P.numel())):
                # (G, cb, N): one pass over P, in place (the product keeps no output)
                term = P.mul_(Vc).sum(-2)
                sums[b0] = term if b0 not in sums else sums[b0] + term
        parts = [sums[b0] for b0 in sorted(sums)]
        return parts[0] if len(parts) == 1 else torch.cat(parts, 1)

    def time_reads(self, s, M, times=None):
        """The reads ``y_m = C V diag(exp(-lambda t_m)) s`` (G, B, M+1, k), the transpose of
        :meth:`weighted_time_sum`: ``y_m[i] = sum_n V[acc_i, n] exp(-lambda_n t_m) s_n``
        (``t_m = times[m]`` where given, any spacing).

        Per chunk of fields and samples, ``Q = s o (C V)`` (G, cb, k, N) and one
        (cb k x N) @ (N x c) product with ``exp(-lambda_n t_m)``: the ~k (M+1) N multiply-adds
        per field of the sweep's reads, in large GEMMs; exact. Same chunks as
        :meth:`weighted_time_sum` (:meth:`_modal_plan`). Plain torch ops: differentiable in
        ``s``, any device and dtype.
        """
        G, B, n = s.shape
        k = self.k
        Vc = self._cached("modes", self.accessible_modes)[:, None]  # (G, 1, k, N)
        out = _Tiles((G, B, M + 1, k), s)
        for b0, b1, m0, m1, E in self._modal_plan(B, M + 1, times):
            with single_threaded(serial(s, G * (b1 - b0) * k * n)):
                Q = s[:, b0:b1, None, :] * Vc  # (G, cb, k, N)
            # E Q^T: (G, c, cb k), samples outer, so that one field's tile is (c, k) contiguous;
            # on every thread
            Y = torch.matmul(E, Q.reshape(G, -1, n).transpose(-1, -2))
            with single_threaded(serial(Y, Y.numel())):  # a copy into place for several tiles
                out.put(0, b0, m0, Y.reshape(G, m1 - m0, b1 - b0, k).transpose(1, 2))
        return out.result()

    def accessible_modes(self) -> torch.Tensor:
        """Rows of V at the accessible robots in modal coordinates, ``C V`` of shape (G, k, N)."""
        eye = torch.zeros(self.G, self.k, self.n, dtype=self.dtype, device=self.device)
        eye.scatter_(2, self.acc[:, :, None], 1.0)
        return self.encode(eye)

    def modal_gramian(self, M: int) -> torch.Tensor:
        """The sampled Gramian in modal coordinates, ``V^T G V`` of shape (G, N, N); cached per M.

        ``G_hat = S * (V_C^T V_C)`` with the trapezoid sum of the geometric series
        ``S_ij = sum_m w_m q^m``, ``q = exp(-(lambda_i + lambda_j) h)``, evaluated with
        ``expm1`` so that slow modes keep full precision. O(N^2 k) to form, O(N^2) memory.
        Cached: the returned tensor is shared, do not modify it.
        """
        return self._cached(("gramian", M), lambda: self._build_modal_gramian(M))

    def _build_modal_gramian(self, M: int, g: int | None = None) -> torch.Tensor:
        """:meth:`modal_gramian` built anew (the caller may overwrite it): (G, N, N), or (N, N)
        for topology ``g`` alone."""
        with torch.inference_mode(False), torch.no_grad():
            Vc, lam = self._cached("modes", self.accessible_modes), self.mu
            if g is not None:
                Vc, lam = Vc[g], lam[g if lam.shape[0] > 1 else 0]
            return sampled_kernel(lam, lam, M, self.h).mul_(Vc.transpose(-1, -2) @ Vc)

    def masked_modal_gramian(self, M: int, mask: torch.Tensor, weights: torch.Tensor,
                             times: torch.Tensor | None = None) -> torch.Tensor:
        """The sampled Gramian of the received samples only, in modal coordinates (G, N, N)
        (SPEC §9): ``sum_{(m, a) received} w_m r_ma r_ma^T`` with ``r_ma = (C V)_a o exp(-lambda
        t_m)``, the modal row of sample m of sensor a.

        Where fewer samples are lost than received, the closed-form full Gramian
        (:meth:`modal_gramian`) less the lost samples' rank-one terms, else the received ones
        summed directly: one GEMM over at most half of the k (M+1) samples. The subtraction's
        rounding is a few eps of ``||G_full||``, which can exceed ``||G||`` (e.g. the early
        samples lost): the certificate's rounding term uses ``sum_m w_m >= ||G_full||``. ``mask`` (Gm, 1, M+1, k) bool
        shared by the fields, ``weights`` (M+1,) the trapezoid weights. Per-robot sample times
        (SPEC §13): ``times`` (M+1,) the union grid and ``weights`` (M+1, k) each sample's own
        weight ``W_ma``; then the received samples are always summed directly (the closed form
        is that of a grid)."""
        with torch.inference_mode(False), torch.no_grad():
            Vc = self.accessible_modes()  # (G, k, N)
            got = mask[:, 0].expand(self.G, -1, -1)
            step = max(1, (1 << 22) // self.n)
            out = []
            for g in range(self.G):
                subtract = times is None and int((~got[g]).sum()) < int(got[g].sum())
                mi, ai = (~got[g] if subtract else got[g]).nonzero(as_tuple=True)
                # (M+1, N): one exp per sample and mode
                E = _decay(self.mu[g if self.mu.shape[0] > 1 else 0], 0, M + 1, self.h, times=times)
                part = torch.zeros(self.n, self.n, dtype=self.dtype, device=self.device)
                for lo in range(0, len(mi), step):
                    m, a = mi[lo:lo + step], ai[lo:lo + step]
                    R = Vc[g, a] * E[m]
                    w = weights[m, None] if weights.dim() == 1 else weights[m, a][:, None]
                    part += (R * w).T @ R
                out.append(self.modal_gramian(M)[g] - part if subtract else part)
            return torch.stack(out)

    def gramian(self, M: int) -> torch.Tensor:
        """``G = sum_m w_m exp(-L t_m) C^T C exp(-L t_m)`` exactly, (G, N, N); needs O(N^2) memory."""
        # Back to physical coordinates: V G_hat V^T, using decode on rows then columns. The
        # modal one is reused if cached but not cached here: the caller caches the result.
        cached = self.__dict__.get("_ops", {}).get(("gramian", M))
        A = self.decode(cached if cached is not None else self._build_modal_gramian(M))
        return self.decode(A.transpose(1, 2)).transpose(1, 2)


class EighPropagator(_ModalPropagator):
    """Exact through ``torch.linalg.eigh`` of the dense Laplacian (no gradient flows through
    it), with the Laplacian's kernel put in exactly; for unweighted lattices, the analytic
    spectrum and the orthonormal DCT/Hartley basis as a dense matrix instead."""

    name = "eigh"
    _batched = ("acc", "mu", "decay", "V", "Vc", "kernel_dim")

    def __init__(self, networks, acc, h, dtype, device):
        super().__init__(networks, acc, h, dtype, device)
        n = self.n
        with torch.no_grad():
            # The kernel of a Laplacian is known exactly (a constant per component): put it in
            # exactly, so that the slowest modes, which never decay, carry no eigensolver error
            # (product_error then needs no factor T for them). The kernel K is moved just below
            # the spectrum (L - s K K^T, s = 1e-3 of ||L||'s Gershgorin bound, far above eigh's
            # error and below lambda_max, so the norm is unchanged; K commutes with L), so eigh
            # returns the rest of the spectrum apart from it, however close to 0 a slow mode
            # lies. A
            # lattice's whole spectrum is known: its analytic eigenvalues (relative-accurate)
            # and orthonormal basis.
            L = _dense_laplacians(networks, dtype, device)
            kernels = []
            for g, net in enumerate(networks):
                if net.is_lattice and not net.is_weighted:
                    kernels.append(None)
                    continue
                labels = net.component_labels().to(device)
                K = torch.nn.functional.one_hot(labels, int(labels.max()) + 1).to(dtype)
                K = K / K.sum(0).sqrt()
                L[g] -= 1e-3 * max(2 * float(net.degrees.max()), 1.0) * (K @ K.T)
                kernels.append(K)
            lam, V = torch.linalg.eigh(L)
            self.kernel_dim = []
            for g, (net, K) in enumerate(zip(networks, kernels)):
                if K is None:
                    eye = torch.eye(n, dtype=dtype, device=device)
                    V[g] = lattice_transform(eye, net.kind, net.shape)  # rows: encode(e_i)
                    lam[g] = net.analytic_eigenvalues(dtype, device)
                    self.kernel_dim.append(0)  # 0: the whole spectrum is exact
                    continue
                c = K.shape[1]
                rest, lam_rest = V[g, :, c:], lam[g, c:].clamp_min(0.0)  # L >= 0
                for _ in range(2):  # twice: orthogonal to K to rounding
                    rest = rest - K @ (K.T @ rest)
                V[g] = torch.cat([K, rest / rest.norm(dim=0).clamp_min(torch.finfo(dtype).tiny)], 1)
                lam[g] = torch.cat([torch.zeros(c, dtype=dtype, device=device), lam_rest])
                self.kernel_dim.append(c)
        self.kernel_dim = torch.tensor(self.kernel_dim)  # (G,) components per topology (0: exact)
        self.V = V
        self._set_spectrum(lam)
        self.Vc = torch.gather(V, 1, self.acc[:, :, None].expand(self.G, self.k, self.n))

    def product_error(self, T: float) -> float:
        """The eigensolver's backward error ``delta = (8 + sqrt N) eps ||L||`` (twice: the exact
        kernel put in moves the rest by at most as much), carried through the flow on
        the complement of the kernel, where both the computed and the true propagator decay
        at least like ``exp(-mu t)``, ``mu = lam_c - 2 delta`` (``lam_c`` the smallest computed
        non-zero eigenvalue): ``2 delta max_{t <= T} t exp(-mu t)``."""
        eps = torch.finfo(self.dtype).eps
        # ||L - s K K^T|| = max(lambda_max, s) = lambda_max (s is 1e-3 of Gershgorin's bound)
        norm = max(float(self.mu.abs().amax()), 1e-3 * self._norm_L())
        delta = 2 * (8 + math.sqrt(self.n)) * eps * norm
        worst = 0.0
        for g, c in enumerate(self.kernel_dim.tolist()):
            if c == 0 or c >= self.n:  # an exact (lattice) spectrum, or nothing but the kernel
                continue
            mu = max(0.0, float(self.mu[g, c]) - delta)
            worst = max(worst, T * math.exp(-mu * T) if mu * T <= 1 else 1.0 / (math.e * mu))
        return delta * worst

    def encode(self, x):
        return torch.matmul(x, self.V)

    def decode(self, s):
        return torch.matmul(s, self.V.transpose(1, 2))

    def _Vc(self, dim):
        return self.Vc.reshape(self.G, *([1] * (dim - 3)), self.k, self.n)

    def read(self, s):
        return torch.matmul(s, self._Vc(s.dim()).transpose(-1, -2))

    def scatter(self, r):
        return torch.matmul(r, self._Vc(r.dim()))

    def accessible_modes(self):
        return self.Vc


def _hartley(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Orthonormal discrete Hartley transform along ``dim`` (self-inverse, real)."""
    X = torch.fft.fft(x, dim=dim, norm="ortho")
    return X.real - X.imag


def whole_rows(acc: torch.Tensor, l1: int, l2: int) -> list[torch.Tensor] | None:
    """For a grid(l1, l2) and accessible sets (G, k): the rows (sorted) of each set when every
    set is a union of whole rows, else None."""
    out = []
    for row in acc.cpu():
        if row.numel() % l1:
            return None
        rows = torch.unique(row // l1)
        if rows.numel() * l1 != row.numel():
            return None
        out.append(rows)
    return out


@dataclass(frozen=True)
class _Lines:
    """The lattice lines (rows or columns) that hold a batch's accessible robots (G, k).

    ``axis`` "rows": line = row ``i // l1``, position along it the column ``i % l1``; "cols" the
    other way round. ``slots`` (G, k): robot j's place ``line_slot * l_line + position`` in the
    (L, l_line) array of the occupied lines (L the most any topology has; a topology with
    fewer has zero rows in ``U_other``). ``U_line`` (l_line, l_line) is the 1-D transform along
    a line, ``U_other`` (G, L, l_other) the rows of the transform across lines at the occupied
    lines; ``lam_line`` and ``lam_other`` their 1-D spectra (SPEC §4)."""

    axis: str
    slots: torch.Tensor
    U_line: torch.Tensor
    U_other: torch.Tensor
    lam_line: torch.Tensor
    lam_other: torch.Tensor
    in_order: bool  # slots == 0..k-1 in every topology: the reads are already the lines' array

    def select(self, g: int) -> _Lines:
        return replace(self, slots=self.slots[g : g + 1], U_other=self.U_other[g : g + 1])

    @property
    def width(self) -> int:
        """Length of the occupied lines' array, ``L l_line``."""
        return self.U_other.shape[1] * self.U_line.shape[0]

    def fill(self, g: int, D: torch.Tensor) -> torch.Tensor:
        """Reads (..., k) of topology g into the occupied lines' array (..., L l_line), zero-filled."""
        if self.in_order:
            return D
        Z = torch.zeros(*D.shape[:-1], self.width, dtype=D.dtype, device=D.device)
        return Z.scatter_(-1, self.slots[g].expand(D.shape), D)

    def pick(self, g: int, Y: torch.Tensor) -> torch.Tensor:
        """The transpose of :meth:`fill`: the sensors' entries (..., k) of a lines' array (..., L l_line)."""
        if self.in_order:
            return Y
        return torch.gather(Y, -1, self.slots[g].expand(*Y.shape[:-1], self.slots.shape[1]))

    def factors(self, g: int, m0: int, m1: int, h: float, weights=None, times=None):
        """The separable decay of samples ``m0 <= m < m1`` for topology g:
        ``W[m, 0, a] = exp(-mu_a t_m)`` (c, 1, l_line) along the lines and
        ``F[b, (m, r)] = [w_m] exp(-nu_b t_m) U_other[r, b]`` (l_other, c L) across them
        (``t_m = m h``, or ``times[m]``)."""
        W = _decay(self.lam_line, m0, m1, h, times=times)[:, None, :]
        E = _decay(self.lam_other, m0, m1, h, weights, times).T  # (l_other, c)
        F = (E[:, :, None] * self.U_other[g].T[:, None, :]).reshape(E.shape[0], -1)
        return W, F


def _line_layout(kind: str, shape: tuple, acc: torch.Tensor, dtype, device) -> _Lines | None:
    """The cheaper of the row and column layouts for the lines routes of
    :meth:`LatticePropagator.weighted_time_sum` and its transpose
    :meth:`LatticePropagator.time_reads`, or None where the general modal route costs fewer
    multiply-adds.

    Per field and sample the line route costs (in either direction) ``L (l_line^2 + N)`` (the transform along L
    lines, then the time product into N modes per line) and the general one ``k N``; L <= k
    always, and L << k when the sensors fill a few rows (the paper's first rows) or a few
    columns (every 10th robot of a 50-wide grid lies in 5 columns)."""
    l1, l2 = shape
    N, (G, k) = l1 * l2, acc.shape
    a = acc.cpu()
    f = _hartley if kind == "torus" else dct
    spectrum = cycle_eigenvalues if kind == "torus" else path_eigenvalues
    best, best_cost = None, k * N
    for axis, line, pos, l_line, l_other in (("rows", a // l1, a % l1, l1, l2),
                                             ("cols", a % l1, a // l1, l2, l1)):
        occupied = [torch.unique(row, return_inverse=True) for row in line]  # sorted lines, slot
        L = max(u.numel() for u, _ in occupied)
        cost = L * (l_line * l_line + N)
        if cost < best_cost:
            best, best_cost = (axis, line, pos, l_line, l_other, occupied, L), cost
    if best is None:
        return None
    axis, line, pos, l_line, l_other, occupied, L = best
    slots = torch.stack([inv for _, inv in occupied]) * l_line + pos  # (G, k)
    U = f(torch.eye(l_other, dtype=dtype, device=device), -1)  # U[i, freq]
    U_other = torch.zeros(G, L, l_other, dtype=dtype, device=device)
    for g, (u, _) in enumerate(occupied):
        U_other[g, : u.numel()] = U[u.to(device)]
    in_order = L * l_line == k and bool((slots == torch.arange(k)).all())
    return _Lines(axis, slots.to(device), f(torch.eye(l_line, dtype=dtype, device=device), -1),
                  U_other, spectrum(l_line, dtype, device), spectrum(l_other, dtype, device),
                  in_order)


def lattice_transform(x: torch.Tensor, kind: str, shape: tuple, inverse: bool = False) -> torch.Tensor:
    """The orthonormal modal transform of a lattice along the last dim (N): DCT-II for chains
    and grids, the Hartley transform for rings and tori, in ``analytic_eigenvalues`` order."""
    if kind in ("ring", "torus"):
        f = lambda t, d: _hartley(t, d)
    else:
        f = idct if inverse else dct
    if len(shape) == 1:
        return f(x, -1)
    l1, l2 = shape
    y = x.reshape(*x.shape[:-1], l2, l1)
    return f(f(y, -1), -2).reshape(x.shape)


class LatticePropagator(_ModalPropagator):
    """Exact O(N log N) propagator for chains and grids (DCT-II) and rings and tori (Hartley).

    Every topology in the batch must be the same lattice (same kind and shape); only the
    accessible sets may differ. The modal order matches ``Network.analytic_eigenvalues``.
    """

    name = "spectral"

    def __init__(self, networks, acc, h, dtype, device):
        super().__init__(networks, acc, h, dtype, device)
        first = networks[0]
        if not first.is_lattice or first.is_weighted:
            raise ValueError(f"the DCT/Hartley propagator needs an unweighted lattice, got {first.name}")
        if any(net.kind != first.kind or net.shape != first.shape for net in networks):
            raise ValueError("the DCT/Hartley propagator needs every topology in a batch to be the "
                             "same lattice; use 'eigh' or 'expm' for mixed batches")
        self.kind, self.shape = first.kind, first.shape
        lam = first.analytic_eigenvalues(dtype, device)
        self._set_spectrum(lam.expand(self.G, self.n))
        self._rows = None
        if self.kind == "grid":
            l1, l2 = self.shape
            rows = whole_rows(self.acc, l1, l2)
            if rows is not None:
                # Reading whole rows R: C V s needs the row transform only at R (an R x l2
                # product), not the full 2-D inverse transform of every state.
                U2 = dct(torch.eye(l2, dtype=dtype, device=device), -1)  # U2[r, b]
                self._rows = torch.stack([U2[r.to(device)] for r in rows])  # (G, R, l2)
                R = rows[0].numel()
                slot = torch.empty(self.G, l2, dtype=torch.long)
                for g, r in enumerate(rows):
                    slot[g, r] = torch.arange(R)
                a = self.acc.cpu()
                self._slots = (slot.gather(1, a // l1) * l1 + a % l1).to(device)  # (G, k)
        self._lines = (_line_layout(self.kind, self.shape, self.acc, dtype, device)
                       if len(self.shape) == 2 else None)

    def product_error(self, T: float) -> float:
        """0: the eigenvalues ``4 sin^2(.)`` are accurate to a few eps *relative* (and 0 is
        exact), so a mode's ``exp(-lam t)`` errs by at most ``eps lam t exp(-lam t) <= eps / e``
        at any t, and the orthonormal transforms by ``O(eps log N)``: both within the relative
        rounding of G that the certificate already counts."""
        return 0.0

    def _transform(self, x, inverse: bool):
        return lattice_transform(x, self.kind, self.shape, inverse)

    def encode(self, x):
        return self._transform(x, inverse=False)

    def decode(self, s):
        return self._transform(s, inverse=True)

    def select(self, g):
        new = super().select(g)
        if self._rows is not None:
            g = range(self.G)[g]
            new._rows, new._slots = self._rows[g : g + 1], self._slots[g : g + 1]
        if self._lines is not None:
            new._lines = self._lines.select(range(self.G)[g])
        return new

    def _row_ops(self, dim):
        U = self._rows.reshape(self.G, *([1] * (dim - 2)), *self._rows.shape[1:])  # (G, .., R, l2)
        return U, self._slots.reshape(self.G, *([1] * (dim - 2)), self.k)

    def read(self, s):
        if self._rows is None:
            return super().read(s)
        l1, l2 = self.shape
        U, slots = self._row_ops(s.dim())
        y = idct(torch.matmul(U, s.reshape(*s.shape[:-1], l2, l1)), -1)  # (..., R, l1)
        y = y.reshape(*s.shape[:-1], -1)
        return torch.gather(y, -1, slots.expand(*y.shape[:-1], self.k))

    def scatter(self, r):
        if self._rows is None:
            return super().scatter(r)
        l1, _l2 = self.shape
        U, slots = self._row_ops(r.dim())
        X = torch.zeros(*r.shape[:-1], self.k, dtype=r.dtype, device=r.device)
        X.scatter_(-1, slots.expand(*r.shape), r)
        X = dct(X.reshape(*r.shape[:-1], -1, l1), -1)  # (..., R, l1)
        return torch.matmul(U.transpose(-1, -2), X).reshape(*r.shape[:-1], self.n)

    def _line_plan(self, B: int, T1: int, device, weights=None, times=None):
        """The chunks of the lines route, shared by both directions: yields
        ``(g, b0, b1, m0, m1, W, F)`` per topology, chunk of samples and chunk of fields, with the
        decay factors of :meth:`_Lines.factors`. Each chunk of series, (bb, c, L l_line), goes
        through two GEMMs and a scaling; on CPU chunks that stay in cache (~2^18 elements,
        :data:`RHS_CACHE_ELEMENTS`) ran up to 2x faster than 2^22-2^24 ones (grid(50), B = 256)."""
        lines = self._lines
        width = lines.width
        budget = RHS_CACHE_ELEMENTS if torch.device(device).type == "cpu" else RHS_ELEMENTS
        ct = max(1, min(T1, budget // width))
        cb = max(1, min(B, budget // (ct * width))) if ct == T1 else 1
        for g in range(self.G):
            for m0, m1 in _spans(T1, ct):
                with single_threaded(serial(lines.U_other, (m1 - m0) * width)):  # elementwise
                    W, F = lines.factors(g, m0, m1, self.h, weights, times)
                for b0, b1 in _spans(B, cb):
                    yield g, b0, b1, m0, m1, W, F

    def _line_state(self, s: torch.Tensor) -> torch.Tensor:
        """Modal states (..., N), order (row frequency b, column frequency a) ``b * l1 + a``, as
        (..., l_other, l_line) for the lines' axis (a view); :meth:`_line_modes` the inverse."""
        l1, l2 = self.shape
        S = s.reshape(*s.shape[:-1], l2, l1)
        return S if self._lines.axis == "rows" else S.transpose(-1, -2)

    def _line_modes(self, S: torch.Tensor) -> torch.Tensor:
        """(..., l_other, l_line) back to modal states (..., N); the inverse of :meth:`_line_state`."""
        S = S if self._lines.axis == "rows" else S.transpose(-1, -2)
        return S.reshape(*S.shape[:-2], self.n)

    def weighted_time_sum(self, y3, weights, times=None):
        """``V^T sum_m w_m exp(-L t_m) C^T y_m`` (G, B, N) through the lattice's separability
        (``t_m = times[m]`` where given, any spacing: the decay factors are separable at any t).

        Mode (b, a) (row frequency b, column frequency a) has eigenvalue ``nu_b + mu_a`` and
        eigenvector ``U2[:, b] (x) U1[:, a]``. With the L lines (say rows r) that hold sensors
        and ``Yhat_m[r, a]`` the transform along each line of its zero-filled reads,

            s[b, a] = sum_(m, r) F[b, (m, r)] (exp(-mu_a t_m) Yhat_m[r, a]),
            F[b, (m, r)] = w_m exp(-nu_b t_m) U2[r, b],

        one (l2 x c L) @ (c L x l1) product per field and chunk of c samples after the line
        transform (an (L l1) x l1 product per sample): L (l1^2 + N) (M+1) multiply-adds per
        field instead of the general route's k N (M+1) (L = 5, k = 250 for the paper's first 5
        rows of a 50 x 50 grid, or for every 10th robot: 5 columns, the roles of the axes
        swapped). Falls back to the general route where that is cheaper (:func:`_line_layout`).
        Plain torch ops (the in-place products act on fresh outputs that autograd does not
        keep): differentiable in ``y3``, any device and dtype.
        """
        lines = self._lines
        if lines is None:
            return super().weighted_time_sum(y3, weights, times)
        G, B, T1, _ = y3.shape
        L, l_line = lines.U_other.shape[1], lines.U_line.shape[0]
        sums = {}
        for g, b0, b1, m0, m1, W, F in self._line_plan(B, T1, y3.device, weights, times):
            bb, c = b1 - b0, m1 - m0
            one = serial(y3, bb * c * lines.width)  # the elementwise passes; products threaded
            with single_threaded(one):
                D = lines.fill(g, y3[g, b0:b1, m0:m1])  # (bb, c, L l_line)
            Q = torch.matmul(D.reshape(bb * c * L, l_line), lines.U_line)
            with single_threaded(one):
                Q = Q.reshape(bb, c, L, l_line).mul_(W)  # exp(-mu_a t_m) Yhat_m[r, a]
            term = torch.matmul(F, Q.reshape(bb, c * L, l_line))  # (bb, l_other, l_line)
            sums[g, b0] = term if (g, b0) not in sums else sums[g, b0] + term
        cat = lambda parts, dim: parts[0] if len(parts) == 1 else torch.cat(parts, dim)
        s = torch.stack([cat([sums[key] for key in sorted(sums) if key[0] == g], 0)
                         for g in range(G)])  # (G, B, l_other, l_line)
        return self._line_modes(s)

    def time_reads(self, s, M, times=None):
        """The reads (G, B, M+1, k) of modal states ``s`` through the lattice's separability, the
        transpose of :meth:`weighted_time_sum` (same layout, decay factors and chunks):

            y_m[r, p] = sum_a U_line[p, a] exp(-mu_a t_m) sum_b F[b, (m, r)] s[b, a]

        (unit weights in F): per field and chunk of c samples one (c L x l_other) @
        (l_other x l_line) product, the scaling, and the transform along the L occupied lines
        (a (c L) x l_line by l_line x l_line product), then the sensors picked from the lines:
        L (N + l_line^2) (M+1) multiply-adds per field. Falls back to the general route where
        that is cheaper. Plain torch ops: differentiable in ``s``, any device and dtype.
        """
        lines = self._lines
        if lines is None:
            return super().time_reads(s, M, times)
        G, B, _ = s.shape
        L, l_line = lines.U_other.shape[1], lines.U_line.shape[0]
        S = self._line_state(s)  # (G, B, l_other, l_line)
        out = _Tiles((G, B, M + 1, self.k), s)
        for g, b0, b1, m0, m1, W, F in self._line_plan(B, M + 1, s.device, times=times):
            bb, c = b1 - b0, m1 - m0
            one = serial(s, bb * c * lines.width)  # the elementwise passes; products threaded
            Z = torch.matmul(F.T, S[g, b0:b1])  # (bb, c L, l_line)
            with single_threaded(one):
                Z = Z.reshape(bb, c, L, l_line).mul_(W)
            Y = torch.matmul(Z.reshape(bb * c * L, l_line), lines.U_line.T)  # along the lines
            with single_threaded(one):
                out.put(g, b0, m0, lines.pick(g, Y.reshape(bb, c, -1))[None])
        return out.result()


PROPAGATORS = {
    "expm": ExpmPropagator,
    "rk4": RK4Propagator,
    "chebyshev": ChebyshevPropagator,
    "eigh": EighPropagator,
    "spectral": None,  # resolved per network by resolve_propagator
}


def resolve_propagator(name: str, networks: list[Network]) -> str:
    """The concrete registry entry that ``name`` means for these networks."""
    if name not in (*PROPAGATORS, "auto"):
        raise ValueError(f"unknown propagator {name!r}; choose from {sorted([*PROPAGATORS, 'auto'])}")
    first = networks[0]
    same_lattice = (first.is_lattice and not first.is_weighted
                    and all(n.kind == first.kind and n.shape == first.shape for n in networks))
    if name == "spectral":
        return "lattice" if same_lattice else "eigh"
    if name == "auto":
        if first.n <= EIGH_MAX_N:
            return "eigh"
        if same_lattice:
            return "lattice"
        # A dense eigh of a few thousand robots takes seconds and makes every later product
        # exact and cheap; beyond it, a Chebyshev step is ~10-30 sparse products (RK4: ~500).
        return "eigh" if first.n <= EIGH_GENERAL_MAX_N else "chebyshev"
    return name


def capabilities(name: str) -> dict:
    """What the concrete registry entry ``name`` (:func:`resolve_propagator`'s answer) can do,
    without building it: ``{"exact": bool, "modal": bool}`` (the class attributes of the same
    names; :mod:`torchfield.plan` decides routes from them)."""
    classes = {"lattice": LatticePropagator, **{k: v for k, v in PROPAGATORS.items() if v is not None}}
    if name not in classes:
        raise ValueError(f"unknown propagator {name!r}; choose from {sorted(classes)}")
    cls = classes[name]
    return {"exact": bool(cls.exact), "modal": bool(cls.modal)}


def make_propagator(name: str, networks: list[Network], acc: torch.Tensor, h: float,
                    dtype=torch.float64, device=None, **options) -> Propagator:
    """Build the propagator ``name`` (see the module docstring) for ``networks`` and ``acc`` (G, k).

    Parameters
    ----------
    name : str
        ``"auto"``, ``"spectral"``, ``"eigh"``, ``"expm"``, ``"chebyshev"`` or ``"rk4"``.
    networks : list of Network
        The topologies, all with the same number of robots N.
    acc : LongTensor (G, k)
        The accessible robots of each topology.
    h : float
        The sample step ``1 / rate`` in seconds.
    dtype, device
        float64 on CPU by default.
    options
        Extra options of ``rk4`` and ``chebyshev`` (``tol``, ``T``, ``allow_slow``); the others
        take none.

    Returns
    -------
    Propagator
        The propagator that ``name`` resolves to for these networks (``P.name``; the name asked
        for is ``P.requested``).

    Raises
    ------
    ValueError
        If ``name`` is not a known propagator, or one sweep of rk4 or chebyshev is estimated at
        more than :data:`SLOW_SECONDS` where an exact propagator fits (:func:`check_work`;
        ``allow_slow=True`` runs it).

    Warns
    -----
    UserWarning
        ``"spectral"`` for networks that are not one unweighted lattice (``eigh`` runs).
    TypeError
        If options are given to a propagator that takes none.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> from torchfield.propagators import make_propagator
    >>> net = tf.grid(4)
    >>> P = make_propagator("auto", [net], net.first(4)[None], h=0.1)
    >>> x = torch.ones(1, 1, 16, dtype=torch.float64)  # consensus is a fixed point
    >>> P.name, P.exact, torch.allclose(P.decode(P.step(P.encode(x))), x)
    ('eigh', True, True)
    """
    P = build_propagator(name, networks, acc, h, dtype, device, **options)
    if name == "spectral" and P.name != "spectral":
        warn_spectral_fallback(networks[0].name if len(networks) == 1 else
                               f"a batch of {len(networks)} topologies that are not one lattice")
    check_work(P, 1, "one sweep (observe, or one product with G)")
    return P


def build_propagator(name: str, networks: list[Network], acc: torch.Tensor, h: float,
                     dtype=torch.float64, device=None, **options) -> Propagator:
    """:func:`make_propagator` without its checks (the cost of a sweep, the fallback of
    ``spectral``), for callers that make those for a whole of their own (a schedule)."""
    concrete = resolve_propagator(name, networks)
    cls = LatticePropagator if concrete == "lattice" else PROPAGATORS[concrete]
    if concrete not in ("rk4", "chebyshev") and options:
        raise TypeError(f"propagator {concrete!r} takes no options, got {sorted(options)}")
    P = cls(networks, acc, h, dtype, device, **options)
    P.requested = name
    return P


def warn_spectral_fallback(what: str, stacklevel: int = 4) -> None:
    """The warning of ``propagator='spectral'`` where no topology is an unweighted lattice."""
    import warnings

    warnings.warn(f"propagator='spectral' has a fast transform for unweighted chains, rings, grids "
                  f"and tori only (every topology of a batch the same lattice); {what} is not one: "
                  "running 'eigh' (exact; O(N^2) memory and an O(N^3) eigendecomposition). Ask for "
                  "propagator='eigh' (or 'auto') to choose it without this warning",
                  UserWarning, stacklevel=stacklevel)
