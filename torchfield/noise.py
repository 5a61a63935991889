"""Choosing the Tikhonov weight lam from noisy data (SPEC §7).

:func:`choose_lam` evaluates a rule's curve for every field of a batch and returns the lam
it picks, per field. Every rule needs only the eigenvalues ``g`` of the sampled Gramian ``G``
and the coordinates ``beta`` of the data in G's eigenbasis, so one eigendecomposition serves
every lam and every field (the cost per lam is O(N) per field)::

    beta  = U^T (b0 - G p),      b0 = sum_m w_m exp(-L t_m) C^T y_m,   p = the prior
    x_lam - p = U diag(1 / (g + lam)) beta
    rho(lam)  = ||y - C Phi p||_w^2 - sum_i beta_i^2 (g_i + 2 lam) / (g_i + lam)^2
    eta(lam)  = ||x_lam - p|| = (sum_i beta_i^2 / (g_i + lam)^2)^(1/2)
    t(lam)    = sum_i g_i / (g_i + lam)

``||y - C Phi p||_w^2 = sum_m w_m ||y_m - C exp(-L t_m) p||^2`` is computed directly (a forward
sweep of the prior, none for the zero prior), never from an expanded quadratic.

Rules (SPEC §7; ``n_d = (M + 1) k``, the received samples when some are lost (SPEC §9),
``s^2 = sigma^2 h``, ``h = 1 / rate``):

``"gcv"``          minimise ``V = n_d rho / (n_d - t)^2``.
``"discrepancy"``  the largest lam with ``rho <= tau^2 sigma^2 sum_{m,j} W_mj`` (``k sum_m w_m``
                   when nothing is lost; needs sigma);
                   a field for which no candidate meets the bound gets, by default, the GCV
                   choice (``unmet=``, see :func:`choose_lam`).
``"lcurve"``       the maximum signed curvature of ``(log rho^(1/2), log eta)`` as a curve in
                   ``log lam``, from closed-form derivatives (no finite differences).
``"evidence"``     maximise ``log p(y | lam) = -1/2 [(rho + lam eta^2)/s^2 + sum_i log(1 + g_i/lam)]
                   - (n_d/2) log(2 pi s^2)``; without sigma, ``s^2 = (rho + lam eta^2) / n_d``
                   is profiled out.

With ``lams=None`` the rule is evaluated on the points ``10^(j/5)`` (integer j: 5 per decade,
one fixed lattice) that cover ``1e-14`` to ``1e2`` times ``||G||``, and the optimum is then refined between its grid
neighbours (golden section on ``log lam`` for gcv, lcurve and evidence; bisection of the
monotone ``rho`` for the discrepancy principle), so the answer is not limited to the grid.
With ``lams`` given, the answer is exactly the rule's choice on that grid.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import torch

from .errors import AccuracyWarning, ModelWarning
from .layout import received
from .normal.band import BandSpectrum
from .normal.lowrank import LowRankBasis, LowRankGram
from .normal.svd import KernelSVDGram
from .observer import Observer, check_choice, check_number
from .plan import LAM_ROUTES

__all__ = ["ROUTES", "RULES", "LamChoice", "choose_lam", "default_lams", "each_field", "field_observer",
           "lowrank_gram",
           "resolve_route", "select_lam", "spectral_data", "svd_gram"]

#: The rules :func:`choose_lam` knows (SPEC §7).
RULES = ("gcv", "discrepancy", "lcurve", "evidence")
#: Rules that cannot run without the noise level sigma.
NEEDS_SIGMA = ("discrepancy",)
#: What the discrepancy principle does for a field that no candidate lam satisfies.
UNMET = ("gcv", "smallest", "error")

#: How the spectrum is had: exactly (G as a matrix), from a rank-r Gramian (block Lanczos), or
#: from one thin factorisation of the kernel form's ``B`` (``"svd"`` is an alias of
#: ``"kernel-svd"``); see :func:`resolve_route`.
ROUTES = LAM_ROUTES
#: Low-rank and kernel-SVD routes: curves and variances are used only where
#: ``gap <= LOWRANK_TOL * lam`` (std within ~LOWRANK_TOL / 2 relative; torchfield.normal.lowrank).
LOWRANK_TOL = 1e-2
#: The kernel-SVD route's first factorisation keeps the time terms that resolve every
#: ``lam >= SVD_START * tr G`` at the route's tolerance (more are added where a choice needs them).
SVD_START = 1e-6

#: Default candidate grid: from ``LAM_RANGE[0]`` to ``LAM_RANGE[1]`` times ``||G||``.
LAM_RANGE = (1e-14, 1e2)
#: Default grid density (points per decade).
PER_DECADE = 5
#: Iterations of the refinement: golden section shrinks the bracket (0.4 decades) by 0.618 per
#: step, to ~4e-9 in log lam after 40, below what the rounding of any curve resolves at its
#: flat optimum (~sqrt(1e-13) relative), so the answer is fixed by the curve, not by the step
#: count.
REFINE_STEPS = 40

_F64 = torch.float64
#: Elements of the (fields x lam x N) temporaries formed at once.
_CHUNK = 1 << 22


@dataclass
class LamChoice:
    """The result of :func:`choose_lam`; ``*batch`` is the batch shape of ``y``.

    Attributes
    ----------
    lam : (*batch,) float64, the chosen lam per field (same units as ``G``: s, SPEC §3).
    lams : (n,) float64, the candidate grid the curves were evaluated on.
    curve : (*batch, n) float64, the rule's curve on ``lams``: the GCV function ``V`` (gcv),
        ``rho / (tau^2 sigma^2 k sum_m w_m)`` (discrepancy: <= 1 where satisfied), the
        curvature ``kappa`` (lcurve), ``log p(y | lam)`` (evidence).
    index : (*batch,) long, the grid index the rule picked (before refinement; for a field
        the discrepancy principle leaves unmet, the fallback's index).
    rule : the rule's name.
    sigma : (*batch,) float64 or None: the given sigma, or for ``"evidence"`` without sigma the
        profiled ``sigma = (s^2 / h)^(1/2)`` at the chosen lam (field units).
    refined : whether ``lam`` was refined off the grid (``lams=None``).
    rho, eta : (*batch, n) float64, residual ``rho(lam)`` (field units^2 s) and solution norm
        ``eta(lam) = ||x_lam - prior||`` on ``lams`` (SPEC §7).
    dof : (G, n) float64, ``t(lam) = tr(G (G + lam I)^-1)`` on ``lams`` per topology ((*batch, n),
        per field, with per-field masks: one Gramian per field).
    info : ``n_d``, ``h``, ``form``; for the discrepancy principle also ``tau``, ``unsatisfied``
        (int, how many fields no candidate lam brought down to the bound), ``unmet`` ((*batch,)
        bool, which ones) and ``fallback`` (the ``unmet`` option that chose their lam).

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> net, g = tf.grid(4), torch.Generator().manual_seed(0)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> y = obs.observe(tf.gaussian_field(net.positions), noise=0.01, generator=g)
    >>> choice = tf.choose_lam(obs, y, lams=[1e-6, 1e-5, 1e-4, 1e-3])
    >>> choice.curve.shape, choice.refined, bool(torch.isclose(choice.lam, choice.lams).any())
    (torch.Size([4]), False, True)
    """

    lam: torch.Tensor
    lams: torch.Tensor
    curve: torch.Tensor
    index: torch.Tensor
    rule: str
    sigma: torch.Tensor | None
    refined: bool
    rho: torch.Tensor
    eta: torch.Tensor
    dof: torch.Tensor
    info: dict = field(default_factory=dict)

    def __repr__(self):
        lam = self.lam.reshape(-1)
        return (f"LamChoice(rule={self.rule}, fields={lam.numel()}, lam in "
                f"[{float(lam.min()):.3g}, {float(lam.max()):.3g}], grid={self.lams.numel()} "
                f"points, refined={self.refined})")


# ------------------------------------------------------------------------------ the spectrum
class _Spectral:
    """``g`` (G, 1, N), ``beta^2`` (G, B, N), ``||y - C Phi p||_w^2`` (G, B): all a rule needs.

    ``data`` (a :class:`~torchfield.normal.band.BandSpectrum`, with ``beta2`` None): the data
    sums ``S_j`` come from its band solves instead of eigenpairs."""

    def __init__(self, g, beta2, r0sq, n_d, h, wsum, k, form, data=None):
        self.g, self.beta2, self.r0sq, self.data = g, beta2, r0sq, data
        self.n_d, self.h, self.wsum, self.k, self.form = n_d, h, wsum, k, form
        self.G, self.B = r0sq.shape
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
        step = max(1, _CHUNK // max(1, self.G * J * self.N))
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


# ------------------------------------------------------------------------------ validation
def _check_sigma(sigma, lead_shape, G: int, B: int, what: str = "sigma") -> torch.Tensor:
    """sigma: a number or a tensor broadcastable to the fields' batch shape; returns (G, B) float64."""
    if isinstance(sigma, torch.Tensor) and sigma.numel() != 1 or (
            not isinstance(sigma, (torch.Tensor, str, bytes)) and hasattr(sigma, "__len__")):
        s = torch.as_tensor(sigma)
        if s.is_complex() or s.dtype == torch.bool:
            raise TypeError(f"{what} must be real numbers, got {s.dtype}")
        s = s.detach().to(_F64).cpu()
        if s.numel() == 0 or not (torch.isfinite(s).all() and (s > 0).all()):
            raise ValueError(f"{what} (the noise standard deviation) must be finite and > 0 for "
                             f"every field, got {s.reshape(-1)[:5].tolist()}")
        try:
            s = s.expand(lead_shape).reshape(G, B)
        except RuntimeError:
            raise ValueError(f"{what} of shape {tuple(s.shape)} does not match the fields' batch "
                             f"shape {tuple(lead_shape)}") from None
        return s.clone()
    v = check_number(sigma, f"{what} (the noise standard deviation)")
    return torch.full((G, B), v, dtype=_F64)


def _check_unmet(unmet) -> str:
    return check_choice(unmet, UNMET, "unmet (what the discrepancy principle does where no lam "
                        "meets its bound)")


def _check_lams(lams) -> torch.Tensor:
    """The candidate grid as a 1-D float64 tensor: Python numbers are read as float64 (never
    rounded through torch's float32 default); a tensor or array keeps its own values exactly."""
    if isinstance(lams, (str, bytes)):
        raise TypeError(f"lams must be a 1-D sequence of numbers > 0, got {lams!r}")
    try:
        if isinstance(lams, torch.Tensor):
            t = lams
        else:
            import numpy as np

            a = np.asarray(lams)
            t = torch.as_tensor(a if a.dtype.kind in "cb" or a.dtype == np.float32
                                else np.asarray(a, dtype=np.float64))
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"lams must be a 1-D sequence of numbers > 0, got {lams!r}") from None
    if t.is_complex() or t.dtype == torch.bool:
        raise TypeError(f"lams must be real numbers, got {t.dtype}")
    t = t.to(_F64).reshape(-1) if t.dim() <= 1 else None
    if t is None:
        raise ValueError("lams must be 1-D (a grid of candidate values)")
    if t.numel() == 0:
        raise ValueError("lams is empty: give at least one candidate lam > 0")
    bad = ~torch.isfinite(t) | ~(t > 0)
    if bool(bad.any()):
        i = int(bad.nonzero()[0, 0])
        raise ValueError(f"lams must be finite and > 0, got {float(t[i])} at index {i} "
                         f"({int(bad.sum())} bad value(s) of {t.numel()})")
    return t


def _matrix_form(obs, eigh: bool = True):
    try:
        ne = obs.normal_equations(0.0, "matrix")
        if eigh:
            ne.eigh()
    except (MemoryError, ValueError, NotImplementedError) as e:
        what = "eigendecomposition" if eigh else "band reduction"
        raise ValueError(f"choosing lam needs the {what} of the sampled Gramian, which "
                         f"this observer cannot hold (N = {obs.n}): {e}") from e
    return ne


def resolve_route(obs: Observer, route: str = "auto", rules_only: bool = False) -> str:
    """The route ``route`` means for ``obs``: ``"exact"`` (G's eigendecomposition, the matrix
    forms), ``"band"`` (G's eigenvalues and the data sums from its reduction to band form, no
    eigenvectors, :mod:`torchfield.normal.band`; exact too, for the lam rules only),
    ``"kernel-svd"`` (``G_J = B_J^T B_J`` from one thin factorisation of the
    kernel form's ``B``, :mod:`torchfield.normal.svd`) or ``"lowrank"`` (a rank-r Gramian by
    block Lanczos, :mod:`torchfield.normal.lowrank`); the last two within a stated distance of G.

    ``"auto"``: exact where G fits as a matrix (a grid read on whole rows at any N, else up to
    :data:`~torchfield.normal.MATRIX_MAX_N` robots); beyond, kernel-SVD where it applies (a
    spectral propagator, every sample received, one step ``exp(-L h)``) and ``r k < N``
    (``r`` the kernel form's time terms: ``B`` has fewer rows than G); where it applies but
    ``r k >= N``, for the lam rules (``rules_only``: :func:`choose_lam`) the exact route on a GPU
    where G and its eigenvectors fit there, else the band route where the modal G fits in
    memory; low rank otherwise.
    :func:`route_reason` says why. ``"svd"`` is an alias of ``"kernel-svd"``; forcing a route
    where it does not apply (``"band"`` without ``rules_only``: the posterior needs
    eigenvectors) raises ValueError."""
    return _route(obs, route, rules_only)[0]


def route_reason(obs: Observer, route: str = "auto", rules_only: bool = False) -> str:
    """Why :func:`resolve_route` takes the route it takes, in words (``info["route_reason"]``)."""
    return _route(obs, route, rules_only)[1]


def _route(obs: Observer, route: str, rules_only: bool = False):
    route = check_choice(route, ROUTES, "route")
    return obs.plan.lam_route(route, rules_only,
                              kernel_rank=lambda: obs.normal_equations(0.0, "kernel").rank)


def lowrank_gram(obs: Observer) -> LowRankGram:
    """The observer's rank-r Gramian (float64 observers), cached on it and grown on demand:
    products from the kernel form for the spectral propagators, sweeps otherwise."""
    cache = obs.cache.lowrank
    if "gram" not in cache:
        form = "kernel" if obs.plan.modal and not obs.plan.masked else "sweep"
        lr = LowRankGram(obs.normal_equations(0.0, form))
        cache["gram"] = lr.grow(rank=min(lr.cap, 8 * lr.block))
    return cache["gram"]


def svd_gram(obs: Observer, factor: bool = True, tol: float = LOWRANK_TOL) -> KernelSVDGram:
    """The observer's kernel-SVD Gramian (float64 observers with a spectral propagator and
    every sample received), cached on it; ``factor``: factorised with the time terms that
    resolve ``lam >= SVD_START tr G`` at ``tol`` if it holds none yet (grown on demand)."""
    cache = obs.cache.lowrank
    if "svd" not in cache:
        cache["svd"] = KernelSVDGram(obs.normal_equations(0.0, "kernel"))
    lr = cache["svd"]
    if factor and not lr.rank:
        lr.grow(target_gap=tol * SVD_START * lr.trace)
    return lr


def _gram(obs: Observer, route: str, factor: bool = True, tol: float = LOWRANK_TOL):
    """The Gramian of a route that is not exact: kernel-SVD or low rank."""
    return svd_gram(obs, factor, tol) if route == "kernel-svd" else lowrank_gram(obs)


def _data(obs: Observer, y, prior, ne):
    """``b = b0 - G p`` (G, B, N), ``||y - C Phi p||_w^2`` (G, B), the prior (G, B, N), ``lead``."""
    _, y3, _, p3, lead = obs._pair(torch.zeros(obs.n, dtype=obs.dtype), y, 0.0, prior)
    with torch.no_grad():
        b = ne.rhs(y3)
        if bool((p3 != 0).any()):
            b = b - ne.gram(p3)
            r0 = y3 - obs.forward(p3)
        else:
            r0 = y3
        r0 = r0.to(_F64)
        # the received samples' weights W_ma (SPEC §9); w_m alone when every sample arrived
        W = obs.sampling.sample_weights().to(_F64)
        r0sq = ((r0 * r0).sum(-1) * W[:, 0]).sum(-1) if obs.mask is None else (r0 * r0 * W).sum((-2, -1))
        _warn_if_prior_far(obs, y3, r0sq)
    return b, r0sq, p3, lead


#: A prior whose predicted series misses the data by more than this many times the data's own
#: spread (RMS about their mean) is "far": Tikhonov's pull toward it then dominates the estimate.
PRIOR_FAR = 10.0


def _warn_if_prior_far(obs: Observer, y3, r0sq):
    W = obs.sampling.sample_weights().to(_F64)
    y = y3.to(_F64)
    n = obs.sampling.weight_total()
    if n <= 0:
        return
    mean = (y * W).sum((-2, -1)) / n  # (G, B)
    spread = ((((y - mean[..., None, None]) ** 2) * W).sum((-2, -1)) / n).sqrt()
    miss = (r0sq / n).sqrt()
    far = miss > PRIOR_FAR * spread
    if bool(far.any()):
        i = int(far.reshape(-1).nonzero()[0])
        warnings.warn(f"the prior is far from the data for {int(far.sum())}/{far.numel()} field(s): "
                      f"its predicted series misses y by {float(miss.reshape(-1)[i]):.3g} (RMS) while y "
                      f"varies by {float(spread.reshape(-1)[i]):.3g} about its mean "
                      f"{float(mean.reshape(-1)[i]):.3g}, so lam pulls every robot toward the prior. "
                      "Pass prior='consensus' (the accessible robots' mean at t = T) or a prior "
                      "near the data", ModelWarning, stacklevel=4)


def spectral_data(obs: Observer, y, prior=None, route: str = "auto"):
    """The spectral summary of the data every rule and the posterior use (SPEC §7).

    Returns ``(ne, g, beta, r0sq, p3, lead)``: the spectral form of ``G`` (lam = 0; the matrix
    form, or for ``route="lowrank"`` a :class:`~torchfield.normal.lowrank.LowRankBasis`), its
    eigenvalues ``g`` (G, n) clamped at 0 and the data's coordinates ``beta = U^T (b0 - G p)``
    (G, B, n) in the form's order (float64; n = N, or r + N for the low-rank basis),
    ``||y - C Phi p||_w^2`` (G, B), the prior (G, B, N) and the batch layout ``lead`` of ``y``.
    """
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    route = resolve_route(obs, route)
    ne = _matrix_form(obs) if route == "exact" else LowRankBasis(_gram(obs, route))
    b, r0sq, p3, lead = _data(obs, y, prior, ne)
    g, beta = _project(ne, b)
    return ne, g, beta, r0sq, p3, lead


def _project(ne, b):
    with torch.no_grad():
        g, _ = ne.eigh()
        return g.to(_F64).clamp_min(0.0), ne.project(b).to(_F64)


def _lattice(top, per_decade: int = PER_DECADE):
    """The integer lattice indices ``j`` (lam = 10^(j / per_decade)) of the default grid of a
    topology whose ``||G||`` is ``top``: the smallest range of lattice points that covers
    ``LAM_RANGE`` times ``||G||``."""
    lo = math.floor(math.log10(LAM_RANGE[0] * top) * per_decade + 1e-9)
    hi = math.ceil(math.log10(LAM_RANGE[1] * top) * per_decade - 1e-9)
    return lo, hi


def default_lams(g: torch.Tensor, per_decade: int = PER_DECADE) -> torch.Tensor:
    """The default candidate grid from G's eigenvalues g (..., N): the points
    ``10^(j / per_decade)`` (integer j) that cover ``LAM_RANGE`` times ``||G||`` of every
    topology. The points lie on one fixed lattice, so a topology gets the same candidates
    alone as in a batch (where it is offered only those of its own range, see
    :func:`select_lam`)."""
    top = g.reshape(-1, g.shape[-1]).amax(-1)
    lo, _ = _lattice(float(top.min()), per_decade)
    _, hi = _lattice(float(top.max()), per_decade)
    j = torch.arange(lo, hi + 1, dtype=_F64, device=g.device)
    return torch.pow(10.0, j / per_decade)


def _own_range(g: torch.Tensor, lams: torch.Tensor, per_decade: int = PER_DECADE):
    """Per topology (G,), the first and last index into the default grid ``lams`` of its own
    range (:func:`_lattice`), so that a batch offers each topology what a single call would."""
    j0 = round(math.log10(float(lams[0])) * per_decade)
    bounds = [_lattice(float(t), per_decade) for t in g.reshape(g.shape[0], -1).amax(-1)]
    first = torch.tensor([lo - j0 for lo, _ in bounds], device=lams.device)
    last = torch.tensor([hi - j0 for _, hi in bounds], device=lams.device)
    return first, last


# ------------------------------------------------------------------------------ refinement
def _golden(f, a, b, steps):
    """Minimise f over [a, b] per element (log lam brackets, (G, B)); f: (G, B) -> (G, B)."""
    r = (math.sqrt(5) - 1) / 2
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(steps):
        left = fc <= fd  # minimum in [a, d]
        a, b = torch.where(left, a, c), torch.where(left, d, b)
        new = torch.where(left, b - r * (b - a), a + r * (b - a))
        fn = f(new)
        c, d, fc, fd = (torch.where(left, new, d), torch.where(left, c, new),
                        torch.where(left, fn, fd), torch.where(left, fc, fn))
    left = fc <= fd
    return torch.where(left, c, d), torch.where(left, fc, fd)


def _bisect(f, a, b, steps):
    """The root of an increasing f in [a, b] (f(a) <= 0 < f(b)) per element; returns the
    largest point found with f <= 0."""
    for _ in range(steps):
        m = 0.5 * (a + b)
        ok = f(m) <= 0
        a, b = torch.where(ok, m, a), torch.where(ok, b, m)
    return a


# ------------------------------------------------------------------------------ entry point
def choose_lam(obs: Observer, y, rule: str = "gcv", sigma=None, lams=None, prior=None,
               tau: float = 1.0, unmet: str = "gcv", route: str = "auto",
               lowrank_tol: float = LOWRANK_TOL) -> LamChoice:
    """Choose the Tikhonov weight ``lam`` for every field of ``y`` by a rule of SPEC §7.

    Parameters
    ----------
    obs : Observer; its sampled Gramian must fit as a matrix (any form but the sweeps).
    y : (..., M+1, k) measured series (field units), shapes as in :mod:`torchfield.observer`.
        Every field gets its own lam. Fields that share the observer's samples share one
        Gramian (one eigendecomposition serves them all); with per-field masks (a (B, M+1, k)
        mask, or NaNs that differ from field to field) each field is chosen alone on its own
        Gramian, its lam exactly that of ``choose_lam(field_observer(obs, g, b), y[g, b], ...)``
        (:func:`field_observer`; one decomposition per field). ``lams`` is then the union of the
        fields' default grids (one lattice), a field's curves NaN off its own, ``index`` into
        that union and ``dof`` per field, (*batch, n).
    rule : ``"gcv"`` (default), ``"discrepancy"`` (needs ``sigma``), ``"lcurve"`` or
        ``"evidence"`` (``sigma`` known, or profiled out when None).
    sigma : noise standard deviation per sample (field units, > 0): a number, or a tensor
        broadcastable to the batch shape of ``y`` (one per field).
    lams : optional 1-D candidate values (> 0, units of G: s). Given: the rule's exact choice on
        them. None: the default grid (:func:`default_lams`), then refinement off the grid.
    prior : None/"zero", "consensus" or a field, as in :func:`torchfield.reconstruct`.
    tau : the discrepancy principle's safety factor ``tau_d`` (> 0, default 1).
    unmet : what the discrepancy principle does for a field whose residual stays above
        ``tau^2 sigma^2 k sum_m w_m`` at every candidate (even the least-squares residual can:
        it sits only ~N, in units of sigma^2 h, below that target while rho fluctuates by
        ~(2 n_d)^(1/2) across noise draws):

        - ``"gcv"`` (default): such a field gets the GCV rule's lam, computed from the same
          spectral data and refined the same way (equal to ``choose_lam(..., rule="gcv")``);
        - ``"smallest"``: the smallest candidate, the least-squares end of the grid (the
          estimate is then dominated by noise);
        - ``"error"``: raise ValueError.

        A RuntimeWarning names the fields and the fallback; ``info["unmet"]`` marks them.
        Ignored by the other rules (validated all the same).
    route : ``"auto"`` (default), ``"exact"``, ``"band"``, ``"kernel-svd"`` (alias ``"svd"``)
        or ``"lowrank"`` (:func:`resolve_route` with ``rules_only``; ``info["route"]`` says
        which was taken and ``info["route_reason"]`` why). The band route is exact like the
        exact one, without G's eigenvectors: one Householder reduction of G to band form (4/3
        N^3 flops, no O(N^3) back-transformation), G's eigenvalues from the band and two band
        solves per candidate lam (:mod:`torchfield.normal.band`). The kernel-SVD and low-rank routes evaluate every curve
        on a Gramian ``G_r`` with a rigorous bound ``||G - G_r||_2 <= gap`` (kernel-SVD: the
        first J time terms of the kernel form, ``G_J = B_J^T B_J``, :mod:`torchfield.normal.svd`;
        low rank: block Lanczos, :mod:`torchfield.normal.lowrank`) and trust only candidates
        ``lam >= gap / lowrank_tol``, where every curve is that of a Gramian within a relative
        ``lowrank_tol`` of G at that lam. J (the rank) grows until no field's choice sits at
        that floor, or all time terms (the basis cap) are used (an AccuracyWarning then).
        ``info`` gains ``rank``, ``gap``, ``lam_floor``, ``at_floor`` (kernel-SVD also
        ``time_terms``, ``time_terms_max``, ``product_error``).
    lowrank_tol : the tolerance of the kernel-SVD and low-rank routes (> 0, default
        :data:`LOWRANK_TOL`).

    Returns
    -------
    LamChoice with ``lam`` of the batch shape of ``y`` (float64).

    Cost: one eigendecomposition of G (cached on the observer; the band route: one reduction
    per call, and two band solves per field and candidate lam), one
    adjoint sweep over the data (and a forward sweep of a non-zero prior), then O(N) per field
    and candidate lam; the
    discrepancy principle with unmet fields and ``unmet="gcv"`` runs the GCV selection on the
    same spectral data once more (no further sweep).

    Raises
    ------
    TypeError
        If an argument has the wrong type (e.g. ``rule`` not a string).
    ValueError
        On bad input: an unknown rule, route or ``unmet``, a missing or non-positive ``sigma``
        where the rule needs it, non-positive ``lams``, or ``unmet="error"`` with a field the
        discrepancy principle cannot satisfy.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> net, g = tf.grid(4), torch.Generator().manual_seed(0)
    >>> obs = tf.Observer(net, net.first(4), T=5.0, rate=10.0)
    >>> y = obs.observe(tf.gaussian_field(net.positions), noise=0.01, generator=g)
    >>> choice = tf.choose_lam(obs, y, rule="gcv")
    >>> choice.rule, choice.lam.shape, bool(1e-6 < choice.lam < 1e-3)
    ('gcv', torch.Size([]), True)
    """
    if not isinstance(rule, str):
        raise TypeError(f"rule must be a string, one of {list(RULES)}, got {rule!r}")
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r} for choosing lam; choose from {list(RULES)}")
    if not isinstance(obs, Observer):
        raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
    if sigma is None and rule in NEEDS_SIGMA:
        raise ValueError(f"the {rule} rule needs the noise level: pass sigma (the noise standard "
                         "deviation per sample, field units)")
    tau = check_number(tau, "tau (the discrepancy safety factor)")
    _check_unmet(unmet)
    grid = None if lams is None else _check_lams(lams)

    # The curves in float64 whatever the observer's dtype: in float32 the residual's
    # cancellation and G's rounded small eigenvalues would pick lam near 1e-10.
    obs, y = received(obs, y)  # NaN samples: lost (SPEC §9)
    lowrank_tol = check_number(lowrank_tol, "lowrank_tol (the low-rank route's tolerance)")
    if obs.sampling.per_field:  # one Gramian per field: each field alone, as its own call would
        return _choose_per_field(obs, y, rule, sigma, grid, prior, tau, unmet, route, lowrank_tol)
    obs = obs.astype(torch.float64)
    route, why = _route(obs, route, rules_only=True)
    if route == "exact":
        ne, g, beta, r0sq, _, lead = spectral_data(obs, y, prior, "exact")
        choice = select_lam(obs, ne.form, g, beta, r0sq, lead, rule, sigma, grid, tau, unmet=unmet)
        choice.info.update(route="exact", route_reason=why)
        return choice
    if route == "band":
        ne = _matrix_form(obs, eigh=False)  # for its coordinates: G is built for the reduction
        b, r0sq, _, lead = _data(obs, y, prior, obs.normal_equations(0.0, "sweep"))
        data = BandSpectrum(ne, b)
        choice = select_lam(obs, ne.form, data.g.clamp_min(0.0), None, r0sq, lead, rule, sigma,
                            grid, tau, unmet=unmet, data=data)
        choice.info.update(route="band", route_reason=why, band_width=data.width)
        return choice
    choice = _choose_lowrank(obs, y, prior, rule, sigma, grid, tau, unmet, lowrank_tol, route)
    choice.info["route_reason"] = why
    return choice


def field_observer(obs: Observer, g: int, b: int) -> Observer:
    """The single-network observer of field ``(g, b)`` of an observer with per-field masks: its
    own mask, shared by nothing else (one Gramian, the forms that hold it as a matrix)."""
    og = obs.select(g) if obs.batched else obs
    m = og.mask
    return og.masked(m[:, b:b + 1] if m.shape[1] > 1 else m)


def field_by_field(obs: Observer, y, prior, sigma):
    """``(y3, p3, sigma (G, B) or None, lead)`` of a call on an observer with per-field masks:
    the series, priors (``"consensus"`` resolved per field) and noise levels of each field."""
    _, y3, _, p3, lead = obs._pair(torch.zeros(obs.n, dtype=obs.dtype), y, 0.0, prior)
    G, B = y3.shape[:2]
    sig = None if sigma is None else _check_sigma(sigma, lead.shape, G, B)
    return y3, p3, sig, lead


def each_field(obs: Observer, G: int, B: int, call, keep=lambda w: True, caller: str = "") -> list:
    """``[call(field_observer(obs, g, b), g, b)]`` for every field (g, b) in order, each call's
    warnings (those ``keep`` accepts) re-emitted once, naming the field after ``caller``
    (whose own ``"caller: "`` prefix is then dropped from their text)."""
    out = []
    for g in range(G):
        for b in range(B):
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                out.append(call(field_observer(obs, g, b), g, b))
            field = (g, b) if obs.batched else b
            where = f"{caller + ', ' if caller else ''}field {field} (its own mask)"
            for w in caught:
                if keep(w):
                    text = str(w.message).removeprefix(f"{caller}: ") if caller else str(w.message)
                    warnings.warn(f"{where}: {text}", w.category, stacklevel=4)
    return out


def _choose_per_field(obs, y, rule, sigma, grid, prior, tau, unmet, route, tol) -> LamChoice:
    """:func:`choose_lam` on an observer with per-field masks: every field is chosen alone, on
    its own observer (:func:`field_observer`: its own Gramian, spectrum and default grid), and
    gets exactly the lam of ``choose_lam(field_observer(obs, g, b), y[g, b], ...)``. ``lams`` is
    the union of the fields' grids (one lattice), each field's curves NaN off its own; ``dof``
    is per field, (*batch, n)."""
    y3, p3, sig, lead = field_by_field(obs, y, prior, sigma)
    G, B = y3.shape[:2]
    choices = each_field(obs, G, B, lambda o, g, b: choose_lam(
        o, y3[g, b], rule=rule, sigma=None if sig is None else float(sig[g, b]), lams=grid,
        prior=p3[g, b], tau=tau, unmet=unmet, route=route, lowrank_tol=tol), caller="choose_lam")
    if grid is not None:
        lams, offsets = grid.to(choices[0].lams), [0] * len(choices)
    else:  # one lattice: a field's grid is a run of it
        j = [round(math.log10(float(c.lams[0])) * PER_DECADE) for c in choices]
        j_end = [jj + c.lams.numel() for jj, c in zip(j, choices)]
        lo, hi = min(j), max(j_end)
        lams = torch.pow(10.0, torch.arange(lo, hi, dtype=_F64) / PER_DECADE).to(choices[0].lams.device)
        offsets = [jj - lo for jj in j]

    def curves(name):  # (G, B, n): each field's curve at its place on the union grid
        out = torch.full((G * B, lams.numel()), math.nan, dtype=_F64, device=lams.device)
        for i, (c, o) in enumerate(zip(choices, offsets)):
            v = getattr(c, name)
            v = v.reshape(-1, v.shape[-1])[0]
            out[i, o:o + v.numel()] = v.to(out)
        return lead.out(out.reshape(G, B, -1), tail=1)

    def scalars(get, dtype=None):
        t = torch.stack([torch.as_tensor(get(c)).reshape(()) for c in choices])
        return lead.out(t.reshape(G, B).to(dtype or t.dtype), tail=0)

    info = dict(choices[0].info)
    info.update(n_d=scalars(lambda c: c.info["n_d"]), masks="per-field",
                per_field=[c.info for c in choices])
    routes = sorted({c.info.get("route") for c in choices})
    info["route"] = routes[0] if len(routes) == 1 else "/".join(routes)
    if rule == "discrepancy":
        info.update(unsatisfied=sum(int(c.info["unsatisfied"]) for c in choices),
                    unmet=scalars(lambda c: c.info["unmet"]))
    if "at_floor" in info:
        info["at_floor"] = scalars(lambda c: c.info.get("at_floor", False), torch.bool)
    return LamChoice(
        lam=scalars(lambda c: c.lam, _F64), lams=lams, curve=curves("curve"),
        index=scalars(lambda c: c.index) + lead.out(torch.tensor(offsets).reshape(G, B), tail=0).to(
            choices[0].index.device),
        rule=rule, sigma=None if choices[0].sigma is None else scalars(lambda c: c.sigma, _F64),
        refined=grid is None, rho=curves("rho"), eta=curves("eta"), dof=curves("dof"), info=info)


def _choose_lowrank(obs, y, prior, rule, sigma, grid, tau, unmet, tol, route="lowrank") -> LamChoice:
    """choose_lam on the rank-r (or kernel-SVD) Gramian: the curves are trusted where
    ``gap <= tol lam``; the rank (the time terms) grows, the gap shrinking 10 to 1000 times per
    round, while a field's choice sits at that floor."""
    lr = _gram(obs, route, tol=tol)
    b, r0sq, _, lead = _data(obs, y, prior, LowRankBasis(lr))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)  # the last round's are re-emitted below
        while True:
            caught[:] = [w for w in caught if not issubclass(w.category, RuntimeWarning)]
            # The complement lumped into one coordinate (G_r is 0 there): r + 1 per field.
            g, beta = lr.eigenvalues(), lr.coordinates(b)
            floor = lr.gap / tol
            cand = default_lams(g) if grid is None else grid
            if not bool((cand.max() >= floor).all()):  # nothing resolved yet
                choice = None
            else:
                # unmet="gcv" in the rounds: "error" is for the final answer only.
                choice = select_lam(obs, "lowrank", g, beta, r0sq, lead, rule, sigma, grid, tau,
                                    unmet="gcv", lam_floor=floor)
                more = bool(choice.info["at_floor"].any())
                if more or rule == "lcurve":
                    # The rule's choice on every candidate (G_r's curves below the floor are a
                    # guide, not a certificate: far below it they are meaningless).
                    with warnings.catch_warnings():  # a guide for the rank, not an answer
                        warnings.simplefilter("ignore", ModelWarning)
                        guess = select_lam(obs, "lowrank", g, beta, r0sq, lead, rule, sigma, grid,
                                           tau, unmet="gcv").lam.reshape(lr.G, -1).amin(-1).to(lr.gap)
                if rule == "lcurve":  # curvature has several maxima: the global one may lie below
                    more = more or bool((guess < floor).any())
                if not more:
                    break
            if lr.maxed:
                break
            # Aim below the guess so that one more round usually suffices: a gap 10 to 1000
            # times smaller per round.
            lr.grow(target_gap=(0.5 * tol * guess).clamp(lr.gap / 1000, lr.gap / 10)
                    if choice is not None else lr.gap / 10)
    if choice is None:
        raise ValueError(f"no candidate lam is resolved by the {lr.name} (it resolves "
                         f"lam >= {float(floor.max()):.3g} at lowrank_tol = {tol:g}): give larger "
                         "lams, or raise lowrank_tol")
    for w in caught:  # the last round's discrepancy warnings (and any other warning) once
        if unmet == "gcv" or not issubclass(w.category, RuntimeWarning):
            warnings.warn(w.message, w.category, stacklevel=3)
    if unmet != "gcv":  # the user's fallback for unmet fields ("error" raises here); the last
        # round's selection (with "gcv") is the answer otherwise
        choice = select_lam(obs, "lowrank", g, beta, r0sq, lead, rule, sigma, grid, tau,
                            unmet=unmet, lam_floor=floor)
    at = choice.info["at_floor"]
    if rule == "lcurve" and bool((guess < floor).any()):
        warnings.warn(f"choose_lam: the L-curve of the {lr.name} ({lr.limit}) "
                      f"has its largest curvature below the smallest lam it resolves "
                      f"({float(floor.min()):.3g}); the choice is the best resolved candidate, and "
                      "the exact route may choose a smaller lam", AccuracyWarning, stacklevel=3)
    if bool(at.any()):
        warnings.warn(f"choose_lam: for {int(at.sum())}/{at.numel()} field(s) the {rule} choice "
                      f"may lie below the smallest lam the {lr.name} resolves "
                      f"({float(floor.min()):.3g}; {lr.limit}): the rule's optimum may be "
                      "smaller. Raise lowrank_tol, or use the exact route on a smaller network",
                      AccuracyWarning, stacklevel=3)
    choice.info.update(route=lr.route, rank=lr.rank, gap=lr.gap.clone(), lowrank_tol=tol,
                       products=lr.products)
    if lr.route == "kernel-svd":
        choice.info.update(time_terms=lr.J, time_terms_max=lr.r, product_error=lr.product_error)
    return choice


def select_lam(obs, form, g, beta, r0sq, lead, rule, sigma, grid, tau, unmet="gcv",
               lam_floor=None, data=None) -> LamChoice:
    """The selection stage of :func:`choose_lam`, from :func:`spectral_data`'s output
    (``grid`` a validated 1-D float64 tensor or None, ``unmet`` as in :func:`choose_lam`).
    ``lam_floor`` (G,) or None: candidates below it are not trusted (the low-rank route) and
    never chosen; their curve values are NaN. ``info["at_floor"]`` marks the fields whose
    choice is the smallest trusted candidate while smaller ones exist (the optimum may lie
    below). ``data`` (with ``beta`` None): the data sums from a
    :class:`~torchfield.normal.band.BandSpectrum`. O(N) per field and candidate lam."""
    _check_unmet(unmet)
    G, B = r0sq.shape
    dev = g.device  # everything below on the observer's device
    sig = None if sigma is None else _check_sigma(sigma, lead.shape, G, B).to(dev)
    grid = None if grid is None else grid.to(dev)
    h = 1.0 / obs.rate
    n_d = obs.sampling.received()  # the received samples (SPEC §9): (M + 1) k when none is lost
    wsum = float(obs.weights.to(_F64).sum())
    sp = _Spectral(g[:, None, :], None if beta is None else beta * beta, r0sq, n_d, h, wsum,
                   obs.k, form, data)
    s2 = None if sig is None else (sig * sig * h)[..., None]  # (G, B, 1)
    target = None
    if rule == "discrepancy":
        target = (tau * tau * sig * sig * obs.sampling.weight_total())[..., None]
    if rule in ("lcurve",) or (rule == "evidence" and sig is None):
        empty = r0sq <= 0
        if empty.any():
            raise ValueError(f"the {rule} rule needs data that the prior does not explain exactly: "
                             f"{int(empty.sum())} field(s) have y equal to the prior's prediction")

    refine = grid is None
    lams_t = default_lams(g) if grid is None else grid
    powers, extra = _POWERS[rule], _EXTRA[rule]
    S = sp.grid_sums(lams_t, tuple(sorted({1, 2, *powers})))
    lam_g = lams_t.expand(G, B, -1)
    rho = sp.rho(lam_g, S)
    eta = S[2].clamp_min(0.0).sqrt()
    info = {"n_d": n_d, "h": h, "form": form}
    n = lams_t.numel()
    first = last = None  # per topology, the first and last candidate it is offered
    own = None
    if refine and G > 1:
        first, last = _own_range(g, lams_t)
        idx = torch.arange(n, device=dev)
        own = ((idx >= first[:, None]) & (idx <= last[:, None]))[:, None, :].expand(G, B, -1)
    trusted = None
    if lam_floor is not None:
        floor = lam_floor.to(dev, _F64)[:, None, None]
        trusted = (lam_g >= floor).expand(G, B, -1)
        if not trusted.any(-1).all():
            raise ValueError(f"no candidate lam is resolved by the low-rank Gramian (the smallest "
                             f"it resolves is {float(lam_floor.max()):.3g}): give larger lams")
    fallback = None  # the GCV choice for the fields the discrepancy principle leaves unmet

    # Candidates a field may take: its topology's own range, and (low rank) the trusted ones.
    allowed = own if trusted is None else (trusted if own is None else own & trusted)
    if rule == "discrepancy":
        curve = rho / target
        ok = curve <= 1
        if allowed is not None:
            ok = ok & allowed
        # The largest candidate (by value) that satisfies the bound; the smallest where none does
        # (for unmet="gcv" replaced below by the GCV choice).
        vals = torch.where(ok, lam_g, torch.full_like(lam_g, -math.inf))
        best = vals.argmax(-1)
        none = ~ok.any(-1)
        low = lams_t.argmin().expand_as(best) if allowed is None else torch.where(
            allowed, lam_g, torch.full_like(lam_g, math.inf)).argmin(-1)  # smallest allowed
        best = torch.where(none, low, best)
        n_unmet = int(none.sum())
        info.update(tau=tau, unsatisfied=n_unmet, unmet=lead.out(none.clone(), tail=0),
                    fallback=unmet)
        if n_unmet and unmet == "error":
            raise ValueError(f"discrepancy principle: for {n_unmet}/{none.numel()} field(s) no "
                             "candidate lam brings the residual down to tau^2 sigma^2 k sum(w) "
                             "(sigma may be too small for these data); pass unmet='gcv' or "
                             "'smallest' to give them a lam anyway")
        if n_unmet and unmet == "gcv":
            # The whole batch through the GCV branch, so that a fallback field gets exactly the
            # lam choose_lam(rule="gcv") gives it (same sums, same refinement).
            fallback = select_lam(obs, form, g, beta, r0sq, lead, "gcv", None, grid, tau,
                                  lam_floor=lam_floor, data=data)
            best = torch.where(none, fallback.index.reshape(G, B), best)
        if n_unmet:
            what = ("the GCV choice" if unmet == "gcv" else
                    "the smallest candidate (a least-squares, noise-dominated estimate)")
            warnings.warn(f"discrepancy principle: for {n_unmet}/{none.numel()} field(s) no "
                          f"candidate lam brings the residual down to tau^2 sigma^2 k sum(w) (sigma "
                          f"may be too small); they get {what} (unmet={unmet!r})", RuntimeWarning,
                          stacklevel=2)
    else:
        score = _score(sp, rule, lam_g, S, s2, target)
        if allowed is not None:
            score = torch.where(allowed, score, torch.full_like(score, math.inf))
        best = score.argmin(-1)
        curve = {"gcv": score, "lcurve": -score, "evidence": -score}[rule]
    lam = torch.gather(lam_g, -1, best[..., None])[..., 0]

    if refine and n > 1:
        ll = lams_t.log()
        # The refinement bracket stays inside the topology's own range, as in a single call.
        lo_i = torch.zeros_like(best) if first is None else first[:, None].expand_as(best)
        hi_i = torch.full_like(best, n - 1) if last is None else last[:, None].expand_as(best)
        if rule == "discrepancy":
            inside = ~none & (best < hi_i)
            lo, hi = ll[best], ll[torch.minimum(best + 1, hi_i)]

            def f(s):
                lm = s.exp()[..., None]
                return (sp.rho(lm, sp.field_sums(lm, (1, 2), ()) ) - target)[..., 0]

            root = _bisect(f, lo, hi, 40)  # halving: 2^-40 of 0.2 decades
            lam = torch.where(inside, root.exp(), lam)
        else:
            lo, hi = ll[torch.maximum(best - 1, lo_i)], ll[torch.minimum(best + 1, hi_i)]
            if trusted is not None:  # refine only where the low-rank curves are trusted
                lo = torch.maximum(lo, lam_floor.to(dev, _F64).log()[:, None])

            def f(s):
                lm = s.exp()[..., None]
                return _score(sp, rule, lm, sp.field_sums(lm, powers, extra), s2, target)[..., 0]

            s_best, f_best = _golden(f, lo, hi, REFINE_STEPS)
            grid_best = torch.gather(score, -1, best[..., None])[..., 0]
            better = f_best < grid_best
            lam = torch.where(better, s_best.exp(), lam)

    if fallback is not None:
        lam = torch.where(none, fallback.lam.reshape(G, B).to(lam), lam)
    if rule != "discrepancy" and trusted is None and n > 1:
        first_i = torch.zeros_like(best) if first is None else first[:, None].expand_as(best)
        if grid is not None:
            first_i = lams_t.argmin().expand_as(best)
        low_end = best == first_i
        if bool(low_end.any()):
            warnings.warn(f"choose_lam: for {int(low_end.sum())}/{low_end.numel()} field(s) the {rule} "
                          f"choice is the smallest candidate lam ({float(lams_t[first_i[low_end][0]]):.3g}):"
                          " the rule found no optimum inside its grid, and the estimate is likely "
                          "noise-dominated. Typical causes: a prior far from the data (try "
                          "prior='consensus'), nearly noiseless data (give a fixed lam), or a grid "
                          "that does not reach low enough (pass lams)", ModelWarning, stacklevel=3)
    if trusted is not None:
        smallest = torch.where(trusted, lam_g, torch.full_like(lam_g, math.inf)).amin(-1)
        chosen = torch.gather(lam_g, -1, best[..., None])[..., 0]
        cut = (~trusted).any(-1)  # some candidates lie below the floor
        if rule == "discrepancy":
            # Met: the root lies above the largest satisfying candidate, inside the trusted
            # range. Unmet with candidates below the floor: the bound may be met there.
            at = cut & none
        else:
            at = cut & (chosen <= smallest)
        info.update(lam_floor=lam_floor, at_floor=lead.out(at, tail=0))
        curve = torch.where(trusted, curve, torch.full_like(curve, math.nan))
    if own is not None:  # outside a topology's own range: not a candidate, no curve value
        curve = torch.where(own, curve, torch.full_like(curve, math.nan))

    if rule == "evidence" and sig is None:
        q = sp.misfit(lam[..., None], sp.field_sums(lam[..., None], (1,), ()))[..., 0]
        sig_out = (q / n_d / h).sqrt()
    else:
        sig_out = sig
    dof = S["t"][:, 0]
    return LamChoice(
        lam=lead.out(lam.contiguous(), tail=0), lams=lams_t, curve=lead.out(curve, tail=1),
        index=lead.out(best, tail=0), rule=rule,
        sigma=None if sig_out is None else lead.out(sig_out.contiguous(), tail=0),
        refined=refine, rho=lead.out(rho, tail=1), eta=lead.out(eta, tail=1), dof=dof, info=info)
