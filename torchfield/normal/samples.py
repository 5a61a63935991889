"""The modal rows of per-robot samples (SPEC §13): reads, adjoint sums and the Gramian.

With per-robot times, sample ``s`` (robot ``a_s`` at time ``t_s``, weight ``w_s``) has the modal
row ``r_s = (C V)_(a_s) o exp(-lambda t_s)`` (N,): its read of a modal state is ``r_s . s``, the
adjoint of a residual ``c_s`` is ``sum_s c_s r_s`` and the modal Gramian is
``sum_s w_s r_s r_s^T`` (SPEC §4's modal form with the sum over the samples held, not a
closed-form time kernel). Two layouts of the rows:

``DenseRows``    the rows as one (G, n_s, N) matrix: any spectral propagator.
``LatticeRows``  a two-dimensional lattice (SPEC §4): mode ``(b, a)`` at ``b l1 + a`` has
                 ``lambda = nu_b + mu_a`` and ``(C V)_(i, (b, a)) = U2[r_i, b] U1[c_i, a]``, so
                 ``r_s = A_s (x) B_s`` with ``A_s = exp(-nu t_s) o U2[r_s]`` (l2,) and
                 ``B_s = exp(-mu t_s) o U1[c_s]`` (l1,): reads and sums cost ``n_s N`` per field
                 without an (n_s, N) matrix, and the Gramian
                 ``G[(b, a), (b', a')] = sum_s w_s A_sb A_sb' B_sa B_sa'`` needs only the
                 symmetric pairs ``b <= b'``, ``a <= a'``: one (p2 x n_s) @ (n_s x p1) product,
                 ``p = l (l + 1) / 2``, about a quarter of ``R^T diag(w) R``'s ``n_s N^2``.

The Gramian by distinct pair sums (:class:`PairSums`). In modal coordinates

    G = sum_a (v_a v_a^T) o K_a,    K_a(p, q) = sum_i w_(a,i) exp(-(lambda_p + lambda_q) t_(a,i)),

``v_a = (C V)_a``: ``K_a`` depends on the pair only through the sum ``lambda_p + lambda_q``. Where
the spectrum is built from a few *atoms* (values that are exactly equal floats), the distinct sums
are few: a chain's or ring's modes are one atom each (a ring's ``4 sin^2(pi j / n)`` and
``4 sin^2(pi (n - j) / n)`` are the same real number, taken as one atom: the value of the smaller
index), a grid's or torus's mode ``(b, a)`` is the two atoms ``nu_b, mu_a`` (one set of atoms for
both axes, so a square grid's ``nu = mu`` share them), so ``lambda_p + lambda_q`` is a multiset of
four atoms: grid(10) has 715 distinct sums for its 5050 mode pairs; any other spectrum's atoms
are its eigenvalues, exactly equal ones as one. Each robot's time sums are formed once per distinct sum, as products of
one exponential per atom and sample (``exp(-(u + v + x + y) t) = e_u e_v e_x e_y``, ``e_u =
exp(-u t)``: exact, no tolerance), in small GEMMs over each robot's samples (grouped by the
second-smallest atom, each multiset once), and scattered into the N x N table by an index map:
``n_s D`` multiply-adds for D distinct sums, plus ``3 k N^2`` for the scatter, against
``n_s p^2`` (``LatticeRows``) or ``n_s N^2`` (``DenseRows``); :func:`sample_rows` takes the
cheaper (a general graph, whose eigenvalues are distinct floats, keeps the rows' own product).
A block's sums, all at least ``values[0] + 3 values[c]``, stop where what is left is below
``2^-60`` of each sum (:func:`_tails`, SPEC §13): on the paper's grid over 50 s the last blocks
need a tenth of the samples, and the block products half the multiply-adds.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from ..blocksum import sample_matmul
from ..networks import cycle_eigenvalues, path_eigenvalues
from ..propagators import lattice_transform

__all__ = ["DenseRows", "LatticeRows", "PairSums", "sample_rows", "spectrum_atoms"]

#: Elements of the (G, B, n_s, l) temporaries of the lattice reads formed at once, and of the
#: (robots, factors, samples) and (robots, rows, N) temporaries of :class:`PairSums`.
_CHUNK = 1 << 22
#: Elements of the (rows, N, robots) temporaries of :meth:`PairSums.gram`'s scatter.
_SCATTER = 1 << 18


class DenseRows:
    """The rows ``R`` (G, n_s, N) of the samples held and their weights ``w`` (n_s,);
    ``pair_sums`` (:class:`PairSums` or None) forms the Gramian where it is cheaper."""

    def __init__(self, R: torch.Tensor, w: torch.Tensor, pair_sums=None):
        self.R, self.w, self.pair_sums = R, w, pair_sums

    def reads(self, s: torch.Tensor) -> torch.Tensor:
        """``r_s . state`` (G, B, n_s) for modal states (G, B, N)."""
        return torch.matmul(s, self.R.transpose(1, 2))

    def sums(self, c: torch.Tensor) -> torch.Tensor:
        """``sum_s c_s r_s`` (G, B, N) modal, for values (G, B, n_s)."""
        return sample_matmul(c, self.R)

    def gram(self, w: torch.Tensor | None = None) -> torch.Tensor:
        """``sum_s w_s r_s r_s^T`` (G, N, N), symmetric; ``w`` (n_s,): other weights than the
        samples' own (e.g. ``w_s^2``, the i.i.d. noise model's, SPEC §7, §13)."""
        if self.pair_sums is not None:
            return self.pair_sums.gram(w)
        w = self.w if w is None else w
        G = sample_matmul((self.R * w[:, None]).transpose(1, 2), self.R)
        return 0.5 * (G + G.transpose(1, 2))


class LatticeRows:
    """The rows ``r_s = A_s (x) B_s`` of a two-dimensional lattice (module docstring), held
    sample-minor: ``At`` (G, l2, n_s) and ``Bt`` (G, l1, n_s) the factors ``A``, ``B``
    transposed (products with a small S then run along the samples: 2x faster than the
    (n_s, l) layout's tall-skinny GEMMs, measured at n_s = 14 000, l = 10), weights ``w``
    (n_s,); ``pair_sums`` as :class:`DenseRows`'."""

    def __init__(self, At: torch.Tensor, Bt: torch.Tensor, w: torch.Tensor, pair_sums=None):
        self.At, self.Bt, self.w, self.pair_sums = At, Bt, w, pair_sums
        self.l2, self.l1 = At.shape[1], Bt.shape[1]

    def reads(self, s):
        G, Bf, _ = s.shape
        St = s.reshape(G, Bf, self.l2, self.l1).transpose(-1, -2)  # (G, B, l1, l2)
        step = max(1, _CHUNK // max(1, G * self.At.shape[-1] * self.l1))
        parts = []
        for lo in range(0, Bf, step):  # y_s = A_s^T S B_s: (S^T A^T) o B^T summed over a
            Z = torch.matmul(St[:, lo:lo + step], self.At[:, None])  # (G, b, l1, n_s)
            parts.append((Z * self.Bt[:, None]).sum(-2))
        return parts[0] if len(parts) == 1 else torch.cat(parts, 1)

    def sums(self, c):
        G, Bf, ns = c.shape
        step = max(1, _CHUNK // max(1, G * ns * self.l2))
        parts = []
        for lo in range(0, Bf, step):  # A^T diag(c) B per field
            Ac = self.At[:, None] * c[:, lo:lo + step, None, :]  # (G, b, l2, n_s)
            parts.append(sample_matmul(Ac, self.Bt[:, None].transpose(-1, -2)).flatten(-2))
        return parts[0] if len(parts) == 1 else torch.cat(parts, 1)

    def gram(self, w: torch.Tensor | None = None):
        if self.pair_sums is not None:
            return self.pair_sums.gram(w)
        l1, l2 = self.l1, self.l2
        At, Bt = self.At, self.Bt
        dev = At.device
        i2, j2 = torch.triu_indices(l2, l2, device=dev)
        i1, j1 = torch.triu_indices(l1, l1, device=dev)
        # the pairs (b, b' >= b) row block by row block, in triu order: contiguous products,
        # 5x faster than gathering the pairs' rows (measured, n_s = 14 000, l = 10)
        Aw = At * (self.w if w is None else w)
        AA = torch.cat([Aw[:, b:b + 1] * At[:, b:] for b in range(l2)], 1)  # (G, p2, n_s)
        BB = torch.cat([Bt[:, a:a + 1] * Bt[:, a:] for a in range(l1)], 1)  # (G, p1, n_s)
        H = sample_matmul(AA, BB.transpose(1, 2))  # (G, p2, p1): the symmetric pairs
        # (b, b') -> its pair's index, either order
        pair2 = torch.empty(l2, l2, dtype=torch.long, device=dev)
        pair2[i2, j2] = pair2[j2, i2] = torch.arange(i2.numel(), device=dev)
        pair1 = torch.empty(l1, l1, dtype=torch.long, device=dev)
        pair1[i1, j1] = pair1[j1, i1] = torch.arange(i1.numel(), device=dev)
        G4 = H[:, pair2][:, :, :, pair1]  # (G, l2 b, l2 b', l1 a, l1 a')
        n = l1 * l2
        return G4.permute(0, 1, 3, 2, 4).reshape(-1, n, n).contiguous()


# ------------------------------------------------------------------ distinct pair sums
def spectrum_atoms(obs, lam: torch.Tensor):
    """The modal eigenvalues as sums of atoms: ``(values, ids)``, ``values`` (n_at,) distinct
    floats in the spectrum's dtype and ``ids`` (N, r) long, mode p's eigenvalue being
    ``sum_j values[ids[p, j]]``; None where the topologies of a batch have spectra of their own.

    A chain or ring (r = 1) or a grid or torus (r = 2, mode ``(b, a)`` at ``b l1 + a``: atoms
    ``nu_b``, ``mu_a``) whose spectrum ``lam`` is exactly its analytic one: the one-dimensional
    eigenvalues, a ring's ``j`` and ``n - j`` as one (the value of the smaller index: the same
    real number, within rounding of ``lam``). Any other spectrum: its exactly equal eigenvalues
    (r = 1)."""
    if lam.shape[0] > 1 and not bool((lam == lam[:1]).all()):
        return None
    lam = lam[0]
    nets = obs.networks
    net = nets[0]
    axes = None
    if net.is_lattice and not net.is_weighted and all(n.kind == net.kind and n.shape == net.shape
                                                      for n in nets):
        analytic = net.analytic_eigenvalues(lam.dtype, lam.device)
        if analytic is not None and torch.equal(analytic, lam):
            ring = net.kind in ("ring", "torus")
            lengths = (net.n,) if len(net.shape) == 1 else (net.shape[1], net.shape[0])  # (b, a)
            axes = []
            for n in lengths:
                j = torch.arange(n, device=lam.device)
                canon = torch.minimum(j, n - j) if ring else j  # a ring's j and n - j: one value
                axes.append(_axis("ring" if ring else "chain", n, lam.dtype, lam.device)[0][canon])
    if axes is None:
        values, inv = torch.unique(lam, return_inverse=True)
        return values, inv[:, None]
    values, inv = torch.unique(torch.cat(axes), return_inverse=True)
    if len(axes) == 1:
        return values, inv[:, None]
    l2, l1 = axes[0].numel(), axes[1].numel()
    b, a = inv[:l2], inv[l2:]
    return values, torch.stack([b[:, None].expand(l2, l1).reshape(-1),
                                a[None, :].expand(l2, l1).reshape(-1)], 1)


def _span(idx: np.ndarray):
    """``(lo, hi)`` where the sorted indices ``idx`` are the range lo..hi-1, else ``idx``."""
    if idx.size and idx[-1] - idx[0] + 1 == idx.size:
        return int(idx[0]), int(idx[-1]) + 1
    return idx


@functools.lru_cache(maxsize=16)
def _plan(ids_bytes: bytes, N: int, r: int, n: int):
    """The plan of :class:`PairSums` for atoms ``ids`` (N, r) of ``n`` atoms, or None where the
    distinct sums are no fewer than the pairs of pairs (r = 2 without coincidences). Kept for
    the last few spectra: a new observer of the same lattice reuses it.

    r = 1: one block, every atom against every atom. r = 2: the right factors are the pairs
    ``(u, v)`` of atoms in ascending code order, built per first atom ``u`` over its run of
    second atoms; each multiset ``j1 <= j2 <= j3 <= j4`` is entry ``(j1, (j3, j4))`` of the
    block of its second-smallest atom ``c = j2``, whose left factors are ``e_j1 e_c w``."""
    ids = np.frombuffer(ids_bytes, dtype=np.int64).reshape(N, r)
    if r == 1:
        u = ids[:, 0]
        # K[u, v] and K[v, u] round differently: one of them for both orders (G exactly symmetric)
        lo, hi = np.minimum(u[:, None], u[None, :]), np.maximum(u[:, None], u[None, :])
        return {"r": 1, "entries": n * n, "index": lo * n + hi, "upper": _upper(lo * n + hi)}
    per_axis = []
    for x in range(2):
        atoms = np.unique(ids[:, x])
        iu, ju = np.triu_indices(atoms.size)
        pid = np.empty((n, n), dtype=np.int64)
        pid[atoms[iu], atoms[ju]] = pid[atoms[ju], atoms[iu]] = np.arange(iu.size)
        per_axis.append((atoms[iu], atoms[ju], pid))
    (u0, v0, pid0), (u1, v1, pid1) = per_axis
    n0, n1 = u0.size, u1.size
    quad = np.sort(np.stack([np.repeat(u0, n1), np.repeat(v0, n1), np.tile(u1, n0),
                             np.tile(v1, n0)], 1), 1)  # (n0 n1, 4), ascending per cell
    code = ((quad[:, 0] * n + quad[:, 1]) * n + quad[:, 2]) * n + quad[:, 3]
    distinct, first, cell_to_d = np.unique(code, return_index=True, return_inverse=True)
    q = quad[first]  # (D, 4): the distinct multisets
    groups, entries = [], 0
    for c in np.unique(q[:, 1]):  # each multiset once, by its second-smallest atom
        sel = np.flatnonzero(q[:, 1] == c)
        left = np.unique(q[sel, 0])
        right = np.unique(q[sel, 2] * n + q[sel, 3])
        groups.append((int(c), sel, left, right))
        entries += left.size * right.size
    if entries >= n0 * n1:
        return None
    rcodes = np.unique(np.concatenate([g[3] for g in groups]))
    ru = rcodes // n
    right_rows = []  # per first atom u: its second atoms, a range where they are one
    for u in np.unique(ru):
        right_rows.append((int(u), _span(rcodes[ru == u] % n)))
    pos = np.empty(distinct.size, dtype=np.int64)
    off, blocks = 0, []
    for c, sel, left, right in groups:
        il = np.searchsorted(left, q[sel, 0])
        ir = np.searchsorted(right, q[sel, 2] * n + q[sel, 3])
        pos[sel] = off + il * right.size + ir
        blocks.append((c, _span(left), _span(np.searchsorted(rcodes, right))))
        off += left.size * right.size
    cell = pid0[ids[:, 0][:, None], ids[:, 0][None, :]] * n1 + \
        pid1[ids[:, 1][:, None], ids[:, 1][None, :]]  # (N, N) -> (axis-0 pair, axis-1 pair)
    index = pos[cell_to_d][cell]
    return {"r": 2, "entries": entries, "index": index, "upper": _upper(index), "right": right_rows,
            "blocks": blocks, "factors": rcodes.size}


#: A time sum stops where what it leaves out is below this fraction of it (SPEC §13): far below
#: its own rounding (~n eps), so G is the exact sums' to rounding.
_TAIL = 2.0 ** -60
#: The share of a robot's total weight that fixes the time ``tau`` the bound starts from.
_HEAD = 2.0 ** -10


def _tails(T: np.ndarray, W: np.ndarray, sizes: np.ndarray):
    """``cut(s)``: how many of the padded samples (robots, run) the time sums at ``s >= 0`` need,
    the rest being below :data:`_TAIL` of each sum (SPEC §13). With ``tau`` the time by which a
    robot holds :data:`_HEAD` of its total weight ``W``, ``K(s) >= _HEAD W exp(-s tau)``, and
    the samples at ``t >= t_c`` add at most ``W exp(-s t_c)``: ``t_c = tau + ln(1 / (_HEAD
    _TAIL)) / s`` suffices. Weights must be >= 0 (else every sample is kept)."""
    run = T.shape[1]
    if run == 0 or (W < 0).any():
        return lambda s: run
    total = W.sum(1)
    head = np.argmax(np.cumsum(W, 1) >= _HEAD * total[:, None], 1)
    tau = T[np.arange(T.shape[0]), head]
    held = np.arange(run)[None, :] < sizes[:, None]
    span = np.log(1.0 / (_HEAD * _TAIL))

    def cut(s: float) -> int:
        if not s > 0:
            return run
        # each robot's times ascend: the samples before t_c are a prefix of its run
        kept = ((T < (tau + span / s)[:, None]) & held).sum(1)
        return max(1, int(kept.max()))

    return cut


def _upper(index: np.ndarray):
    """``(p, q, entry, p N + q, q N + p)`` of the mode pairs ``p <= q`` for a plan's (N, N)
    ``index``: each pair once, its time sum, and its two places in the flat (N N) Gramian."""
    N = index.shape[0]
    p, q = np.triu_indices(N)
    return p, q, index[p, q], p * N + q, q * N + p


def _take(E: torch.Tensor, part) -> torch.Tensor:
    """Rows ``part`` (a range ``(lo, hi)`` or indices) of E along dim 1: a view where a range."""
    if isinstance(part, tuple):
        return E[:, part[0]:part[1]]
    return E.index_select(1, torch.from_numpy(part).to(E.device))


class PairSums:
    """The modal Gramian ``sum_a (v_a v_a^T) o K_a`` from each robot's time sums at the distinct
    pair sums of eigenvalues (module docstring).

    ``values``, ``ids`` from :func:`spectrum_atoms`; ``Vc`` (G, k, N) the accessible modes;
    ``t``, ``w`` (n_s,) float64 numpy the samples' times and weights robot by robot and
    ``offsets`` (k+1,) each robot's run (:meth:`torchfield.sampling.Sampling.held`). Each
    robot's samples are padded to the longest run (weight 0); ``plan`` (:func:`_plan`) says which
    products of exponentials make which time sums, ``index`` (N, N) maps each mode pair to its
    entry, and ``entries`` is the number of time sums per robot (the work per sample)."""

    def __init__(self, values, ids, Vc, t, w, offsets):
        self.values, self.Vc = values, Vc
        self.t, self.w, self.offsets = t, w, offsets
        ids = np.ascontiguousarray(ids.cpu().numpy().astype(np.int64))
        self.plan = _plan(ids.tobytes(), *ids.shape, values.numel())
        self.entries = None if self.plan is None else self.plan["entries"]

    def cost(self) -> float:
        """The work of :meth:`gram` in multiply-adds of one large GEMM (inf where there is no
        plan): the time sums over the padded runs in small products (weighed 2) and the scatter
        into (N, N), a gather and two products per robot and mode pair (weighed 10: memory-bound;
        both weights measured on one CPU core, grid(10) and grid(30))."""
        if self.plan is None:
            return float("inf")
        k = self.offsets.size - 1
        run = int(np.diff(self.offsets).max()) if k else 0
        return float(2 * k * run * self.entries + 10 * self.Vc.shape[0] * k * self.plan["index"].size)

    def _time_sums(self, lo: int, hi: int, w: np.ndarray) -> torch.Tensor:
        """The time sums (hi - lo, entries) of robots lo..hi-1 with sample weights ``w``
        (n_s,), flattened block by block."""
        Vc, plan = self.Vc, self.plan
        dtype, dev = Vc.dtype, Vc.device
        sizes = np.diff(self.offsets[lo:hi + 1])
        run = max(1, int(sizes.max()))
        # each robot's samples padded to the longest run: weight 0 (time 0) where it has none
        rows = np.repeat(np.arange(hi - lo), sizes)
        cols = np.arange(sizes.sum()) - np.repeat(self.offsets[lo:hi] - self.offsets[lo], sizes)
        span = slice(self.offsets[lo], self.offsets[hi])
        T_np = np.zeros((hi - lo, run))
        W_np = np.zeros((hi - lo, run))
        T_np[rows, cols], W_np[rows, cols] = self.t[span], w[span]
        T = torch.from_numpy(T_np).to(dtype=dtype, device=dev)
        W = torch.from_numpy(W_np).to(dtype=dtype, device=dev)
        E = torch.exp(-self.values.to(dtype)[None, :, None] * T[:, None, :])  # (robots, atoms, run)
        EW = E * W[:, None, :]
        if plan["r"] == 1:
            return sample_matmul(EW, E.transpose(1, 2)).flatten(1)
        # the right factors e_u e_v, pairs in code order; each block's a range of them. Products
        # written in place (out=): a cat would copy the (robots, factors, run) tables once more
        robots = hi - lo
        F = torch.empty(robots, plan["factors"], run, dtype=dtype, device=dev)
        at = 0
        for u, v in plan["right"]:
            part = _take(E, v)
            torch.mul(E[:, u:u + 1], part, out=F[:, at:at + part.shape[1]])
            at += part.shape[1]
        out = torch.empty(robots, plan["entries"], dtype=dtype, device=dev)
        at = 0
        horizon = _tails(T_np, W_np, sizes)
        values = self.values.double().cpu().numpy()
        for c, left, right in plan["blocks"]:
            # every sum of this block is at least values[0] + 3 values[c] (atoms ascending)
            cut = horizon(values[0] + 3 * values[c])
            L = _take(EW[:, :, :cut], left) * E[:, c:c + 1, :cut]
            R = _take(F[:, :, :cut], right)
            size = L.shape[1] * R.shape[1]
            out[:, at:at + size] = sample_matmul(L, R.transpose(1, 2)).flatten(1)
            at += size
        return out

    def gram(self, w: torch.Tensor | None = None) -> torch.Tensor:
        """``sum_s w_s r_s r_s^T`` (G, N, N) in modal coordinates, exactly symmetric (``v_ap v_aq
        = v_aq v_ap``, and ``index`` gives (p, q) and (q, p) the same time sum); ``w`` (n_s,)
        in place of the samples' own weights."""
        w = self.w if w is None else w.double().cpu().numpy()
        Vc = self.Vc
        Gt, k, N = Vc.shape
        dev = Vc.device
        # the pairs p <= q once: (q, p) gets the same value, so G is exactly symmetric
        p, q, index, pq, qp = (torch.from_numpy(x).to(dev) for x in self.plan["upper"])
        upper = torch.zeros(Gt, p.numel(), dtype=Vc.dtype, device=dev)
        # per robot: the factors (and a block's copies of them) over its padded run
        width = self.plan.get("factors", self.values.numel())
        per_robot = 2 * width * max(1, int(np.diff(self.offsets).max()))
        step = max(1, min(k, _CHUNK // max(1, per_robot)))
        for lo in range(0, k, step):
            hi = min(k, lo + step)
            Kt = self._time_sums(lo, hi, w).T.contiguous()  # (entries, robots): robots innermost
            rows = max(1, _SCATTER // max(1, hi - lo))  # temporaries that stay in cache
            vt = Vc[:, lo:hi].transpose(1, 2).contiguous()  # (G, N, robots): rows gathered below
            for j0 in range(0, p.numel(), rows):
                j1 = min(p.numel(), j0 + rows)
                Kg = Kt.index_select(0, index[j0:j1])  # (pairs, robots)
                for g in range(Gt):
                    vv = vt[g].index_select(0, p[j0:j1]) * vt[g].index_select(0, q[j0:j1])
                    upper[g, j0:j1] += (vv * Kg).sum(-1)
        out = torch.empty(Gt, N * N, dtype=Vc.dtype, device=dev)
        out.index_copy_(1, pq, upper).index_copy_(1, qp, upper)
        return out.reshape(Gt, N, N)


# ----------------------------------------------------------------------------- the rows
@functools.lru_cache(maxsize=32)
def _axis(line: str, n: int, dtype, device):
    """``(eigenvalues, U)`` of one lattice axis, a ``"chain"`` or ``"ring"`` of ``n``: its
    analytic spectrum and its 1-D transform (row i the basis at site i, as ``lattice_transform``
    of ``e_i``). Kept for the last few axes: every observer of a lattice asks for the same
    (read only)."""
    f = path_eigenvalues if line == "chain" else cycle_eigenvalues
    return f(n, dtype, device), lattice_transform(torch.eye(n, dtype=dtype, device=device), line, (n,))


def _lattice_factors(obs, t, lam, Vc, a):
    """``(At, Bt)`` of :class:`LatticeRows` where ``obs`` is one two-dimensional lattice whose
    modal order, spectrum and accessible rows are separable as SPEC §4 says (checked), else
    None."""
    net = obs.networks[0]
    if lam.shape[0] > 1 and bool((lam == lam[:1]).all()):  # a batch of one lattice under eigh
        lam = lam[:1]
    if not (net.is_lattice and not net.is_weighted and len(net.shape) == 2 and lam.shape[0] == 1
            and all(n.kind == net.kind and n.shape == net.shape for n in obs.networks)):
        return None
    l1, l2 = net.shape
    line = "chain" if net.kind == "grid" else "ring"
    (mu, U1), (nu, U2) = _axis(line, l1, lam.dtype, lam.device), _axis(line, l2, lam.dtype, lam.device)
    if not torch.equal((nu[:, None] + mu[None, :]).reshape(-1), lam[0]):
        return None
    acc = obs.propagator.acc  # (G, k)
    rows, cols = acc // l1, acc % l1
    sep = (U2[rows][:, :, :, None] * U1[cols][:, :, None, :]).reshape(Vc.shape)
    if not torch.allclose(sep, Vc, rtol=0, atol=64 * torch.finfo(lam.dtype).eps):
        return None
    # each robot's factor rows once, then one gather per sample (not n_s rows of U)
    decay = torch.exp(-mu[:, None] * t)  # (l1, n_s); a square lattice's nu is the same
    At = decay if torch.equal(nu, mu) else torch.exp(-nu[:, None] * t)
    # rows gathered, then transposed (index_select along the last dim is 4x slower)
    At = At * U2[rows].index_select(1, a).transpose(1, 2)  # (G, l2, n_s)
    Bt = decay * U1[cols].index_select(1, a).transpose(1, 2)  # (G, l1, n_s)
    return At, Bt


def sample_rows(obs, m: torch.Tensor, a: torch.Tensor, w: torch.Tensor, max_elements: int,
                held=None):
    """The rows of the samples held (union time ``m``, robot ``a``, weight ``w``; each (n_s,)) of
    an observer with a spectral propagator: :class:`LatticeRows` where the lattice separates,
    else :class:`DenseRows` where its (G, n_s, N) matrix holds at most ``max_elements``, else None.

    With ``held`` (:meth:`torchfield.sampling.Sampling.held`, the same samples robot by robot)
    their Gramian is formed by distinct pair sums (:class:`PairSums`) where that costs fewer
    multiply-adds than the rows' own product."""
    P = obs.propagator
    lam = P.mu[:1] if P.mu.stride(0) == 0 else P.mu  # (G|1, N)
    Vc = P.accessible_modes()  # (G, k, N)
    t = obs.times.index_select(0, m)
    ab = _lattice_factors(obs, t, lam, Vc, a)
    if ab is not None:
        if ab[0].numel() + ab[1].numel() > max_elements:
            return None
        l2, l1 = ab[0].shape[1], ab[1].shape[1]
        own = m.numel() * (l2 * (l2 + 1) // 2) * (l1 * (l1 + 1) // 2)
    else:
        if Vc.shape[0] * m.numel() * Vc.shape[-1] > max_elements:
            return None
        own = m.numel() * Vc.shape[-1] ** 2
    sums = None
    if held is not None:
        atoms = spectrum_atoms(obs, lam)
        if atoms is not None:
            _, _, w_np, t_np, offsets = held
            sums = PairSums(*atoms, Vc, t_np, w_np, offsets)
            sums = sums if sums.cost() < own * Vc.shape[0] else None
    if ab is not None:
        return LatticeRows(*ab, w, sums)
    R = torch.exp(-t[None, :, None] * lam[:, None, :]) * Vc.index_select(1, a)
    return DenseRows(R, w, sums)
