"""The propagator ``spectral`` on lattices (SPEC §4): the orthonormal DCT-II for chains and
grids, the discrete Hartley transform for rings and tori, at O(N log N) per step; the reads
of whole grid rows, and the time products through the lattice's separability
(:class:`LatticePropagator`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from ..dct import dct, idct
from ..networks import cycle_eigenvalues, path_eigenvalues
from ..threads import single_threaded
from .modal import RHS_ELEMENTS, _decay, _ModalPropagator, _spans, _Tiles, serial

__all__ = ["RHS_CACHE_ELEMENTS", "LatticePropagator", "lattice_transform", "whole_rows"]

#: On CPU the lattice routes of :meth:`LatticePropagator.weighted_time_sum` and
#: :meth:`LatticePropagator.time_reads` work on chunks of series of about this many elements,
#: which stay in cache (their passes are memory-bound).
RHS_CACHE_ELEMENTS = 1 << 18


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
        self._set_spectrum(lam.expand(self.topologies, self.n))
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
                slot = torch.empty(self.topologies, l2, dtype=torch.long)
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
            g = range(self.topologies)[g]
            new._rows, new._slots = self._rows[g : g + 1], self._slots[g : g + 1]
        if self._lines is not None:
            new._lines = self._lines.select(range(self.topologies)[g])
        return new

    def _row_ops(self, dim):
        U = self._rows.reshape(self.topologies, *([1] * (dim - 2)), *self._rows.shape[1:])  # (G, .., R, l2)
        return U, self._slots.reshape(self.topologies, *([1] * (dim - 2)), self.k)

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
        for g in range(self.topologies):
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
