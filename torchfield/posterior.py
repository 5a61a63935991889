"""The Gaussian posterior of the initial field (SPEC §7).

With ``h = 1/rate``, ``J / (sigma^2 h)`` is the negative log-posterior for sample-noise
variances ``sigma^2 h / w_m`` and the prior ``x0 ~ N(prior, (sigma^2 h / lam) I)``, so

    mean  = x* = prior + U diag(1 / (g + lam)) U^T (b0 - G prior)
    Sigma = sigma^2 h (G + lam I)^-1,       std_i = (sigma^2 h diag((G + lam I)^-1)_i)^(1/2)

(``noise="weighted"``, the default; ``sigma`` given, or chosen by the evidence rule, which
profiles ``s^2 = sigma^2 h = 2 J(x*) / n_d``, SPEC §7). With per-robot sample times (SPEC §13)
``w_m`` is each sample's own weight ``w_(a,i)`` and ``h`` the mean interval between a robot's
consecutive samples. :func:`posterior` computes both exactly from the
eigendecomposition ``G = U diag(g) U^T`` of the sampled Gramian that
:func:`torchfield.noise.choose_lam` uses (cached on the observer).

The measurements of SPEC §2 have the *same* variance ``sigma^2`` on every sample, not
``2 sigma^2`` at the two end samples (trapezoid weights ``w_0 = w_M = h/2``), so ``Sigma``
over-states the spread of the error ``x* - x0``: conservative, by O(1/M) for most robots but
by more for the accessible ones (the first sample reads them directly) once lam is small.
``noise="iid"`` keeps the mean ``x*`` and reports the exact covariance of that error for
``x0`` drawn from the prior and i.i.d. noise ``sigma^2`` on all M + 1 samples (A = G + lam I,
``Phi_m = C exp(-L t_m)``, k x N)::

    Cov = sigma^2 A^-1 [sum_m w_m^2 Phi_m^T Phi_m + lam h I] A^-1
        = Sigma - (sigma^2 h^2 / 4) A^-1 E E^T A^-1,        E = [Phi_0^T, Phi_M^T]  (N, 2k)

since ``w_m^2 = h w_m`` inside and ``h w_m - h^2/4`` at the ends. ``Phi_0^T = C^T``, and
``Phi_M^T = exp(-L T) C^T`` is k states of the forward sweep, so the downdate costs one
projection of 2k vectors onto G's eigenbasis: its credible intervals are calibrated (95 % of
95 % intervals contain x0 on average over the prior and the noise) where ``Sigma``'s
over-cover.

With per-robot sample times (SPEC §13) ``w_m^2 = h w_m`` no longer holds: ``noise="iid"``
forms ``G2 = sum_s w_s^2 r_s r_s^T`` by G's own route (the samples' modal rows, the union grid's
modal sums, or the reads of the unit fields) and reports ``Cov = sigma^2 A^-1 [G2 + lam h I]
A^-1`` from G's eigenbasis (the exact route, G held as a matrix).

With a Gaussian prior covariance ``x0 ~ N(prior, C)`` (``prior_cov=C``, SPEC §8 "Smooth priors")
``lam I`` is replaced by ``Lam = sigma^2 h C^-1`` throughout: ``mean = (G + Lam)^-1 (b0 + Lam
prior)``, ``Sigma = sigma^2 h (G + Lam)^-1`` (``= (G / (sigma^2 h) + C^-1)^-1``), from the
eigendecomposition of ``G + Lam`` held as a matrix (dense or modal form); the iid downdate is the
same with ``A = G + Lam``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from statistics import NormalDist

import torch

from .errors import AccuracyWarning
from .layout import received
from .memory import check_memory, estimate_bytes
from .noise import (
    LOWRANK_TOL,
    RULES,
    LamChoice,
    _check_sigma,
    _check_unmet,
    _data,
    _gram,
    _project,
    _route,
    choose_lam,
    spectral_data,
)
from .normal import MATRIX_MAX_N, normal_equations
from .normal.lowrank import LowRankBasis, std_factor
from .observer import Observer, check_choice, check_number
from .solvers import _pcg_certified
from .solvers import _prior_precision as solvers_prior_precision

__all__ = ["COV_MAX_N", "NOISE", "Posterior", "posterior"]

#: The noise models :func:`posterior` can describe (SPEC §7; see the module docstring).
NOISE = ("weighted", "iid")

#: :meth:`Posterior.covariance` forms dense (N, N) matrices up to this many robots.
COV_MAX_N = 4096
#: Above this many distinct (lam, sigma) pairs, variances come from the squared eigenvectors
#: (one O(N^3) product) instead of one ``inverse_diagonal`` per pair.
_FEW = 4

_F64 = torch.float64
#: Elements of the (G, fields, 2k, N) temporaries of the iid downdate formed at once.
_CHUNK = 1 << 24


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
        covariance of ``x* - x0`` under the same noise on every sample; module docstring).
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
        ``(sigma^2 h^2 / 4) A^-1 E E^T A^-1`` (module docstring). Refused (ValueError) above
        :data:`COV_MAX_N` robots: use :attr:`std`, :meth:`sample`."""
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


def _check_lam_arg(lam, lead_shape, G, B):
    """A number > 0 or a per-field tensor > 0 -> (G, B) float64."""
    if isinstance(lam, (bool, bytes, complex)):
        raise TypeError(f"lam must be a number > 0, a per-field tensor or a rule name {list(RULES)}, "
                        f"got {lam!r}")
    if isinstance(lam, torch.Tensor) and lam.numel() != 1:
        t = lam.detach().to(_F64).cpu()
        if not (torch.isfinite(t).all() and (t > 0).all()):
            raise ValueError("lam must be finite and > 0 for every field (the prior variance "
                             "sigma^2 h / lam must be finite)")
        try:
            return t.expand(lead_shape).reshape(G, B).clone()
        except RuntimeError:
            raise ValueError(f"lam of shape {tuple(t.shape)} does not match the fields' batch shape "
                             f"{tuple(lead_shape)}") from None
    v = check_number(lam, "lam (the Tikhonov weight; the prior variance is sigma^2 h / lam)")
    return torch.full((G, B), v, dtype=_F64)


def _variances(ne, g, lam_u, G):
    """diag((G + lam I)^-1) for lam_u (G, U) distinct values: (G, U, N)."""
    U = lam_u.shape[1]
    if U <= _FEW or ne.form in ("rows", "lowrank"):
        out = torch.empty(G, U, ne.n, dtype=_F64, device=ne.device)
        for j in range(U):
            col = lam_u[:, j]
            for lv in col.unique():
                sel = col == lv
                out[sel, j] = ne.shift(float(lv)).inverse_diagonal().to(_F64)[sel]
        return out
    # Squared eigenvectors in physical coordinates, once: Q[g, j, i] = E_ij^2.
    n = ne.n
    eye = torch.eye(n, dtype=ne.dtype, device=ne.device).expand(G, n, n)
    E = ne.unproject(eye).to(_F64)  # row j: eigenvector j (in the form's order) at the robots
    Q = E * E
    return torch.matmul(1.0 / (g[:, None, :] + lam_u[..., None]), Q)


def _check_noise(noise) -> str:
    return check_choice(noise, NOISE, "noise model (of the posterior)",
                        " ('weighted': variances sigma^2 h / w_m, SPEC §7; 'iid': the same "
                        "sigma^2 on every sample)")


def _end_sample_rows(obs: Observer) -> torch.Tensor:
    """``E^T = [Phi_0; Phi_M]`` (G, 2k, N) at the robots: rows ``C^T e_j`` and ``exp(-L T) C^T e_j``.

    ``exp(-L T) C^T`` is the state of ``C^T`` after M steps of the forward sweep (L symmetric),
    advanced a block at a time by the propagator: k states, no reads kept."""
    P = obs.propagator
    if obs.sampling.irregular:
        raise ValueError("the end-sample rows belong to the grid t_m = m / rate (its trapezoid "
                         "weights h/2 at t_0 and t_M); per-robot sample times have weights of "
                         "their own (SPEC §13)")
    if not obs.plan.closed_form_time:
        # Lost samples, switching networks: the rows of the received end samples only, as
        # adjoint sums of unit series (Phi(T)^T C^T e_a is the reversed product for a schedule).
        k, M = obs.k, obs.M
        R = torch.zeros(obs.topologies, 2 * k, M + 1, k, dtype=obs.dtype, device=obs.device)
        j = torch.arange(k)
        R[:, j, 0, j] = 1.0
        R[:, k + j, M, j] = 1.0
        if obs.mask is not None:
            got = obs.mask[:, 0].to(obs.dtype)  # (Gm, M+1, k)
            R = R * torch.cat([got[:, 0], got[:, M]], -1)[:, :, None, None]
        return obs.adjoint(R).to(_F64)
    eye = torch.eye(obs.k, dtype=obs.dtype, device=obs.device).expand(obs.topologies, -1, -1).clone()
    s0 = s = P.scatter(eye)  # (G, k, N) in the propagator's state coordinates
    if P.exact:  # exp(-L T) in one step (modal: elementwise), not M steps of k states
        s = P.step_by(s0, float(obs.times[-1]))
    c, m = P.block_size(obs.k), 0
    while m < obs.M and not P.exact:
        step = min(c, obs.M - m)
        _, s = P.forward_block(s, step)
        m += step
    return torch.cat([P.decode(s0), P.decode(s)], 1).to(_F64)


def _solve_end_rows(ne, g, Ec, lam_s) -> torch.Tensor:
    """Rows of ``A^-1 E`` at the robots, (G, b, 2k, N), for lam_s (G, b); Ec = (U^T E)^T, the end
    samples' rows in G's eigenbasis (G, 2k, N)."""
    Z = Ec[:, None] / (g[:, None, None, :] + lam_s[..., None, None])  # (G, b, 2k, N)
    G, b, r, n = Z.shape
    return ne.unproject(Z.reshape(G, b * r, n).to(ne.dtype)).to(_F64).reshape(G, b, r, -1)


def _downdate_diagonal(ne, g, Ec, lam_s) -> torch.Tensor:
    """``diag(A^-1 E E^T A^-1)`` (G, b, N) for lam_s (G, b), a chunk of fields at a time."""
    G, b = lam_s.shape
    r, n = Ec.shape[1:]
    step = max(1, _CHUNK // max(1, G * r * n))
    parts = [(_solve_end_rows(ne, g, Ec, lam_s[:, lo:lo + step]) ** 2).sum(-2)
             for lo in range(0, b, step)]
    return torch.cat(parts, 1)


def posterior(obs: Observer, y, lam=None, sigma=None, prior=None, lams=None, noise: str = "weighted",
              unmet: str = "gcv", route: str = "auto", lowrank_tol: float = LOWRANK_TOL,
              prior_cov=None) -> Posterior:
    """The posterior of the initial field given the series ``y`` (SPEC §7).

    Parameters
    ----------
    obs : Observer (any N: the exact route where G fits as a matrix, kernel-SVD or low rank beyond).
    y : (..., M+1, k) measured series (field units).
    lam : the Tikhonov weight (> 0, a number or one per field, units of G: s), or a rule of
        :func:`torchfield.noise.choose_lam` (``"gcv"``, ``"discrepancy"``, ``"lcurve"``,
        ``"evidence"``), or a :class:`~torchfield.noise.LamChoice` already made for ``y``.
        The prior standard deviation is ``(sigma^2 h / lam)^(1/2)``. Not with ``prior_cov``.
    sigma : the noise standard deviation per sample (> 0, field units): a number or one per field
        (one number with ``prior_cov``); or None / ``"evidence"``: chosen per field by the
        evidence rule (SPEC §7, type-II maximum likelihood), which profiles ``s^2 = sigma^2 h``
        at the lam used: ``s^2 = (rho(lam) + lam eta(lam)^2) / n_d`` (= ``2 J(x*) / n_d``,
        ``n_d`` the samples received), so ``sigma = (s^2 / h)^(1/2)``; with ``lam="evidence"``
        this is :class:`~torchfield.noise.LamChoice`'s profiled sigma. ``info["sigma_rule"]``
        says which (``"given"`` or ``"evidence"``). Not with ``prior_cov`` (whose weight
        ``Lam = sigma^2 h C^-1`` needs sigma) or the discrepancy rule (which needs it too).
    prior : None/"zero", "consensus" or a field, as in :func:`torchfield.reconstruct` (the prior
        mean).
    lams : candidate grid passed to :func:`~torchfield.noise.choose_lam` when ``lam`` is a rule.
    noise : the noise model the covariance describes (the mean is ``x*`` either way):
        ``"weighted"`` (default): ``Sigma = sigma^2 h (G + lam I)^-1``, the exact posterior for
        sample variances ``sigma^2 h / w_m`` (``2 sigma^2`` at the two end samples, SPEC §7),
        conservative against the same noise on every sample;
        ``"iid"``: the exact covariance of ``x* - x0`` for ``x0`` from the prior and
        ``e_m ~ N(0, sigma^2 I)`` on every sample, ``Sigma`` minus a rank-2k downdate (module
        docstring); its intervals are calibrated for the noise of SPEC §2.
    unmet : passed to :func:`~torchfield.noise.choose_lam` when ``lam`` is a rule (what the
        discrepancy principle does where no lam meets its bound; default ``"gcv"``).
    route : ``"auto"`` (default: exact where G fits as a matrix; beyond, kernel-SVD where it
        applies and ``r k < N``, low rank otherwise), ``"exact"``, ``"kernel-svd"`` (alias
        ``"svd"``) or ``"lowrank"`` (:func:`torchfield.noise.resolve_route`). The kernel-SVD
        and low-rank routes grow their Gramian ``G_r`` (time terms of ``B``, resp. Lanczos
        vectors) until ``||G - G_r||_2 <= lowrank_tol * lam``: variances, draws and the
        covariance are those of ``G_r`` (``std_error`` bounds the relative error of ``std``:
        about ``lowrank_tol / 2`` for ``noise="weighted"``, looser for ``"iid"``), the mean is
        CG on G itself, certified (``info["mean_error_bound"]``).
    lowrank_tol : the tolerance of the kernel-SVD and low-rank routes (> 0).
    prior_cov : the prior covariance ``C`` of x0, (N, N) symmetric positive definite in field
        units^2 (e.g. :func:`torchfield.placement.prior_covariance`; SPEC §8, "Smooth priors"), in
        place of ``lam``: ``lam I`` becomes ``Lam = sigma^2 h C^-1``, so ``mean = (G + Lam)^-1
        (b0 + Lam prior)`` and ``std_i = (sigma^2 h diag((G + Lam)^-1)_i)^(1/2)``. Route
        ``exact`` only (G + Lam as a dense or modal matrix; not ``rows``, kernel-SVD or low rank).

    Returns
    -------
    Posterior: exact mean, per-robot std, covariance (small N), draws and credible intervals.

    Cost: that of :func:`~torchfield.noise.choose_lam` (one eigendecomposition, one data sweep);
    ``"iid"`` adds k states swept over [0, T], their projection onto G's eigenbasis, and one
    unprojection of 2k vectors per network (one lam and sigma for every field) or per field
    (O(k N^2) each in the dense forms).

    Raises
    ------
    TypeError
        If an argument has the wrong type (e.g. ``obs`` not an :class:`~torchfield.Observer`).
    ValueError
        On bad input (a non-positive ``lam`` or ``sigma``, an unknown rule, noise model or
        route), and as :func:`~torchfield.noise.choose_lam` when ``lam`` is a rule.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> net, g = tf.grid(4), torch.Generator().manual_seed(0)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> y = obs.observe(tf.gaussian_field(net.positions), noise=0.01, generator=g)
    >>> post = tf.posterior(obs, y, lam=1e-2, sigma=0.01)
    >>> post.mean.shape, post.cov.shape, bool((post.std > 0).all())
    (torch.Size([16]), torch.Size([16, 16]), True)

    With the smooth prior that placement uses (SPEC §8): every std is below the prior's 0.3.

    >>> C = tf.placement.prior_covariance(net, length=0.2, std=0.3)
    >>> post = tf.posterior(obs, y, sigma=0.01, prior_cov=C)
    >>> bool((post.std < 0.3).all()), post.lam.isnan().item()
    (True, True)
    """
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    by_evidence = sigma is None or (isinstance(sigma, str) and sigma == "evidence")
    if isinstance(sigma, str) and not by_evidence:
        raise ValueError(f"sigma={sigma!r}: give the noise standard deviation (a number > 0, or one "
                         "per field), or None / 'evidence' to choose it by the evidence rule")
    if by_evidence:
        if prior_cov is not None:
            raise ValueError("prior_cov needs the noise level sigma (its weight is Lam = sigma^2 h "
                             "C^-1): give sigma, or lam instead of prior_cov to choose sigma by the "
                             "evidence rule")
        if isinstance(lam, str) and lam == "discrepancy" or isinstance(lam, LamChoice) and \
                lam.rule == "discrepancy" and lam.sigma is None:
            raise ValueError("the discrepancy rule needs the noise level sigma: give sigma, or "
                             "choose lam by 'gcv', 'lcurve' or 'evidence' to have sigma from the "
                             "evidence rule")
        sigma = None
    noise = _check_noise(noise)
    _check_unmet(unmet)
    obs, y = received(obs, y)  # NaN samples: lost (SPEC §9)
    if noise == "iid" and obs.sampling.irregular and prior_cov is not None:
        raise ValueError("noise='iid' with per-robot sample times takes lam (the prior "
                         "sigma^2 h / lam I), not prior_cov: use noise='weighted' with prior_cov")
    if obs.sampling.per_field:
        raise ValueError("the posterior needs one mask shared by the fields (each per-field mask "
                         "has its own Gramian): call it per field, with obs.masked(mask[b])")
    # The spectrum and the variances in float64 whatever the observer's dtype: in float32,
    # G's small eigenvalues are rounding noise next to lam.
    out_dtype, obs = obs.dtype, obs.astype(torch.float64)
    tol = check_number(lowrank_tol, "lowrank_tol (the low-rank route's tolerance)")
    asked = route
    reg = _prior_precision(obs, lam, sigma, prior_cov, lams, route) if prior_cov is not None else None
    if reg is not None:
        route, why = "exact", "a prior covariance: G + Lam held as a matrix (dense or modal form)"
    elif lam is None:
        raise ValueError("the posterior needs lam (a number > 0, one per field, or a rule), or "
                         "prior_cov (a prior covariance, with sigma)")
    else:
        route, why = _route(obs, route)
    if reg is not None:  # the eigendecomposition of G + Lam, as a form of its own (lam = 0)
        ne_g = normal_equations(obs, 0.0, "matrix", reg)
        ne = ne_g.regularised()
        b, _, p3, lead = _data(obs, y, prior, ne_g)  # b0 - G p
        g, beta = _project(ne, b)
        b = None
    elif route == "exact":
        ne, g, beta, r0sq, p3, lead = spectral_data(obs, y, prior, "exact")
        b = None
    else:  # lam first (it sets the rank the variances need), then the spectral data
        lr = _gram(obs, route, factor=False, tol=tol)
        ne = LowRankBasis(lr)
        b, r0sq, p3, lead = _data(obs, y, prior, ne)
    G, B = p3.shape[:2]
    N = obs.n
    sig = None if sigma is None else _check_sigma(sigma, lead.shape, G, B)
    choice, rule = None, None
    if isinstance(lam, str):
        if lam not in RULES:
            raise ValueError(f"unknown rule {lam!r} for choosing lam; choose from {list(RULES)} "
                             "or give a number > 0")
        choice = choose_lam(obs, y, rule=lam, sigma=sigma, lams=lams, prior=prior, unmet=unmet,
                            route=asked, lowrank_tol=tol)
    elif isinstance(lam, LamChoice):
        choice = lam
        if choice.lam.numel() != G * B:
            raise ValueError(f"the LamChoice holds {choice.lam.numel()} fields, y has {G * B}")
    if choice is not None:
        rule = choice.rule
        lam_f = choice.lam.to(_F64).reshape(G, B).cpu()
    elif reg is not None:  # the weight is Lam, held by ne
        lam_f = torch.zeros(G, B, dtype=_F64)
    else:
        lam_f = _check_lam_arg(lam, lead.shape, G, B)
    h = 1.0 / obs.rate
    dev = p3.device
    lam_f = lam_f.to(dev)
    info = {"route": route, "route_reason": why, "form": ne.form, "prior_cov": reg is not None,
            "sigma_rule": "evidence" if sigma is None else "given"}
    if route != "exact":
        lr.grow(target_gap=tol * lam_f.amin(-1))
        g, beta = _project(ne, b)
        info.update(rank=lr.rank, gap=lr.gap.clone(), lowrank_tol=tol)
        if route == "kernel-svd":
            info.update(time_terms=lr.J, time_terms_max=lr.r, product_error=lr.product_error)
        if lr.maxed and bool((lr.gap > tol * lam_f.amin(-1)).any()):
            warnings.warn(f"posterior: the {lr.name} ({lr.limit}) is within "
                          f"{float(lr.gap.max()):.3g} of G, more than lowrank_tol = {tol:g} times "
                          f"the smallest lam ({float(lam_f.min()):.3g}): std_error says how far "
                          "the std can be trusted", AccuracyWarning, stacklevel=2)
    if sigma is None and choice is not None and choice.sigma is not None and choice.rule != "evidence":
        sig = choice.sigma.to(_F64).reshape(G, B).cpu()  # the sigma that choice was made with
        info["sigma_rule"] = "given"
    elif sigma is None:
        sig = _evidence_sigma(g, beta, r0sq, lam_f, obs.sampling.received(), h)
    sig = sig.to(dev)
    with torch.no_grad():
        mean3 = p3.to(_F64) + ne.unproject((beta / (g[:, None, :] + lam_f[..., None])).to(ne.dtype)).to(_F64)
        if route != "exact":
            mean3 = _refine_mean(obs, lr, y, prior, lam_f, p3, mean3, info, lead)
            bound = info["mean_error_bound"]
            if out_dtype != _F64:  # the float64 mean rounded to the observer's dtype
                r = (mean3.to(out_dtype).to(_F64) - mean3).norm(dim=-1) / mean3.norm(dim=-1).clamp_min(1e-300)
                bound = info["mean_error_bound"] = bound + lead.out(r, tail=0)
            if bool((bound > 1e-3).any()):
                warnings.warn(f"posterior: the mean of {int((bound > 1e-3).sum())} field(s) is not "
                              f"certified (error bound up to {float(bound.max()):.2g}); raise lam",
                              AccuracyWarning, stacklevel=2)
        # One std per network when every field of it has the same lam and sigma.
        shared = bool((lam_f == lam_f[:, :1]).all() and (sig == sig[:, :1]).all())
        lam_s, s2 = (lam_f[:, :1], sig[:, :1] ** 2 * h) if shared else (lam_f, sig ** 2 * h)
        var = _variances(ne, g, lam_s, G)  # (G, 1 or B, N)
        Ec = iid_B = None
        if noise == "iid" and obs.sampling.irregular:  # no end-sample downdate: the full sum
            if route != "exact":
                raise ValueError("noise='iid' with per-robot sample times needs G as a matrix "
                                 f"(the exact route, N <= {MATRIX_MAX_N}); this posterior takes "
                                 f"the {route!r} route: use noise='weighted'")
            var, iid_B = _iid_variances(obs, ne, g, lam_s, h)
        elif noise == "iid":
            Ec = ne.project(_end_sample_rows(obs).to(ne.dtype)).to(_F64)  # (G, 2k, r)
            down = _downdate_diagonal(ne, g, Ec, lam_s)
            if route != "exact":
                err = _iid_std_error(lr, var, down, lam_s, h)
            var = var - (h / 4) * down
        elif route != "exact":
            err = std_factor(lr.gap[:, None], lam_s) - 1.0  # (G, b)
        std3 = (s2[..., None] * var.clamp_min(0.0)).sqrt()  # (G, b, N)
        if route == "exact":  # exact to rounding for G of the propagator's own products
            P = obs.propagator
            eps_P = P.product_error(obs.T)
            lam_lo = lam_s if reg is None else torch.full_like(lam_s, reg.min)  # <= lambda_min(Lam)
            # ||G_P - G|| <= 2 eps_P sum_m max_a W_ma: T on a grid (SPEC §3, §13)
            Tw = float(obs.weights.double().sum()) if obs.sampling.irregular else obs.T
            err = torch.zeros_like(lam_s) if not eps_P else std_factor(
                torch.full_like(lam_s, 2 * eps_P * Tw), lam_lo) - 1.0
    ctx = {"ne": ne, "g": g, "lead": lead, "G": G, "B": B, "n": N, "shared": shared,
           "batched": obs.batched, "s2": s2[..., None], "lam": lam_s[..., None],
           "mean3": mean3, "std3": std3, "noise": noise, "Ec": Ec, "h": h, "iid_B": iid_B}
    if shared:
        std = std3[:, 0] if obs.batched else std3[0, 0]
    else:
        std = lead.out(std3, tail=1)
    std_error = lead.out(err.expand(G, B).contiguous(), tail=0)
    return Posterior(mean=lead.out(mean3.to(out_dtype), tail=1), std=std.to(out_dtype),
                     lam=lead.out(lam_f if reg is None else torch.full_like(lam_f, torch.nan), tail=0),
                     sigma=lead.out(sig, tail=0), rule=rule,
                     choice=choice, noise=noise, std_error=std_error, info=info, _ctx=ctx)


def _squared_weight_gramian(obs: Observer, ne) -> torch.Tensor:
    """``sum_s w_s^2 r_s r_s^T`` (G, n, n) float64 in ``ne``'s coordinates: the sampled Gramian
    with each sample's weight squared (per-robot sample times, SPEC §13), by the same route as G."""
    rows = obs._sample_rows()
    if rows is not None:  # the samples' modal rows (distinct pair sums where cheaper)
        R, _, _, w = rows
        return R.gram(w * w).to(_F64)
    W = obs.sampling.sample_weights()
    if ne.form == "modal":
        return obs.propagator.masked_modal_gramian(obs.M, obs.sampling.mask, W * W,
                                                    obs.times).to(_F64)
    n, G = obs.n, obs.topologies  # robot coordinates: the reads of the unit fields
    check_memory(estimate_bytes(G, n, obs.M + 1, obs.k, copies=2),
                 f"the reads of the {n} unit fields for noise='iid'", hint="noise='weighted'")
    eye = torch.eye(n, dtype=obs.dtype, device=obs.device).expand(G, n, n)
    Z = (obs.forward(eye) * W).reshape(G, n, -1).to(_F64)  # 0 where a robot has no sample
    return Z @ Z.transpose(-1, -2)


def _iid_variances(obs: Observer, ne, g, lam_s, h: float):
    """``(var (G, b, N), B (G, b, n, n))`` of the i.i.d. noise model with per-robot times:
    ``Cov = sigma^2 h U B U^T``, ``B = D (U^T G2 U / h + lam I) D``, ``D = (g + lam)^-1``,
    ``G2 = sum_s w_s^2 r_s r_s^T`` (SPEC §7: ``Cov = sigma^2 A^-1 [G2 + lam h I] A^-1``; on a
    grid ``G2 = h G - (h^2 / 4) E E^T``, the end-sample downdate)."""
    _, U = ne.eigh()
    U0 = U[:, 0].to(_F64)  # (G, n, n): eigenvectors in the form's coordinates, as columns
    G2 = U0.transpose(-1, -2) @ _squared_weight_gramian(obs, ne) @ U0
    d = 1.0 / (g[:, None, :] + lam_s[..., None])  # (G, b, n)
    eye = torch.eye(g.shape[-1], dtype=_F64, device=g.device)
    B = d[..., :, None] * (G2[:, None] / h + lam_s[..., None, None] * eye) * d[..., None, :]
    B = 0.5 * (B + B.transpose(-1, -2))
    E = ne.decode(U0.transpose(-1, -2).to(ne.dtype)).to(_F64)  # (G, n, N): eigenvector j at the robots
    var = ((B @ E[:, None]) * E[:, None]).sum(-2)
    return var, B


def _psd_root(B: torch.Tensor) -> torch.Tensor:
    """``B^(1/2)`` of symmetric positive semidefinite matrices (..., n, n), by eigh."""
    w, V = torch.linalg.eigh(B)
    return (V * w.clamp_min(0.0).sqrt()[..., None, :]) @ V.transpose(-1, -2)


def _evidence_sigma(g, beta, r0sq, lam_f, n_d: int, h: float) -> torch.Tensor:
    """sigma (G, B) by the evidence rule at lam (SPEC §7): the profiled ``s^2 = (rho + lam eta^2) /
    n_d`` with ``rho + lam eta^2 = ||r0||_w^2 - S_1``, ``S_1 = sum_i beta_i^2 / (g_i + lam)``, and
    ``sigma = (s^2 / h)^(1/2)``."""
    lam = lam_f.to(beta.device, _F64)[..., None]
    S1 = (beta * beta / (g[:, None, :] + lam)).sum(-1)
    q = (r0sq.to(_F64) - S1).clamp_min(0.0)
    if bool((q <= 0).any()):
        raise ValueError("sigma by the evidence rule needs data that the estimate does not fit "
                         f"exactly: {int((q <= 0).sum())} field(s) have no residual at this lam; "
                         "give sigma")
    return (q / (n_d * h)).sqrt()


def _prior_precision(obs, lam, sigma, prior_cov, lams, route):
    """``Lam = sigma^2 h C^-1`` for ``prior_cov=C`` (as :func:`torchfield.reconstruct`), refusing
    what the posterior cannot serve with it."""
    if lams is not None:
        raise ValueError("lams (a lam grid for a rule) does not apply with prior_cov, whose weight "
                         "is Lam = sigma^2 h C^-1")
    if route not in ("auto", "exact"):
        raise ValueError(f"route={route!r} does not support prior_cov: the posterior with a prior "
                         "covariance holds G + Lam as a matrix (route 'auto' or 'exact')")
    return solvers_prior_precision(obs, lam, sigma, prior_cov)


def _refine_mean(obs, lr, y, prior, lam_f, p3, x3, info, lead):
    """The low-rank route's mean: CG on ``(G + lam I) x = b`` itself (per-field lam), started at
    the rank-r solution and preconditioned by ``(G_r + lam I)^-1`` (eigenvalues of the
    preconditioned matrix within ``1 -+ gap / lam``: a few iterations), then certified."""

    _, y3, _, _, _ = obs._pair(torch.zeros(obs.n, dtype=obs.dtype), y, 0.0, prior)
    x, iters, _, bound = _pcg_certified(obs, lr.ne, y3, lam_f, p3, x3,
                                        lambda r: lr.apply_inverse(r, lam_f))
    info.update(mean_error_bound=lead.out(bound, tail=0), mean_iterations=lead.out(iters, tail=0))
    return x


def downdate_slack(gap, lam, var_r, h):
    """How far the iid downdate's root ``||E^T A^-1 e_i||`` may lie from G_r's
    ``||E^T A_r^-1 e_i||`` (broadcasting tensors): ``(2 / h^(1/2)) (gap / lam) d_r^(1/2)``.

    ``||E^T (A^-1 - A_r^-1) e_i|| <= ||E^T A^-1/2|| ||A^-1/2|| gap ||A_r^-1 e_i||`` with
    ``E E^T <= (4/h) A`` (the iid covariance is positive semidefinite), ``||A^-1/2|| <=
    lam^-1/2`` and ``||A_r^-1 e_i||^2 <= d_r / lam``; tight for one robot read at both ends
    with ``gap << lam`` (tests/test_posterior.py)."""
    return (2.0 / h ** 0.5) * (gap / lam) * var_r.sqrt()


def _iid_std_error(lr, var_r, down_r, lam_s, h):
    """A rigorous relative bound on the iid std from G_r (G, b): ``d_i = diag(A^-1)`` within a
    factor s^2 of ``d_r`` (:func:`~torchfield.normal.lowrank.std_factor`), and the downdate's
    root within ``(2 / h^(1/2)) (gap / lam) d_r^(1/2)`` of G_r's."""
    s = std_factor(lr.gap[:, None], lam_s)[..., None]  # (G, b, 1)
    root = down_r.clamp_min(0.0).sqrt()
    slack = downdate_slack(lr.gap[:, None, None], lam_s[..., None], var_r, h)
    cov = h * var_r - (h * h / 4) * down_r
    hi = h * var_r * s * s - (h * h / 4) * (root - slack).clamp_min(0.0) ** 2
    lo = h * var_r / (s * s) - (h * h / 4) * (root + slack) ** 2
    cov = cov.clamp_min(torch.finfo(_F64).tiny)
    up = (hi.clamp_min(0.0) / cov).sqrt() - 1.0
    dn = 1.0 - (lo.clamp_min(0.0) / cov).sqrt()
    return torch.maximum(up, dn).amax(-1)
