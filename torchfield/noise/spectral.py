"""The spectral quantities of SPEC §7 that every rule reads (:class:`_Spectral`): from G's
eigenvalues and the data's coordinates, the sums over the spectrum on a grid of lam or at one
lam per field, and from them the residual, GCV, evidence and L-curve curvature."""

from __future__ import annotations

import math

import torch

_F64 = torch.float64
#: Elements of the (fields x lam x N) temporaries formed at once.
_CHUNK = 1 << 22


class _Spectral:
    """``g`` (G, 1, N), ``beta^2`` (G, B, N), ``||y - C Phi p||_w^2`` (G, B): all a rule needs.

    ``data`` (a :class:`~torchfield.normal.band.BandSpectrum`, with ``beta2`` None): the data
    sums ``S_j`` come from its band solves instead of eigenpairs."""

    def __init__(self, g, beta2, r0sq, n_d, h, wsum, k, form, data=None):
        self.g, self.beta2, self.r0sq, self.data = g, beta2, r0sq, data
        self.n_d, self.h, self.wsum, self.k, self.form = n_d, h, wsum, k, form
        self.topologies, self.B = r0sq.shape
        self.N = g.shape[-1]

    # Sums sum_i beta_i^2 / (g_i + lam)^j (j = 1..4), t(lam) and sum_i log(1 + g_i / lam)
    # on a grid shared by every field (matrix products), or one lam per field and point.
    def grid_sums(self, lams: torch.Tensor, powers=(1, 2)) -> dict:
        """lams (n,) -> {j: (G, B, n)} and 't', 'logdet': (G, 1, n)."""
        g = self.g[:, 0, :, None]  # (G, N, 1)
        u = 1.0 / (g + lams)  # (G, N, n)
        if self.data is not None:
            out = self.data.grid_sums(lams, powers)
        else:
            out = {j: torch.matmul(self.beta2, u ** j) for j in powers}
        out["t"] = (g * u).sum(1)[:, None]
        out["logdet"] = torch.log1p(g / lams).sum(1)[:, None]
        return out

    def field_sums(self, lam: torch.Tensor, powers=(1, 2), extra=("t",)) -> dict:
        """lam (G, B, J) -> {j: (G, B, J)} (and 't', 'logdet' as asked), chunked over fields."""
        J = lam.shape[-1]
        step = max(1, _CHUNK // max(1, self.topologies * J * self.N))
        data = self.data is not None
        parts = {key: [] for key in ((*extra,) if data else (*powers, *extra))}
        g = self.g[:, :, None, :]  # (G, 1, 1, N)
        for lo in range(0, self.B, step):
            sl = slice(lo, lo + step)
            lm = lam[:, sl, :, None]
            u = 1.0 / (g + lm)  # (G, b, J, N)
            if not data:
                b2 = self.beta2[:, sl, None, :]
                uj = u
                for j in range(1, max(powers, default=0) + 1):
                    if j in powers:
                        parts[j].append((b2 * uj).sum(-1))
                    uj = uj * u
            if "t" in extra:
                parts["t"].append((g * u).sum(-1))
            if "logdet" in extra:
                parts["logdet"].append(torch.log1p(g / lm).sum(-1))
        out = {key: torch.cat(v, 1) for key, v in parts.items()}
        if data and powers:
            out.update(self.data.field_sums(lam, powers))
        return out

    # ---- the quantities of SPEC §7 from the sums
    def rho(self, lam, S):
        """Residual ``rho = ||r0||^2 - S1 - lam S2``, floored at its rounding error."""
        r0 = self.r0sq[..., None]
        rho = r0 - S[1] - lam * S[2]
        floor = 64 * torch.finfo(_F64).eps * r0
        return torch.maximum(rho, floor)

    def gcv(self, lam, S):
        return self.n_d * self.rho(lam, S) / (self.n_d - S["t"]) ** 2

    def misfit(self, lam, S):
        """``rho + lam eta^2 = ||r0||^2 - S1`` (twice the minimum of J), floored."""
        r0 = self.r0sq[..., None]
        return torch.maximum(r0 - S[1], 64 * torch.finfo(_F64).eps * r0)

    def evidence(self, lam, S, s2):
        """log p(y | lam); ``s2`` (G, B, 1) or None (profiled)."""
        q = self.misfit(lam, S)
        if s2 is None:
            s2 = q / self.n_d
        return -0.5 * (q / s2 + S["logdet"]) - 0.5 * self.n_d * torch.log(2 * math.pi * s2)

    def curvature(self, lam, S):
        """Signed curvature of ``(log rho^(1/2), log eta)`` in ``s = log lam`` (closed form)."""
        R = self.rho(lam, S)
        E = S[2]
        l2 = lam * lam
        R_s = 2 * l2 * S[3]
        R_ss = 4 * l2 * S[3] - 6 * l2 * lam * S[4]
        E_s = -2 * lam * S[3]
        E_ss = -2 * lam * S[3] + 6 * l2 * S[4]
        a_s, b_s = R_s / (2 * R), E_s / (2 * E)
        a_ss = (R_ss * R - R_s * R_s) / (2 * R * R)
        b_ss = (E_ss * E - E_s * E_s) / (2 * E * E)
        speed = (a_s * a_s + b_s * b_s)
        kappa = (a_s * b_ss - a_ss * b_s) / speed ** 1.5
        return torch.where(torch.isfinite(kappa), kappa, torch.full_like(kappa, -math.inf))


_POWERS = {"gcv": (1, 2), "discrepancy": (1, 2), "lcurve": (1, 2, 3, 4), "evidence": (1,)}
_EXTRA = {"gcv": ("t",), "discrepancy": (), "lcurve": (), "evidence": ("logdet",)}


def _score(sp: _Spectral, rule, lam, S, s2, target):
    """The quantity the rule *minimises* (discrepancy: rho - target, a root)."""
    if rule == "gcv":
        return sp.gcv(lam, S)
    if rule == "lcurve":
        return -sp.curvature(lam, S)
    if rule == "evidence":
        return -sp.evidence(lam, S, s2)
    return sp.rho(lam, S) - target
