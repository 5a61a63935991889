"""The Gaussian posterior of the initial field (SPEC §7).

With ``h = 1/rate``, ``J / (sigma^2 h)`` is the negative log-posterior for sample-noise
variances ``sigma^2 h / w_m`` and the prior ``x0 ~ N(prior, (sigma^2 h / lam) I)``, so

    mean  = x* = prior + U diag(1 / (g + lam)) U^T (b0 - G prior)
    Sigma = sigma^2 h (G + lam I)^-1,       std_i = (sigma^2 h diag((G + lam I)^-1)_i)^(1/2)

:func:`posterior` computes both exactly from the eigendecomposition of the sampled Gramian
that :func:`torchfield.noise.choose_lam` uses (cached on the observer). Against noise of the
same variance on every sample (rather than ``2 sigma^2`` at the two end samples), ``Sigma`` is
conservative by O(1/M).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from statistics import NormalDist

import torch

from .noise import RULES, LamChoice, _check_sigma, choose_lam, spectral_data
from .observer import Observer, check_number

__all__ = ["COV_MAX_N", "Posterior", "posterior"]

#: :meth:`Posterior.covariance` forms dense (N, N) matrices up to this many robots.
COV_MAX_N = 4096
#: Above this many distinct (lam, sigma) pairs, variances come from the squared eigenvectors
#: (one O(N^3) product) instead of one ``inverse_diagonal`` per pair.
_FEW = 4

_F64 = torch.float64


@dataclass
class Posterior:
    """The Gaussian posterior of x0 given y (SPEC §7); ``*batch`` is the batch shape of ``y``.

    Attributes
    ----------
    mean : (*batch, N) the posterior mean ``x*`` (field units).
    std : posterior standard deviation per robot (field units): (N,) for one network, (G, N) for
        a topology batch, when one lam and one sigma serve every field; (*batch, N) otherwise.
    lam : (*batch,) float64, the Tikhonov weight per field (given, or chosen by ``rule``).
    sigma : (*batch,) float64, the noise standard deviation per field.
    rule : the rule that chose lam, or None.
    cov : the covariance (N, N) (or (G, N, N), or (*batch, N, N) as for ``std``) when
        N <= :data:`COV_MAX_N`, else None (see :meth:`covariance`).
    choice : the :class:`~torchfield.noise.LamChoice` when a rule chose lam.
    """

    mean: torch.Tensor
    std: torch.Tensor
    lam: torch.Tensor
    sigma: torch.Tensor
    rule: str | None = None
    choice: LamChoice | None = None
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
        """``sigma^2 h (G + lam I)^-1`` as a dense matrix: (N, N), (G, N, N) or (*batch, N, N).

        Refused (ValueError) above :data:`COV_MAX_N` robots: use :attr:`std`, :meth:`sample`."""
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
                Z = P / (g[:, None, :] + lam[:, j, :][:, None, :])
                out.append(ne.unproject(Z.to(ne.dtype)).to(_F64) * s2[:, j, :][..., None])
            C = torch.stack(out, 1)  # (G, b, N, N)
            C = 0.5 * (C + C.transpose(-1, -2))
            c["cov"] = C[:, 0] if c["shared"] else C
        C = c["cov"]
        if c["shared"]:
            return C if c["batched"] else C[0]
        return C.reshape(*c["lead"].shape, n, n)

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` independent draws from the posterior, (n, *batch, N), exactly:
        ``mean + (sigma^2 h)^(1/2) U diag((g + lam)^(-1/2)) z``, z standard normal."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n (the number of draws) must be an integer >= 1, got {n!r}")
        c = self._ctx
        ne, g, lead = c["ne"], c["g"], c["lead"]
        G, B = c["G"], c["B"]
        s2, lam = self._scale()
        z = torch.randn((n, G, B, c["n"]), generator=generator, dtype=_F64,
                        device=generator.device if generator is not None else ne.device)
        z = z.to(ne.device) * (s2.sqrt() / (g[:, None, :] + lam).sqrt())  # (n, G, B, N)
        d = ne.unproject(z.transpose(0, 1).reshape(G, n * B, c["n"]).to(ne.dtype))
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
                f"rule={self.rule})")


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
    if U <= _FEW or ne.form == "rows":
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


def posterior(obs: Observer, y, lam, sigma, prior=None, lams=None) -> Posterior:
    """The posterior of the initial field given the series ``y`` (SPEC §7).

    Parameters
    ----------
    obs : Observer whose sampled Gramian fits as a matrix (rows, modal or dense form).
    y : (..., M+1, k) measured series (field units).
    lam : the Tikhonov weight (> 0, a number or one per field, units of G: s), or a rule of
        :func:`torchfield.noise.choose_lam` (``"gcv"``, ``"discrepancy"``, ``"lcurve"``,
        ``"evidence"``), or a :class:`~torchfield.noise.LamChoice` already made for ``y``.
        The prior standard deviation is ``(sigma^2 h / lam)^(1/2)``.
    sigma : the noise standard deviation per sample (> 0, field units): a number or one per field.
    prior : None/"zero", "consensus" or a field, as in :func:`torchfield.reconstruct`.
    lams : candidate grid passed to :func:`~torchfield.noise.choose_lam` when ``lam`` is a rule.

    Returns
    -------
    Posterior: exact mean, per-robot std, covariance (small N), draws and credible intervals.
    """
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    if sigma is None:
        raise ValueError("the posterior needs the noise level sigma (the noise standard deviation "
                         "per sample, field units, > 0)")
    # The spectrum and the variances in float64 whatever the observer's dtype: in float32,
    # G's small eigenvalues are rounding noise next to lam.
    out_dtype, obs = obs.dtype, obs.astype(torch.float64)
    ne, g, beta, _, p3, lead = spectral_data(obs, y, prior)
    G, B, N = beta.shape
    sig = _check_sigma(sigma, lead.shape, G, B)
    choice, rule = None, None
    if isinstance(lam, str):
        if lam not in RULES:
            raise ValueError(f"unknown rule {lam!r} for choosing lam; choose from {list(RULES)} "
                             "or give a number > 0")
        choice = choose_lam(obs, y, rule=lam, sigma=sigma, lams=lams, prior=prior)
    elif isinstance(lam, LamChoice):
        choice = lam
        if choice.lam.numel() != G * B:
            raise ValueError(f"the LamChoice holds {choice.lam.numel()} fields, y has {G * B}")
    if choice is not None:
        rule = choice.rule
        lam_f = choice.lam.to(_F64).reshape(G, B).cpu()
    else:
        lam_f = _check_lam_arg(lam, lead.shape, G, B)
    h = 1.0 / obs.rate
    dev = beta.device
    lam_f, sig = lam_f.to(dev), sig.to(dev)
    with torch.no_grad():
        mean3 = p3.to(_F64) + ne.unproject((beta / (g[:, None, :] + lam_f[..., None])).to(ne.dtype)).to(_F64)
        # One std per network when every field of it has the same lam and sigma.
        shared = bool((lam_f == lam_f[:, :1]).all() and (sig == sig[:, :1]).all())
        lam_s, s2 = (lam_f[:, :1], sig[:, :1] ** 2 * h) if shared else (lam_f, sig ** 2 * h)
        var = _variances(ne, g, lam_s, G)  # (G, 1 or B, N)
        std3 = (s2[..., None] * var.clamp_min(0.0)).sqrt()  # (G, b, N)
    ctx = {"ne": ne, "g": g, "lead": lead, "G": G, "B": B, "n": N, "shared": shared,
           "batched": obs.batched, "s2": s2[..., None], "lam": lam_s[..., None],
           "mean3": mean3, "std3": std3}
    if shared:
        std = std3[:, 0] if obs.batched else std3[0, 0]
    else:
        std = lead.out(std3, tail=1)
    return Posterior(mean=lead.out(mean3.to(out_dtype), tail=1), std=std.to(out_dtype),
                     lam=lead.out(lam_f, tail=0), sigma=lead.out(sig, tail=0), rule=rule,
                     choice=choice, _ctx=ctx)
