"""Every result certifies itself: the residual of the normal equations recomputed, a bound on
the distance to the exact minimiser, and the warning (with the remedies that apply) for the
fields it does not certify."""

from __future__ import annotations

import math
import warnings

import torch

from ..errors import AccuracyWarning
from ..observer import Observer
from .result import Reconstruction

#: Where lam alone cannot certify a result, forms holding G compute its spectrum for a
#: sharper bound up to this N.
SPECTRUM_FOR_BOUND_MAX_N = 4096


def _certify(obs_c: Observer, ne_c, y3c, lam, p3c, x_c, extra_rel=None):
    """Residual and error bound of ``x_c`` for ``(G + lam I) x = b`` in ``obs_c``'s precision.

    ``lam`` is a float, or one per field (G, B) (lam chosen by a rule). ``||x - x*|| <=
    (||r|| + e) / mu`` with ``mu`` a rigorous lower bound on ``lambda_min(G + lam I)`` (lam,
    raised by the spectrum where known) and ``e`` a bound on the rounding of the computed
    residual and of G itself, ``(8 + sqrt N) eps (||A|| ||x|| + ||b||)``, plus
    ``2 e_P T ||x|| + e_P (T sum_m w_m ||y_m||^2)^(1/2)`` where the propagator is exact only to
    ``e_P = propagator.product_error(T)`` (a spectrum computed to ``eps ||L||``; rk4/chebyshev's
    ``tol``). Relative to ``||x*|| >= ||x|| - ||x - x*||``; zero data
    with a zero field is exact. With a prior precision on ``ne_c`` (``G + Lam``, lam = 0) the
    residual is that of ``(G + Lam) x = b0 + Lam prior``, ``||A|| <= ||G|| + ||Lam||`` and
    ``mu >= lambda_min(Lam)`` (Weyl) plus G's. Returns (residual, error_bound, floor, ||r||) per field.
    """
    lam_t = torch.as_tensor(lam, dtype=torch.float64, device=x_c.device)
    lam_t = lam_t.expand(x_c.shape[:2]) if lam_t.dim() == 0 else lam_t.reshape(x_c.shape[:2])
    lam_x = lam_t.to(x_c.dtype)[..., None]
    base = ne_c.shift(0.0)  # G (+ Lam): lam per field is added here
    b = base.rhs(y3c, p3c) + lam_x * p3c
    r = b - (base.matvec(x_c) + lam_x * x_c)
    eps = torch.finfo(obs_c.dtype).eps
    bn = b.norm(dim=-1).double()
    xn = x_c.norm(dim=-1).double()
    rn = r.norm(dim=-1).double()
    Anorm = base.norm_bound().double()[:, None] + lam_t + (0.0 if base.prior is None else base.prior.norm)
    slack = (8 + math.sqrt(obs_c.n)) * eps * (Anorm * xn + bn)
    if ne_c.product_error:  # the kernel form: products of a Gramian within this of G
        slack = slack + ne_c.product_error * xn
    # Propagators exact only to an absolute error eps_P over [0, T] (a computed spectrum,
    # rk4/chebyshev's tol): G is then off by 2 eps_P T and b by eps_P (T sum_m w_m ||y_m||^2)^(1/2).
    eps_P = obs_c.propagator.product_error(obs_c.T)
    if eps_P:
        yw = (obs_c.weighted(y3c) * y3c).sum((-2, -1)).double().sqrt()
        # per-robot times (SPEC §13): T becomes sum_m max_a W_ma, the bound on ||G|| it stands for
        Tw = float(obs_c.weights.double().sum()) if obs_c.sampling.irregular else obs_c.T
        slack = slack + eps_P * (2 * Tw * xn + math.sqrt(Tw) * yw)
    mu = base.lower_bound()[:, None] + lam_t
    tiny = torch.finfo(torch.float64).tiny
    inf = torch.full_like(rn, math.inf)
    dist = torch.where(mu > 0, (rn + slack) / mu.clamp_min(tiny), inf)
    denom = xn - dist
    bound = torch.where(denom > 0, dist / denom.clamp_min(tiny), inf)
    bound = torch.where((bn == 0) & (xn == 0), torch.zeros_like(bound), bound)  # x* = 0 exactly
    if extra_rel is not None:
        bound = bound + extra_rel * (1 + bound)
    return rn / bn.clamp_min(tiny), bound, slack / bn.clamp_min(tiny), rn


def _certified(obs_c: Observer, ne_c, y3c, lam, p3c, x_c, x, max_error_bound: float):
    """:func:`_certify` for the field ``x`` returned, computed as ``x_c`` (its refined float64
    value where ``x`` is that rounded to float32: the rounding is added to the bound), with G's
    spectrum for a sharper bound where lam alone does not certify it."""
    extra_rel = None
    if x_c.dtype != x.dtype:  # the returned field is the refined one rounded to float32
        extra_rel = ((x.double() - x_c).norm(dim=-1) / x_c.norm(dim=-1).clamp_min(1e-300))
    residual, bound, floor, gnorm = _certify(obs_c, ne_c, y3c, lam, p3c, x_c, extra_rel)
    if (bound > max_error_bound).any() and ne_c.has_matrix and "eigh" not in ne_c._cache \
            and obs_c.n <= SPECTRUM_FOR_BOUND_MAX_N:
        # lam alone bounds lambda_min(G + lam I) from below; G's own spectrum may do better
        # (lam = 0 with every mode observed). An eigendecomposition costs what the solve did.
        ne_c.eigh()
        residual, bound, floor, gnorm = _certify(obs_c, ne_c, y3c, lam, p3c, x_c, extra_rel)
    return residual, bound, floor, gnorm


def _warn_if_uncertified(res: Reconstruction, max_error_bound: float):
    bad = ~res.converged
    if bad.any():
        worst = float(res.error_bound[bad].max())
        warnings.warn(
            f"{int(bad.sum())}/{bad.numel()} field(s) not certified: error bound on the distance "
            f"to the exact minimiser up to {worst:.2g} (threshold {max_error_bound:g}, relative "
            f"residual up to {float(res.residual[bad].max()):.2g}). {_advice(res, bad, max_error_bound)}",
            AccuracyWarning, stacklevel=3)


def _advice(res: Reconstruction, bad, max_error_bound: float) -> str:
    """What would certify the fields ``bad``: only remedies that apply to this run (float64
    is no advice to a float64 run, nor more iterations to a direct solve)."""
    float32 = res.x0.dtype != torch.float64
    rounding = res.info.get("output_rounding")
    if not bool(torch.isfinite(res.x0[bad]).all()):
        return (f"The field exceeds the range of {str(res.x0.dtype)[6:]}: "
                f"{'use float64, or ' if float32 else ''}give the data in smaller units")
    if rounding is not None and float(rounding.to(bad.device)[bad].max()) > max_error_bound / 2:
        # the solve was fine; the answer has no closer representation in this dtype
        return (f"The field lies below the normal range of {str(res.x0.dtype)[6:]} (its entries "
                "are subnormal, with few significant bits): "
                f"{'use float64, or ' if float32 else ''}give the data in larger units")
    if res.lam_rule is not None:  # solved in float64 by a factorisation, whatever the dtype
        return (f"The {res.lam_rule} rule chose lam down to {float(res.lam[bad].min()):.3g}, where "
                "G + lam I is too ill-conditioned to certify the answer: the rule may be unreliable "
                "for these data; try another rule, or give lam" +
                (" (or use float64: the answer was rounded to float32)" if float32 else ""))
    remedies = ["raise lam"]
    if float32:
        remedies.append("use float64")
    if res.method in ("cg", "lbfgs", "adam") or bool((res.iterations[bad] > 0).any()):
        remedies.append("give the solver more iterations")
    text = ", ".join(remedies[:-1]) + (" or " if len(remedies) > 1 else "") + remedies[-1]
    return text[0].upper() + text[1:]
