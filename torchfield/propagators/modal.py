"""The exact spectral propagators' shared core (SPEC §3, §4): a modal state
``L = V diag(mu) V^T``, an elementwise step, the closed-form sampled Gramian, and the time
products (``weighted_time_sum``, ``time_reads``) as a few large GEMMs, chunked to a memory
budget and assembled tile by tile.
"""

from __future__ import annotations

import torch

from ..blocksum import sample_matmul
from ..threads import single_threaded
from ..timekernel import sampled_kernel
from .base import BLOCK_ELEMENTS, Propagator

__all__ = ["DECAY_CACHE_ELEMENTS", "RHS_ELEMENTS", "SERIAL_ELEMENTS", "serial"]

#: Elements of the largest temporary that :meth:`Propagator.weighted_time_sum` and
#: :meth:`Propagator.time_reads` may hold at once (per chunk of fields and samples; 2^22 is
#: 32 MiB in float64).
RHS_ELEMENTS = 1 << 22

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
        return int(max(1, min(64, BLOCK_ELEMENTS // max(1, self.topologies * B * self.n))))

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
        G, k, n = self.topologies, self.k, self.n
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
            P = sample_matmul(yw.transpose(-1, -2), E[:, None])  # on every thread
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
        eye = torch.zeros(self.topologies, self.k, self.n, dtype=self.dtype, device=self.device)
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
            got = mask[:, 0].expand(self.topologies, -1, -1)
            step = max(1, (1 << 22) // self.n)
            out = []
            for g in range(self.topologies):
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
