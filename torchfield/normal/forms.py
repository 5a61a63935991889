"""The forms of the sampled Gramian: matrix-free sweeps, and G held as (block-diagonal) matrices.

``SweepForm``   every product is a forward and an adjoint sweep (SPEC §3): any N, any
                propagator, memory of one state per field; no spectrum.
``BlockForm``   G held as ``nb`` symmetric blocks of size ``bs`` in some orthonormal
                coordinates ``s = encode(x)`` (permuted into blocks). Three instances:

                - ``dense``: physical coordinates, one N x N block (probed by sweeps, or in
                  closed form for the spectral propagators);
                - ``modal``: the propagator's modal coordinates, one block
                  ``G_hat = (V_S^T V_S) o K`` (closed form, O(N^2 k), SPEC §4);
                - ``rows`` (:class:`RowsForm`): a grid whose accessible robots are whole rows,
                  where ``G_hat`` splits into one ``l2 x l2`` block per column frequency
                  (SPEC §4, modal form): O(l1 l2^3) to factor instead of O(N^3), and blocks
                  are formed chunk by chunk, so N = 10^6 fits.

Factorisations (Cholesky per lam, one eigendecomposition) are cached on the form and shared
by :meth:`~torchfield.normal.base.NormalEquations.shift`.
"""

from __future__ import annotations

import torch

from ..dct import dct, idct
from ..networks import path_eigenvalues
from ..plan import CACHE_ELEMENTS, CHUNK_ELEMENTS
from ..timekernel import sampled_kernel, split_kernel, split_tables, time_factor
from .base import DivergenceError, NormalEquations

__all__ = ["BlockForm", "KernelForm", "RowsForm", "SweepForm"]

#: Elements of the (G, B, terms, N) states the kernel form transforms at once.
KERNEL_CHUNK_ELEMENTS = 1 << 16


class SweepForm(NormalEquations):
    """Matrix-free: ``G v`` by one forward and one adjoint sweep (SPEC §3)."""

    form = "sweep"

    def gram(self, v):
        obs = self.obs
        return obs.adjoint(obs.weighted(obs.forward(v)))

    def trace(self) -> torch.Tensor:
        """``tr G`` per topology (G,), float64, exactly: in closed form for the spectral
        propagators (``sum_n K_nn ||V_S e_n||^2``), else ``sum_{i in S} sum_m w_m
        ||exp(-L t_m) e_i||^2`` by stepping the accessible robots' unit vectors (chunked)."""
        if "trace" in self._cache:
            return self._cache["trace"]
        obs, P = self.obs, self.obs.propagator
        G, n, k = obs.topologies, obs.n, obs.k
        if not obs.plan.closed_form_time:
            self._cache["trace"] = total = self._probed_trace()
            return total
        acc = P.acc
        step = max(1, CHUNK_ELEMENTS // max(1, G * n))
        total = torch.zeros(G, dtype=torch.float64, device=self.device)
        modal = P.modal
        with torch.inference_mode(False), torch.no_grad():
            Kdiag = self._kernel_diagonal() if modal else None  # (G|1, N)
            w = obs.weights.double()
            for lo in range(0, k, step):
                idx = acc[:, lo:lo + step]
                eye = torch.zeros(G, idx.shape[1], n, dtype=self.dtype, device=self.device)
                eye.scatter_(2, idx[:, :, None], 1.0)
                s = P.encode(eye)
                if modal:
                    total += ((s.double() ** 2).sum(1) * Kdiag).sum(-1)
                    continue
                for m in range(obs.M + 1):  # the propagator's own steps: tr of *its* G
                    if m:
                        s = P.step(s)
                    total += w[m] * (P.decode(s).double() ** 2).sum((-2, -1))
        self._cache["trace"] = total
        return total

    def _probed_trace(self) -> torch.Tensor:
        """``tr G = sum_j sum_{m,a} W_ma (C Phi(t_m) e_j)_a^2`` from the reads of unit fields
        (lost samples, switching networks), float64 (G,); per-field masks: the largest."""
        obs = self.obs
        G, n = obs.topologies, obs.n
        total = torch.zeros(G, dtype=torch.float64, device=self.device)
        step = max(1, CHUNK_ELEMENTS // max(1, G * (obs.M + 1) * obs.k))
        W = obs.sampling.sample_weights().double()
        with torch.inference_mode(False), torch.no_grad():
            for lo in range(0, n, step):
                hi = min(n, lo + step)
                eye = torch.zeros(G, hi - lo, n, dtype=self.dtype, device=self.device)
                eye[:, torch.arange(hi - lo), torch.arange(lo, hi)] = 1.0
                Y = obs.forward(eye).double()  # (G, c, M+1, k)
                if obs.sampling.per_field:  # per-field masks: each field's own trace, the largest kept
                    total += torch.stack([(Y * Y * W[:, b:b + 1]).sum((1, 2, 3))
                                          for b in range(W.shape[1])]).amax(0)
                else:
                    total += (Y * Y * W).sum((1, 2, 3))
        return total

    def _kernel_diagonal(self) -> torch.Tensor:
        """``K_nn = sum_m w_m exp(-2 lambda_n t_m)`` (G, N), float64 (spectral propagators)."""
        r = self.obs.propagator.mu.double()[..., None]
        return sampled_kernel(r, r, self.obs.M, 1.0 / self.obs.rate)[..., 0, 0]


class KernelForm(SweepForm):
    """Matrix-free for the spectral propagators: the time kernel in low rank (SPEC §4).

    ``G_hat = (V_S^T V_S) o K`` with ``K ~ A A^T`` (:func:`~torchfield.timekernel.time_factor`,
    rank r ~ 20-40), so ``G_hat s = sum_j a_j o V_S^T V_S (a_j o s)``: 2 r transforms per
    product instead of the sweeps' 2 (M + 1), the same memory per field. By the Schur product
    theorem (``(V_S^T V_S)_nn <= 1``) the products are those of a Gramian within
    :attr:`product_error` of G in the 2-norm.
    """

    form = "kernel"

    def __init__(self, obs, lam: float = 0.0):
        super().__init__(obs, lam)
        P = obs.propagator
        rates = P.mu[:1] if P.mu.stride(0) == 0 else P.mu  # a lattice batch: one spectrum
        A, err = time_factor(rates.double(), obs.M, 1.0 / obs.rate)
        self._a = A.transpose(-1, -2).to(obs.dtype)[:, None]  # (G|1, 1, r, N)
        self.product_error = err
        self.rank = A.shape[-1]

    def _kernel_diagonal(self):  # the trace of *this* form's Gramian: diag(A A^T)
        return (self._a[:, 0].double() ** 2).sum(-2)

    def gram(self, v):
        P = self.obs.propagator
        s = P.encode(v)
        G, B, n = s.shape
        out = torch.zeros_like(s)
        # Few terms at a time: the transforms are memory-bound, and chunks that stay in cache
        # are 2-3x faster per term than one large batch (measured, N = 10^4, B = 8).
        step = max(1, KERNEL_CHUNK_ELEMENTS // max(1, G * B * n))
        for lo in range(0, self.rank, step):
            a = self._a[:, :, lo:lo + step]
            out = out + (P.scatter(P.read(s[:, :, None, :] * a)) * a).sum(2)
        return P.decode(out)


class BlockForm(NormalEquations):
    """G as ``nb`` blocks ``(G, nb, bs, bs)`` in coordinates ``encode``/``decode``, permuted by ``perm``.

    ``build(lo, hi)`` returns blocks ``lo..hi-1`` as (G, hi - lo, bs, bs); ``cache_blocks``
    says whether this object should keep them (False where the builder caches them itself).
    """

    has_matrix = True

    def __init__(self, obs, lam, form: str, build, nb: int, bs: int, encode=None, decode=None,
                 perm: torch.Tensor | None = None, cache_blocks: bool = True):
        super().__init__(obs, lam)
        self.form = form
        self._build, self.nb, self.bs = build, nb, bs
        ident = lambda t: t
        self.encode, self.decode = encode or ident, decode or ident
        self.perm = perm
        self.inv_perm = None if perm is None else torch.argsort(perm)
        fits = self.topologies * nb * bs * bs <= CACHE_ELEMENTS
        self._keep = cache_blocks and fits  # the blocks (False where the builder caches them)
        # the builder returns new tensors (True) or views of what it caches itself (False)
        self._fresh = cache_blocks
        self._keep_factors = fits  # Cholesky factors and the eigendecomposition

    # -------------------------------------------------------------- layout
    def to_blocks(self, v):
        """(G, B, N) fields -> (G, B, nb, bs) in block coordinates."""
        s = self.encode(v)
        if self.perm is not None:
            s = s[..., self.perm]
        return s.reshape(*s.shape[:-1], self.nb, self.bs)

    def from_blocks(self, sb):
        s = sb.reshape(*sb.shape[:-2], self.n)
        if self.inv_perm is not None:
            s = s[..., self.inv_perm]
        return self.decode(s)

    def _chunks(self):
        step = max(1, CHUNK_ELEMENTS // max(1, self.topologies * self.bs * self.bs))
        for lo in range(0, self.nb, step):
            yield lo, min(self.nb, lo + step)

    def blocks(self, lo: int = 0, hi: int | None = None) -> torch.Tensor:
        """Blocks ``lo..hi-1`` of G, (G, hi - lo, bs, bs); shared, do not modify."""
        hi = self.nb if hi is None else hi
        if self._keep:
            if "blocks" not in self._cache:
                with torch.inference_mode(False), torch.no_grad():
                    self._cache["blocks"] = self._build(0, self.nb)
            return self._cache["blocks"][:, lo:hi]
        with torch.inference_mode(False), torch.no_grad():
            return self._build(lo, hi)

    @staticmethod
    def _apply(sb, mats):
        """Per-block products: sb (G, B, c, bs), mats (G, c, bs, bs) -> (G, B, c, bs)."""
        return torch.matmul(sb.transpose(1, 2), mats).transpose(1, 2)

    def _blockwise(self, v, op):
        """``op(lo, hi, sb_chunk)`` over the chunks of ``v``'s block coordinates."""
        sb = self.to_blocks(v)
        out = torch.empty_like(sb)
        for lo, hi in self._chunks():
            out[:, :, lo:hi] = op(lo, hi, sb[:, :, lo:hi])
        return out

    # ------------------------------------------------------------ products
    def gram(self, v):
        memo = self._cache.get("gram_memo")  # G x of the last streamed solve (see solve)
        if memo is not None and memo[0] is v and not v.is_inference() and memo[1] == v._version:
            return memo[2].clone()  # a copy: the caller may write into it
        return self.from_blocks(self._blockwise(v, lambda lo, hi, s: self._apply(s, self.blocks(lo, hi))))

    # ------------------------------------------------------- factorisations
    def _prior_blocks(self) -> torch.Tensor:
        """The prior precision in this form's coordinates, ``E Lam E^T`` (G, 1, N, N) for
        ``s = E x`` (``encode``); the last one is kept."""
        if self.nb != 1 or self.perm is not None:
            raise ValueError(f"the {self.form!r} form holds G as {self.nb} blocks, which a prior "
                             "covariance couples: use form='modal' (spectral propagators) or "
                             "'dense', or method='cg'")
        key = ("prior", self.prior)
        if key not in self._cache:
            for old in [k for k in self._cache if isinstance(k, tuple) and k[0] == "prior"]:
                del self._cache[old]
            n = self.n
            Lam = self.prior.matrix(self.dtype, self.device).expand(self.topologies, n, n)
            S = self.encode(self.encode(Lam).transpose(-1, -2))  # E (Lam E^T)
            self._cache[key] = (0.5 * (S + S.transpose(-1, -2)))[:, None]
        return self._cache[key]

    def regularised(self) -> BlockForm:
        """``G + lam I (+ Lam)`` held as the Gramian of a form of its own (lam = 0, no prior), in
        this form's coordinates, cached: its ``eigh``, ``project``/``unproject``, ``solve`` and
        ``inverse_diagonal`` are those of the regularised matrix (the posterior with a prior
        covariance, SPEC §8). Its ``rhs`` and bounds are not meant (they are the observer's G's)."""
        key = ("regularised", self.lam, self.prior)
        if key not in self._cache:
            for old in [k for k in self._cache if isinstance(k, tuple) and k[0] == "regularised"]:
                del self._cache[old]
            eye = torch.eye(self.bs, dtype=self.dtype, device=self.device)
            reg = self.lam * eye + (self._prior_blocks() if self.prior is not None else 0.0)
            self._cache[key] = BlockForm(self.obs, 0.0, self.form,
                                         lambda lo, hi: self.blocks(lo, hi) + reg, self.nb,
                                         self.bs, self.encode, self.decode, self.perm)
        return self._cache[key]

    def _cholesky(self, lo, hi):
        """Cholesky factors of blocks lo..hi-1 of G + lam I (+ Lam); kept (for the last few
        lam) where they fit, formed chunk by chunk and dropped otherwise (N = 10^6 on whole rows)."""
        key = self._chol_key
        if key in self._cache:
            return self._cache[key][:, lo:hi]
        if not self._keep_factors:
            return self._cholesky_chunk(lo, hi)
        for old in [k for k in self._cache if isinstance(k, tuple) and k[0] == "chol"][:-2]:
            del self._cache[old]  # a lam sweep must not pile up factors
        self._cache[key] = torch.cat([self._cholesky_chunk(a, b) for a, b in self._chunks()], 1)
        return self._cache[key][:, lo:hi]

    def _cholesky_chunk(self, lo, hi, A=None):
        """Cholesky factors of blocks lo..hi-1 of G + lam I (+ Lam); ``A``: those blocks of G,
        just built, to which lam is added (in place where the builder made them anew, not
        where they are views of a Gramian it caches, e.g. the modal form's)."""
        with torch.inference_mode(False), torch.no_grad():
            if A is None or not self._fresh:
                A = self.blocks(lo, hi) if A is None else A
                eye = torch.eye(self.bs, dtype=A.dtype, device=A.device)
                A = A + self.lam * eye
            else:
                A.diagonal(dim1=-2, dim2=-1).add_(self.lam)
            if self.prior is not None:
                A = A + self._prior_blocks()
            chol, info = torch.linalg.cholesky_ex(A)
        if (info != 0).any():
            if self.prior is not None:
                raise DivergenceError(
                    f"G + Lam is not positive definite to working precision ({self.dtype}): use "
                    "float64, or a better-conditioned prior covariance")
            advice = "raise lam" + (", or use float64" if self.dtype != torch.float64 else "")
            raise DivergenceError(
                f"G + lam I is not positive definite to working precision (lam={self.lam:g}, "
                f"{self.dtype}): {advice}")
        return chol

    def solve(self, b):
        if not self._keep_factors and not self._keep and self.prior is None:
            return self._solve_streamed(b)

        def op(lo, hi, s):
            L = self._cholesky(lo, hi)
            rhs = s.transpose(1, 2).transpose(-1, -2)  # (G, c, bs, B)
            # Two triangular solves: ~10x faster than cholesky_solve here (measured, N = 4096).
            z = torch.linalg.solve_triangular(L, rhs, upper=False)
            x = torch.linalg.solve_triangular(L.mT, z, upper=True)
            return x.transpose(-1, -2).transpose(1, 2)

        return self.from_blocks(self._blockwise(b, op))

    def _solve_streamed(self, b):
        """``(G + lam I)^-1 b`` where neither the blocks nor their factors fit (N = 10^6 on whole
        rows): each chunk's blocks are built once, factored, used and dropped. While they are
        in memory they also give ``G x`` of the solution (``A x - lam x``, the same blocks the
        certificate would build again), kept for the next :meth:`gram` of that very tensor."""
        sb = self.to_blocks(b)
        xb, gb = torch.empty_like(sb), torch.empty_like(sb)
        for lo, hi in self._chunks():
            with torch.inference_mode(False), torch.no_grad():
                A = self._build(lo, hi)
            L = self._cholesky_chunk(lo, hi, A)  # A + lam I in place where A is the builder's own
            rhs = sb[:, :, lo:hi].transpose(1, 2).transpose(-1, -2)  # (G, c, bs, B)
            z = torch.linalg.solve_triangular(L, rhs, upper=False)
            x = torch.linalg.solve_triangular(L.mT, z, upper=True)
            xb[:, :, lo:hi] = x.transpose(-1, -2).transpose(1, 2)
            gx = torch.matmul(A, x)
            if self._fresh and self.lam:
                gx.sub_(x, alpha=self.lam)  # A holds G + lam I
            gb[:, :, lo:hi] = gx.transpose(-1, -2).transpose(1, 2)
            del A, L
        x = self.from_blocks(xb)
        if not x.is_inference():  # (an inference tensor has no version to tell a change)
            self._cache["gram_memo"] = (x, x._version, self.from_blocks(gb))
        return x

    def eigh(self):
        if "eigh" not in self._cache:
            if not self._keep_factors:
                raise ValueError(
                    f"the eigendecomposition of the {self.form!r} form needs "
                    f"{self.topologies * self.nb * self.bs ** 2 * 8 / 2**30:.1f} GiB; use a smaller network "
                    "or the matrix-free routes")
            gs, Us = [], []
            with torch.inference_mode(False), torch.no_grad():
                for lo, hi in self._chunks():
                    g, U = torch.linalg.eigh(self.blocks(lo, hi))
                    gs.append(g)
                    Us.append(U)
            self._cache["eigh"] = (torch.cat(gs, 1).reshape(self.topologies, self.n), torch.cat(Us, 1))
        return self._cache["eigh"]

    def project(self, v):
        _, U = self.eigh()
        return self._apply(self.to_blocks(v), U).reshape(*v.shape)

    def unproject(self, c):
        _, U = self.eigh()
        cb = c.reshape(*c.shape[:-1], self.nb, self.bs)
        return self.from_blocks(self._apply(cb, U.transpose(-1, -2)))

    def _weighted_eigvec_diag(self, f):
        """``diag(E diag(f) E^T)`` in physical coordinates, E the eigenvectors of G; f (G, N)."""
        if self.nb != 1 or self.perm is not None:  # pragma: no cover - block forms override
            raise NotImplementedError(f"{self.form!r}: no physical eigenvectors")
        _, U = self.eigh()
        rows = self.decode(U[:, 0].transpose(-1, -2))  # row j: eigenvector j at the robots
        return torch.einsum("gjn,gj->gn", rows * rows, f)

    def diagonal(self):
        if self.form == "dense":
            return torch.diagonal(self.blocks()[:, 0], dim1=-2, dim2=-1).clone()
        return self._weighted_eigvec_diag(self.eigh()[0])

    def inverse_diagonal(self):
        if self.prior is not None:
            return self.regularised().inverse_diagonal()
        g = self.eigh()[0]
        return self._weighted_eigvec_diag(1.0 / (g.clamp_min(0.0) + self.lam))

    def logdet(self):
        if self.prior is not None or self.lam > 0 and self.factor_cached() or "eigh" not in self._cache:
            total = torch.zeros(self.topologies, dtype=torch.float64, device=self.device)
            for lo, hi in self._chunks():
                L = self._cholesky(lo, hi)
                total += 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1).double()).sum((-2, -1))
            return total
        return super().logdet()


class RowsForm(BlockForm):
    """A grid whose accessible robots are whole rows: G_hat splits by column frequency (SPEC §4).

    Mode ``(b, a)`` (row frequency b, column frequency a) sits at modal index ``b l1 + a``.
    Reading whole rows R makes ``V_S^T V_S`` block diagonal in ``a``, with the same
    ``P = U_l2[R]^T U_l2[R]`` in every block, so block ``a`` is ``P o K_a``,
    ``(K_a)_bb' = sum_m w_m exp(-(2 mu_a + nu_b + nu_b') t_m)``.

    ``unit=True`` holds the unweighted sum ``sum_m Phi_m^T Phi_m`` instead (the information
    ``H^T H`` of i.i.d. sample noise, SPEC §12): ``w_m = 1``, i.e. ``(K_a + (h/2) (1 +
    exp(-s T))) / h`` per entry, the trapezoid sum with its two halved end terms made whole.
    """

    def __init__(self, obs, lam, rows: list[torch.Tensor], unit: bool = False):
        # G depends on the network, the accessible rows and the sampling only, so the 2-D
        # DCT diagonalises it whichever propagator runs the sweeps.
        l1, l2 = obs.network.shape
        h = 1.0 / obs.rate
        dt, dev = obs.dtype, obs.device
        self.l1, self.l2 = l1, l2
        self.U1 = dct(torch.eye(l1, dtype=dt, device=dev), -1)  # U1[c, a]: basis a at column c
        self.U2 = dct(torch.eye(l2, dtype=dt, device=dev), -1)
        self.mu = path_eigenvalues(l1, dt, dev)
        self.nu = path_eigenvalues(l2, dt, dev)
        self.Prow = torch.stack([self.U2[r.to(dev)].T @ self.U2[r.to(dev)] for r in rows])  # (G, l2, l2)
        M = obs.M
        a = torch.arange(l1, device=dev)
        perm = (torch.arange(l2, device=dev)[None, :] * l1 + a[:, None]).reshape(-1)

        # the per-pair tables of the block kernel, once for every chunk (P folded in for G = 1)
        tables = split_tables(self.nu, M, h, self.Prow[0] if len(rows) == 1 else None)

        one = len(rows) == 1
        eT = torch.exp(-self.nu * (M * h))

        def build(lo, hi):
            # (K_a)_bb' for rates mu_a + nu_b: split into 2 mu_a and nu_b + nu_b' (no exp per entry)
            K = split_kernel(2.0 * self.mu[lo:hi], self.nu, M, h, tables=tables)
            if unit:  # w_0 = w_M = 1, not h/2, and every other w_m = 1, not h
                ends = 1.0 + torch.exp(-2.0 * self.mu[lo:hi] * (M * h))[:, None, None] * torch.outer(eT, eT)
                K = (K + (0.5 * h) * (self.Prow[0] * ends if one else ends)) / h
            return K[None] if one else self.Prow[:, None] * K[None]

        def encode(x):  # mode (b, a) at b * l1 + a, as the lattice propagator orders it
            y = x.reshape(*x.shape[:-1], l2, l1)
            return dct(dct(y, -1), -2).reshape(x.shape)

        def decode(s):
            y = s.reshape(*s.shape[:-1], l2, l1)
            return idct(idct(y, -1), -2).reshape(s.shape)

        super().__init__(obs, lam, "rows", build, nb=l1, bs=l2, encode=encode, decode=decode,
                         perm=perm)

    def _weighted_eigvec_diag(self, f):
        W2 = self._cache.get("eigvec_sq")  # kept with the eigendecomposition: N l2 elements
        if W2 is None:
            _, U = self.eigh()  # (G, l1, l2, l2): block a, eigenvectors in columns
            W = torch.matmul(self.U2, U)  # (G, l1, l2 rows r, l2 eigvecs j)
            W2 = self._cache["eigvec_sq"] = (W * W, self.U1 * self.U1)
        W2, U1sq = W2
        if self.topologies == 1:  # f (J, N): J spectra at once, one batched product per block a
            fb = f.reshape(-1, self.l1, self.l2).permute(1, 2, 0)  # (l1 a, l2 j, J)
            D = torch.bmm(W2[0], fb).permute(2, 0, 1)  # (J, l1 a, l2 r)
        else:
            D = torch.matmul(W2, f.reshape(self.topologies, self.l1, self.l2, 1))[..., 0]  # (G, l1 a, l2 r)
        return torch.einsum("ca,gar->grc", U1sq, D).reshape(-1, self.n)
