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

The package's modules: :mod:`.choose` (:func:`choose_lam`), :mod:`.select` (:func:`select_lam`,
the rule's choice from the spectral data), :mod:`.spectral` (the curves of SPEC §7 from the
spectrum), :mod:`.data` (:func:`spectral_data`), :mod:`.routes` (:func:`resolve_route` and the
Gramians that are not exact), :mod:`.lowrank` (the rule on those), :mod:`.grid` (the candidate
lams and the refinement off them), :mod:`.checks` (the rules, and the checks of the arguments),
:mod:`.fields` (per-field masks) and :mod:`.choice` (:class:`LamChoice`).
"""

# the private names re-exported are those the solvers, the posterior and the tests use
from .checks import NEEDS_SIGMA, RULES, UNMET, _check_sigma, _check_unmet  # noqa: F401
from .choice import LamChoice
from .choose import choose_lam
from .data import PRIOR_FAR, _data, _project, spectral_data  # noqa: F401
from .fields import each_field, field_by_field, field_observer  # noqa: F401
from .grid import LAM_RANGE, PER_DECADE, REFINE_STEPS, default_lams  # noqa: F401
from .routes import (  # noqa: F401
    LOWRANK_TOL,
    ROUTES,
    SVD_START,
    _gram,
    _route,
    lowrank_gram,
    resolve_route,
    route_reason,
    svd_gram,
)
from .select import select_lam

__all__ = ["ROUTES", "RULES", "LamChoice", "choose_lam", "default_lams", "each_field", "field_observer",
           "lowrank_gram",
           "resolve_route", "select_lam", "spectral_data", "svd_gram"]

# doctest finds examples only on objects defined in the module it is given: these re-exported
# ones are named here, so that running this package's examples runs theirs.
__test__ = {"LamChoice": LamChoice, "choose_lam": choose_lam}
