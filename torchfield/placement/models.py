"""What the placement search works on: every robot's share ``G_i`` of the sampled Gramian
(SPEC §3, §8, §9) as a low-rank factor, ``G_i = Z_i Z_i^T``, ``G_S = sum_{i in S} G_i``.

:class:`_Model` is one fixed network in its modal coordinates (``G_i = (v_i v_i^T) o K``, one
time kernel ``K`` for every robot; i.i.d. loss scales ``K`` by the received fraction).
:class:`_FactorModel` serves what has no shared kernel, a switching schedule or a known
reception pattern per robot (SPEC §9): each robot's Gramian from its own sampled series, in
robot coordinates. Both offer the same methods to the greedy, the swap search and the
relaxation (``factors``, ``gains``, ``gram``, ``set_grams``, ``single_grams``, ``gram_z``,
``grad_diag``, ``values``).
"""

from __future__ import annotations

import math

import torch

from ..dct import dct, dct_basis, idct
from ..networks import Network
from ..observer import Observer
from ..sampling import as_mask, trapezoid_weights
from ..spectra import laplacian_eigh
from .priors import _reg

_F64 = torch.float64

# Elements of a (chunk, N, N) or (N, chunk * r) temporary held at once.
_CHUNK_ELEMENTS = 1 << 22


def _modal_bases(nets: list[Network]) -> tuple[torch.Tensor, torch.Tensor]:
    """Eigenvalues (G, N) and eigenvectors V (G, N, N), rows = robots, in float64.

    Chains and grids use the analytic DCT-II basis (SPEC §4); other graphs a (batched) dense
    ``eigh`` of the Laplacian.
    """
    lams, Vs = [None] * len(nets), [None] * len(nets)
    general = []
    cache = {}
    for g, net in enumerate(nets):
        if net.kind in ("chain", "grid") and not net.is_weighted:
            key = (net.kind, net.shape)
            if key not in cache:
                if net.kind == "chain":
                    V = dct_basis(net.n)
                else:
                    l1, l2 = net.shape
                    V = torch.kron(dct_basis(l2), dct_basis(l1))  # robot r*l1+c, mode b*l1+a
                cache[key] = (net.analytic_eigenvalues(), V)
            lams[g], Vs[g] = cache[key]
        else:
            general.append(g)
    if general:
        L = torch.stack([nets[g].dense_laplacian(_F64) for g in general])
        lam, V, _ = laplacian_eigh(L, [nets[g].component_labels() for g in general])
        for j, g in enumerate(general):
            lams[g], Vs[g] = lam[j].clamp_min(0.0), V[j]
    return torch.stack(lams), torch.stack(Vs)


#: Above this many robots, products with V on chains and grids use their fast transforms.
_FAST_V_MIN = 200


class _Model:
    """The modal model of one fixed network: ``V`` (N, N), time kernel ``K`` (N, N) and its factor ``Z`` (N, r).

    ``apply_V(X)`` / ``apply_VT(X)`` give ``V X`` / ``V^T X`` for X (N, c): on unweighted grids
    (``V = U_{l2} kron U_{l1}``, SPEC §4) two small dense factors, ``O(N (l1 + l2) c)``; on
    unweighted chains the DCT-III / DCT-II (``torchfield.dct``), ``O(N log N c)``; otherwise a
    dense product, ``O(N^2 c)``. The fast forms are used above :data:`_FAST_V_MIN` robots.
    """

    def __init__(self, lam: torch.Tensor, V: torch.Tensor, K: torch.Tensor, rank_rtol: float,
                 net: Network | None = None, M: int | None = None, h: float | None = None,
                 scale: float = 1.0):
        # scale: the expected received fraction 1 - loss (i.i.d. loss, SPEC §9): E[G_i] = s G_i
        K = K * scale if scale != 1.0 else K
        self.n = V.shape[0]
        self.incremental = True  # the greedy may keep every gain current (_greedy_incremental)
        self.lam, self.V, self.K = lam, V, K
        self._set_structure(net)
        if M is not None and self.n >= _FAST_V_MIN:
            # K = F F^T with F[n, m] = w_m^(1/2) exp(-lam_n t_m) (N x (M+1)): a thin SVD of F
            # gives K's eigenpairs (U, s^2) in O(N M^2) instead of eigh's O(N^3)

            t = torch.arange(M + 1, dtype=_F64) * h
            F = torch.exp(-lam[:, None] * t[None, :]) * (
                scale * trapezoid_weights(M, h, _F64, None)).sqrt()
            U, sv, _ = torch.linalg.svd(F, full_matrices=False)
            e = (sv**2).flip(0)
            U = U.flip(1)
            # the eigenvalues F's SVD cannot see (rank <= M + 1) are dropped too
            missing = max(self.n - e.numel(), 0)
        else:
            e, U = torch.linalg.eigh(K)
            missing = 0
        keep = e > rank_rtol * e[-1]
        self.Z = U[:, keep] * e[keep].sqrt()
        self.r = int(keep.sum())
        dropped = e[~keep]
        self.truncation = float(dropped.abs().max()) if dropped.numel() else 0.0
        if missing:
            self.truncation = max(self.truncation, float(rank_rtol * e[-1]))

    def _set_structure(self, net):
        self.structure = None
        if net is None or net.is_weighted or self.n < _FAST_V_MIN:
            return
        if net.kind == "grid":
            l1, l2 = net.shape
            self.structure = ("grid", dct_basis(l2), dct_basis(l1))
        elif net.kind == "chain":
            self.structure = ("chain",)

    def apply_V(self, X: torch.Tensor, transpose: bool = False) -> torch.Tensor:
        """``V X`` (or ``V^T X``) for X (N, c): (N, c) float64."""
        st = self.structure
        if st is None:
            return (self.V.T if transpose else self.V) @ X
        if st[0] == "chain":
            return dct(X, dim=0) if transpose else idct(X, dim=0)
        U2, U1 = st[1], st[2]
        if transpose:
            U2, U1 = U2.T, U1.T
        l2, l1, c = U2.shape[0], U1.shape[0], X.shape[1]
        Y = (U2 @ X.reshape(l2, l1 * c)).reshape(l2, l1, c)
        return torch.matmul(U1, Y).reshape(l2 * l1, c)

    def apply_VT(self, X: torch.Tensor) -> torch.Tensor:
        return self.apply_V(X, transpose=True)

    def apply_V2(self, X: torch.Tensor) -> torch.Tensor:
        """``(V o V) X`` (elementwise square of V): fast on grids (a Kronecker product of squares)."""
        st = self.structure
        if st is None or st[0] != "grid":
            return (self.V ** 2) @ X
        U2, U1 = st[1] ** 2, st[2] ** 2
        l2, l1, c = U2.shape[0], U1.shape[0], X.shape[1]
        Y = (U2 @ X.reshape(l2, l1 * c)).reshape(l2, l1, c)
        return torch.matmul(U1, Y).reshape(l2 * l1, c)

    # ---------------------------------------------------------------- exact evaluation
    def gram(self, S) -> torch.Tensor:
        """Modal sampled Gramian ``(V_S^T V_S) o K`` (N, N) of one set."""
        return self.set_grams(torch.as_tensor(S, dtype=torch.long)[None])[0]

    def set_grams(self, sets: torch.Tensor) -> torch.Tensor:
        """``G_S`` (b, N, N) of each row of ``sets`` (b, k), untruncated."""
        return modal_set_grams(self.V, self.K, sets)

    def single_grams(self, idx) -> torch.Tensor:
        """``G_i = (v_i v_i^T) o K`` (b, N, N) of the robots ``idx``."""
        v = self.V[torch.as_tensor(idx, dtype=torch.long)]
        return (v[:, :, None] * v[:, None, :]) * self.K

    def single_norm(self) -> float:
        """An upper bound on every ``||G_i||_2`` (``|v_i| <= 1`` entrywise)."""
        return float(self.K.diagonal().max())

    def gram_z(self, z: torch.Tensor) -> torch.Tensor:
        """``sum_i z_i G_i`` (N, N), modal: ``(V^T diag(z) V) o K``."""
        W = self.apply_VT(z[:, None] * self.V)
        return 0.5 * (W + W.T) * self.K

    def grad_diag(self, X: torch.Tensor) -> torch.Tensor:
        """``tr(G_i X) = v_i^T (X o K) v_i`` for every robot: (N,)."""
        B = self.apply_V(X * self.K)
        return (B * self.V).sum(1)

    def values(self, sets: torch.Tensor, criterion: str, lam) -> torch.Tensor:
        """Exact criterion of each row of ``sets`` (B, k) -> (B,) float64 (dense)."""
        return criterion_values(self.set_grams, sets, self.n, criterion, lam)

    # ------------------------------------------------------------------ low-rank gains
    def factors(self, idx) -> torch.Tensor:
        """``Z_i = diag(v_i) Z`` for the robots ``idx`` as one (N, b * r) matrix."""
        idx = torch.as_tensor(idx, dtype=torch.long)
        return (self.V[idx].T[:, :, None] * self.Z[:, None, :]).reshape(self.n, -1)

    def gains(self, Y: torch.Tensor, idx, criterion: str, keep: bool = False):
        """Gains of adding each robot of ``idx`` to the set whose ``(G_S + lam I)^-1`` is ``Y``.

        dopt: ``log det(I + Z_i^T Y Z_i)``; aopt: the fall of ``tr Y``,
        ``tr(H_i^-1 P_i^T P_i)`` with ``P_i = Y Z_i``, ``H_i = I + Z_i^T P_i``. Returns
        (gains (b,), and with ``keep`` the list of (P_i, chol H_i)).
        """
        idx = list(idx)
        r, n = self.r, self.n
        out, kept = [], []
        chunk = max(1, _CHUNK_ELEMENTS // (n * r))
        eye = torch.eye(r, dtype=_F64)
        for s in range(0, len(idx), chunk):
            part = idx[s:s + chunk]
            Zc = self.factors(part)  # (N, b r)
            P = (Y @ Zc).reshape(n, len(part), r).permute(1, 0, 2)  # (b, N, r)
            Zb = Zc.reshape(n, len(part), r).permute(1, 0, 2)
            H = eye + Zb.transpose(1, 2) @ P
            H = 0.5 * (H + H.transpose(1, 2))
            R, info = torch.linalg.cholesky_ex(H)
            if bool((info != 0).any()):
                raise FloatingPointError("lost positive definiteness in a rank update; "
                                         "increase lam")
            if criterion == "aopt":
                X = torch.cholesky_solve(P.transpose(1, 2) @ P, R)
                g = X.diagonal(dim1=1, dim2=2).sum(-1)
            else:
                g = 2.0 * R.diagonal(dim1=1, dim2=2).log().sum(-1)
            out.append(g)
            if keep:
                kept.extend(zip(P, R))
        return torch.cat(out), kept

    def singleton_gains(self, lam: float, criterion: str) -> torch.Tensor:
        """Gains of every robot added to the empty set (``Y = I / lam``), in O(N^2 r^2)."""
        n, r = self.n, self.r
        zz = (self.Z[:, :, None] * self.Z[:, None, :]).reshape(n, r * r)
        out = torch.empty(n, dtype=_F64)
        step = max(1, _CHUNK_ELEMENTS // (r * r * 4))
        eye = torch.eye(r, dtype=_F64)
        for s in range(0, n, step):
            Gm = ((self.V[s:s + step] ** 2) @ zz).reshape(-1, r, r)  # Z_i^T Z_i
            H = eye + Gm / lam
            R = torch.linalg.cholesky(0.5 * (H + H.transpose(1, 2)))
            if criterion == "aopt":
                X = torch.cholesky_solve(Gm / lam**2, R)
                out[s:s + step] = X.diagonal(dim1=1, dim2=2).sum(-1)
            else:
                out[s:s + step] = 2.0 * R.diagonal(dim1=1, dim2=2).log().sum(-1)
        return out


def _spectrum_value(ev: torch.Tensor, criterion: str) -> torch.Tensor:
    """Criterion from the ascending eigenvalues (..., N) of ``G_S + lam I``."""
    if criterion == "dopt":
        return ev.log().sum(-1)
    if criterion == "aopt":
        return (1.0 / ev).sum(-1)
    return ev[..., 0]


def modal_set_grams(V: torch.Tensor, K: torch.Tensor, sets: torch.Tensor) -> torch.Tensor:
    """Modal ``G_S = (V_S^T V_S) o K`` (b, N, N) for each row of ``sets`` (b, k)."""
    VS = V[sets]  # (b, k, N)
    return (VS.transpose(1, 2) @ VS) * K


def criterion_values(set_grams, sets: torch.Tensor, n: int, criterion: str, lam) -> torch.Tensor:
    """Exact criterion of each row of ``sets`` (B, k) -> (B,) float64, from ``set_grams(sets)``
    (the untruncated ``G_S`` of a chunk of sets, (b, N, N)) and the regulariser ``lam``."""
    out = torch.empty(sets.shape[0], dtype=_F64)
    chunk = max(1, _CHUNK_ELEMENTS // (n * n))
    eye = _reg(lam, n)  # lam I, or the prior's Lam (SPEC §8, smooth priors)
    for s in range(0, sets.shape[0], chunk):
        A = set_grams(sets[s:s + chunk]) + eye
        if n >= _FAST_V_MIN and criterion in ("dopt", "aopt"):
            # a Cholesky factorisation: ~N^3/3 flops against eigvalsh's ~4 N^3
            R, info = torch.linalg.cholesky_ex(0.5 * (A + A.transpose(1, 2)))
            if bool((info != 0).any()):
                raise FloatingPointError("G_S + lam I is not positive definite to rounding; "
                                         "increase lam")
            if criterion == "dopt":
                out[s:s + chunk] = 2.0 * R.diagonal(dim1=1, dim2=2).log().sum(-1)
            else:
                out[s:s + chunk] = torch.cholesky_inverse(R).diagonal(dim1=1, dim2=2).sum(-1)
            continue
        out[s:s + chunk] = _spectrum_value(torch.linalg.eigvalsh(A), criterion)
    return out


# ============================================================================ per-robot model
#: Exact per-robot Gramians kept for re-use (elements; 256 MiB in float64).
_CACHE_ELEMENTS = 1 << 25


def check_reception(mask, M: int, n: int) -> torch.Tensor:
    """A reception pattern (M+1, N) bool (True = robot i's sample m would arrive), validated."""
    import numpy as np

    if isinstance(mask, np.ndarray):
        mask = torch.from_numpy(mask)
    if isinstance(mask, torch.Tensor) and mask.dim() != 2:
        raise ValueError(f"mask must be (M+1, N) = ({M + 1}, {n}): one column per robot, the "
                         f"samples its link would deliver; got {tuple(mask.shape)}")
    try:
        return as_mask(mask, M, n)[0, 0]
    except ValueError as e:
        if "every sample is lost" in str(e):
            raise
        raise ValueError(f"mask must be (M+1, N) = ({M + 1}, {n}) for placement: one column per "
                         f"robot (True = received); got {tuple(torch.as_tensor(mask).shape)}") from None


class _RobotGrams:
    """Exact ``G_i`` (N, N) of single robots, from the library's own forward sweep (SPEC §9).

    ``G_i = s sum_m W_mi phi_mi phi_mi^T``, ``phi_mi = Phi(t_m)^T e_i`` (a schedule's
    ``Phi`` is the product of its intervals' propagators), ``W_mi`` the trapezoid weight where
    robot i's sample m is received (``mask`` (M+1, N) or all), ``s = 1 - loss``: an Observer
    reading a chunk of c robots is fed the N unit vectors, ``O(N^2 (M+1) c)`` per chunk. Results
    are cached up to :data:`_CACHE_ELEMENTS`."""

    def __init__(self, source, M: int, h: float, mask=None, scale: float = 1.0, times=None):
        self.source, self.M, self.h, self.mask, self.scale = source, M, h, mask, scale
        self.times = times  # per-robot sample times (N series, SPEC §13), or None: the grid
        self.n = source.n
        self._cache: dict[int, torch.Tensor] = {}

    def chunk(self) -> int:
        if self.times is not None:  # c robots' union grid holds at most c x the longest series
            longest = max(1, max(len(t) for t in self.times))
            return max(1, math.isqrt(max(1, _CHUNK_ELEMENTS // (self.n * longest))))
        return max(1, _CHUNK_ELEMENTS // (self.n * (self.M + 1)))

    def compute(self, idx: list[int]) -> torch.Tensor:
        """``G_i`` (c, N, N) for the robots ``idx``, computed afresh (and cached while room)."""

        if self.times is not None:  # each robot's own times and trapezoid weights (SPEC §13)
            obs = Observer(self.source, idx, times=[self.times[i] for i in idx])
        else:
            m = None if self.mask is None else self.mask[:, idx]
            obs = Observer(self.source, idx, T=self.M * self.h, rate=1.0 / self.h, mask=m)
        y = obs.forward(torch.eye(self.n, dtype=_F64)[None])[0]  # (N, M+1, c): y[b, m, a]
        W = obs.sampling.sample_weights()  # (M+1, 1), or (1, 1, M+1, c) with a mask
        W = W.reshape(-1, *W.shape[-2:])[0].expand(y.shape[1], len(idx))
        G = torch.einsum("bma,ma,cma->abc", y, W * self.scale, y)
        G = 0.5 * (G + G.transpose(1, 2))
        room = _CACHE_ELEMENTS // (self.n * self.n) - len(self._cache)
        for a, i in enumerate(idx[:max(room, 0)]):
            self._cache[i] = G[a]
        return G

    def __call__(self, idx) -> torch.Tensor:
        idx = [int(i) for i in torch.as_tensor(idx).reshape(-1).tolist()]
        missing = sorted({i for i in idx if i not in self._cache})
        fresh = {}
        for s in range(0, len(missing), self.chunk()):
            part = missing[s:s + self.chunk()]
            for i, Gi in zip(part, self.compute(part)):
                fresh[i] = Gi
        return torch.stack([self._cache[i] if i in self._cache else fresh[i] for i in idx])

    def set_grams(self, sets: torch.Tensor) -> torch.Tensor:
        """``G_S`` (b, N, N) of each row of ``sets`` (b, k)."""
        return torch.stack([self(row).sum(0) for row in sets])


class _FactorModel(_Model):
    """Placement model of a schedule or a known reception pattern, in robot coordinates.

    Every robot's exact Gramian (:class:`_RobotGrams`) is factored by ``eigh``:
    ``Z_i`` (N, r) keeps the eigenvalues above ``tol`` times robot i's largest, ``tol`` =
    max(``rank_rtol``, 4 N eps) (eigh resolves eigenvalues to ``~N eps ||G_i||``), and ranks
    are padded to a common r with zero columns. The greedy works on ``Z_i Z_i^T <= G_i``;
    ``truncation`` is the largest dropped eigenvalue plus eigh's backward error
    (``4 N eps max_i ||G_i||``), so ``G_i <= Z_i Z_i^T + truncation I``:
    the relaxation runs on that upper model (``gram_z``, ``grad_diag``), which keeps its bound
    rigorous for all three monotone criteria, and every reported value uses the exact ``G_i``.
    ``O(N^4)`` to build (the N eigendecompositions), ``N^2 r`` floats held.
    """

    def __init__(self, grams: _RobotGrams, rank_rtol: float):
        n = grams.n
        self.n, self.grams, self.incremental, self.structure = n, grams, False, None
        eps = torch.finfo(_F64).eps
        tol = max(rank_rtol, 4 * n * eps)
        parts, trunc = [], 0.0
        for s in range(0, n, grams.chunk()):
            e, U = torch.linalg.eigh(grams.compute(list(range(s, min(n, s + grams.chunk())))))
            keep = e > tol * e[:, -1:].clamp_min(0)  # a suffix: e ascends
            dropped = e.masked_fill(keep, 0.0).clamp_min(0.0)
            # eigh's backward error (~N eps ||G_i||) belongs to what the factor may miss too
            trunc = max(trunc, float(dropped.max()) + 4 * n * eps * float(e[:, -1].max()))
            rc = max(int(keep.sum(-1).max()), 1)
            parts.append((U * (e.clamp_min(0).sqrt() * keep)[:, None, :])[:, :, -rc:])
        self.r = max(p.shape[-1] for p in parts)
        Z = torch.zeros(n, n, self.r, dtype=_F64)  # (robot, N, r)
        s = 0
        for p in parts:
            Z[s:s + p.shape[0], :, self.r - p.shape[-1]:] = p
            s += p.shape[0]
        self.Zall = Z
        self.truncation = trunc

    def factors(self, idx) -> torch.Tensor:
        idx = torch.as_tensor(idx, dtype=torch.long)
        return self.Zall[idx].permute(1, 0, 2).reshape(self.n, -1)

    def gram(self, S) -> torch.Tensor:
        return self.grams(S).sum(0)

    def set_grams(self, sets: torch.Tensor) -> torch.Tensor:
        return self.grams.set_grams(sets)

    def single_grams(self, idx) -> torch.Tensor:
        return self.grams(idx)

    def single_norm(self) -> float:
        return float((self.Zall**2).sum((1, 2)).max()) + self.truncation

    def singleton_gains(self, lam: float, criterion: str) -> torch.Tensor:
        return self.gains(torch.eye(self.n, dtype=_F64) / lam, range(self.n), criterion)[0]

    def gram_z(self, z: torch.Tensor) -> torch.Tensor:
        Zf = self.Zall.permute(1, 0, 2)  # (N, robot, r)
        W = (Zf * z[None, :, None]).reshape(self.n, -1) @ Zf.reshape(self.n, -1).T
        W = 0.5 * (W + W.T)
        return W + float(z.sum()) * self.truncation * torch.eye(self.n, dtype=_F64)

    def grad_diag(self, X: torch.Tensor) -> torch.Tensor:
        Zf = self.Zall.permute(1, 0, 2)
        P = (X @ Zf.reshape(self.n, -1)).reshape(Zf.shape)
        return (P * Zf).sum((0, 2)) + self.truncation * float(X.diagonal().sum())
