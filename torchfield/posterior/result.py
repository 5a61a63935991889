"""The result of :func:`~torchfield.posterior.posterior`: the Gaussian posterior of x0 (SPEC §7)
with its covariance, exact draws and credible intervals, from G's eigendecomposition."""

from __future__ import annotations

from dataclasses import dataclass, field
from statistics import NormalDist

import torch

from ..noise import LamChoice
from ..observer import check_number
from .iid import _psd_root, _solve_end_rows

#: :meth:`Posterior.covariance` forms dense (N, N) matrices up to this many robots.
COV_MAX_N = 4096

_F64 = torch.float64


@dataclass
class Posterior:
    """The Gaussian posterior of x0 given y (SPEC §7); ``*batch`` is the batch shape of ``y``.

    Attributes
    ----------
    mean : (*batch, N) the posterior mean ``x*`` (field units).
    std : posterior standard deviation per robot (field units): (N,) for one network, (G, N) for
        a topology batch, when one lam and one sigma serve every field; (*batch, N) otherwise.
        ``diag(Sigma)^(1/2)`` for ``noise="weighted"``, ``diag(Cov)^(1/2)`` for ``"iid"``.
    lam : (*batch,) float64, the Tikhonov weight per field (given, or chosen by ``rule``; ``nan``
        with ``prior_cov``, whose weight is the matrix ``Lam = sigma^2 h C^-1``).
    sigma : (*batch,) float64, the noise standard deviation per field: given, or chosen by the
        evidence rule (``sigma=None``; ``info["sigma_rule"]``).
    rule : the rule that chose lam, or None.
    cov : the covariance (N, N) (or (G, N, N), or (*batch, N, N) as for ``std``) when
        N <= :data:`COV_MAX_N`, else None (see :meth:`covariance`).
    choice : the :class:`~torchfield.noise.LamChoice` when a rule chose lam.
    noise : ``"weighted"`` (``Sigma = sigma^2 h (G + lam I)^-1``, SPEC §7) or ``"iid"`` (the
        covariance of ``x* - x0`` under the same noise on every sample;
        :mod:`torchfield.posterior`).
    std_error : a rigorous bound on the relative error of ``std``, shaped like ``lam`` (per
        field): on the exact route 0 (exact to rounding) for the exact propagators and from
        their ``2 tol T`` for the polynomial ones (rk4, chebyshev); on the kernel-SVD and
        low-rank routes from the bound ``||G - G_r||_2 <= gap`` (:mod:`torchfield.normal.svd`,
        :mod:`torchfield.normal.lowrank`). The iid model's bound (weighted part and downdate) is
        looser than the weighted model's.
    info : ``route`` (``"exact"``/``"kernel-svd"``/``"lowrank"``), ``route_reason`` (why that
        route), ``form``, ``sigma_rule`` (``"given"``, or ``"evidence"`` where sigma was profiled
        by the evidence rule); on the kernel-SVD and low-rank routes also ``rank``, ``gap`` (G,),
        ``mean_error_bound`` (*batch,) (the mean is CG-refined on G and certified like
        :func:`torchfield.reconstruct`) and ``mean_iterations``; kernel-SVD also
        ``time_terms``, ``time_terms_max`` and ``product_error``.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> obs = tf.Observer(tf.chain(8), [0], T=5.0, rate=10.0)
    >>> y = obs.observe(tf.gaussian_field(obs.network.positions))
    >>> post = tf.posterior(obs, y, lam=1e-2, sigma=0.01)
    >>> lo, hi = post.interval(0.9)
    >>> bool((lo < post.mean).all()), post.sample(3, torch.Generator().manual_seed(0)).shape
    (True, torch.Size([3, 8]))
    """

    mean: torch.Tensor
    std: torch.Tensor
    lam: torch.Tensor
    sigma: torch.Tensor
    rule: str | None = None
    choice: LamChoice | None = None
    noise: str = "weighted"
    std_error: torch.Tensor | None = None
    info: dict = field(default_factory=dict)
    _ctx: dict = field(default_factory=dict, repr=False)

    @property
    def shared(self) -> bool:
        """True when ``std`` is shared by every field of a network."""
        return self._ctx["shared"]

    @property
    def cov(self) -> torch.Tensor | None:
        return self.covariance() if self._ctx["n"] <= COV_MAX_N else None

    def _scale(self):
        """(G, B', 1) of ``sigma^2 h`` and lam, B' = 1 when shared."""
        c = self._ctx
        return c["s2"], c["lam"]

    def covariance(self) -> torch.Tensor:
        """The covariance as a dense matrix (field units^2): (N, N), (G, N, N) or (*batch, N, N).

        ``sigma^2 h (G + lam I)^-1`` for ``noise="weighted"``; for ``"iid"`` minus the downdate
        ``(sigma^2 h^2 / 4) A^-1 E E^T A^-1`` (:mod:`torchfield.posterior`). Refused (ValueError)
        above :data:`COV_MAX_N` robots: use :attr:`std`, :meth:`sample`."""
        c = self._ctx
        n = c["n"]
        if n > COV_MAX_N:
            raise ValueError(f"the dense posterior covariance of N = {n} robots needs "
                             f"{n * n * 8 / 2**30:.1f} GiB; use .std, .interval() or .sample() "
                             f"(dense covariances are formed up to COV_MAX_N = {COV_MAX_N})")
        if "cov" not in c:
            ne, g = c["ne"], c["g"]
            s2, lam = self._scale()  # (G, b, 1)
            G, b = lam.shape[:2]
            eye = torch.eye(n, dtype=ne.dtype, device=ne.device).expand(G, n, n)
            P = ne.project(eye).to(_F64)  # (G, N, N): row i = U^T e_i
            out = []
            for j in range(b):
                if c["iid_B"] is not None:  # per-robot times: P^T B P in G's eigenbasis
                    Cj = ne.unproject((P @ c["iid_B"][:, j]).to(ne.dtype)).to(_F64)
                    out.append(Cj * s2[:, j, :][..., None])
                    continue
                Z = P / (g[:, None, :] + lam[:, j, :][:, None, :])
                Cj = ne.unproject(Z.to(ne.dtype)).to(_F64)
                if c["noise"] == "iid":
                    W = _solve_end_rows(ne, g, c["Ec"], lam[:, j:j + 1, 0])[:, 0]  # (G, 2k, N)
                    Cj = Cj - (c["h"] / 4) * (W.transpose(-1, -2) @ W)
                out.append(Cj * s2[:, j, :][..., None])
            C = torch.stack(out, 1)  # (G, b, N, N)
            C = 0.5 * (C + C.transpose(-1, -2))
            c["cov"] = C[:, 0] if c["shared"] else C
        C = c["cov"]
        if c["shared"]:
            return C if c["batched"] else C[0]
        return C.reshape(*c["lead"].shape, n, n)

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` independent draws from the posterior, (n, *batch, N), exactly:
        ``mean + (sigma^2 h)^(1/2) U diag((g + lam)^(-1/2)) z``, z standard normal
        (``noise="weighted"``).

        ``noise="iid"``: ``Cov = S^(1/2) (I - F F^T) S^(1/2)`` with ``S = Sigma`` and
        ``F = S^(-1/2) D``, ``D = (sigma h / 2) A^-1 E``; in G's eigenbasis
        ``F = (h^(1/2) / 2) diag((g + lam)^(-1/2)) U^T [Phi_0^T, Phi_M^T]`` (N, 2k) whatever
        sigma, and with its thin SVD ``F = Uf sf Vf^T`` (sf < 1, as Cov is positive definite)
        ``(I - F F^T)^(1/2) = I - Uf (1 - (1 - sf^2)^(1/2)) Uf^T``, so z is replaced by
        ``(I - F F^T)^(1/2) z``: exact draws at O(N k) per draw beyond the weighted ones."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n (the number of draws) must be an integer >= 1, got {n!r}")
        c = self._ctx
        ne, g, lead = c["ne"], c["g"], c["lead"]
        G, B = c["G"], c["B"]
        s2, lam = self._scale()
        nc = g.shape[-1]  # coordinates: N, or r + N on the low-rank route
        z = torch.randn((n, G, B, nc), generator=generator, dtype=_F64,
                        device=generator.device if generator is not None else ne.device)
        z = z.to(ne.device)
        if c["iid_B"] is not None:  # per-robot times: z -> B^(1/2) z in G's eigenbasis
            if "sqrt_B" not in c:
                c["sqrt_B"] = _psd_root(c["iid_B"])
            zt = z.permute(1, 2, 0, 3)  # (G, B, n, N)
            z = (zt @ c["sqrt_B"].transpose(-1, -2)).permute(2, 0, 1, 3) * s2.sqrt()
        elif c["noise"] == "iid":
            if "sqrt_downdate" not in c:
                F = (0.5 * c["h"] ** 0.5) * c["Ec"][:, None].transpose(-1, -2) / (
                    g[:, None, :, None] + lam[..., None]).sqrt()  # (G, b, N, 2k)
                Uf, sf, _ = torch.linalg.svd(F, full_matrices=False)
                shrink = 1.0 - (1.0 - (sf * sf).clamp_max(1.0)).sqrt()  # (G, b, r)
                c["sqrt_downdate"] = (Uf, shrink)
            Uf, shrink = c["sqrt_downdate"]
            zt = z.permute(1, 2, 0, 3)  # (G, B, n, N): one product per field, not per draw
            proj = (zt @ Uf) * shrink[:, :, None, :]  # (G, B, n, r)
            z = (zt - proj @ Uf.transpose(-1, -2)).permute(2, 0, 1, 3)
        if c["iid_B"] is None:
            z = z * (s2.sqrt() / (g[:, None, :] + lam).sqrt())  # (n, G, B, N)
        d = ne.unproject(z.transpose(0, 1).reshape(G, n * B, nc).to(ne.dtype))
        d = d.reshape(G, n, B, c["n"]).transpose(0, 1)
        m = c["mean3"][None]
        out = (m + d.to(m.dtype)).reshape(n, G, B, c["n"])
        return torch.stack([lead.out(out[i], tail=1) for i in range(n)])

    def interval(self, level: float = 0.95) -> tuple[torch.Tensor, torch.Tensor]:
        """The central credible interval of each robot's value: ``mean -+ z std`` with
        ``z = Phi^-1((1 + level) / 2)``; two (*batch, N) tensors."""
        level = check_number(level, "level (the credible level)")
        if not level < 1:
            raise ValueError(f"level (the credible level) must lie in (0, 1), got {level}")
        z = NormalDist().inv_cdf(0.5 + 0.5 * level)
        std = self.std
        if self.shared:
            c = self._ctx
            std = c["std3"].expand(c["G"], c["B"], c["n"])
            std = c["lead"].out(std, tail=1)
        return self.mean - z * std, self.mean + z * std

    def __repr__(self):
        return (f"Posterior(mean={tuple(self.mean.shape)}, std={tuple(self.std.shape)}, "
                f"lam in [{float(self.lam.min()):.3g}, {float(self.lam.max()):.3g}], "
                f"sigma in [{float(self.sigma.min()):.3g}, {float(self.sigma.max()):.3g}], "
                f"rule={self.rule}, noise={self.noise})")
