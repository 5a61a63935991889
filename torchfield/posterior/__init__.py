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

The package's modules: :mod:`.api` (:func:`posterior` and its steps), :mod:`.checks` (its checked
arguments), :mod:`.iid` (the i.i.d. noise model) and :mod:`.result` (:class:`Posterior`).
"""

# the private names re-exported are those the tracking windows and the tests use
from .api import posterior
from .checks import NOISE
from .iid import _end_sample_rows, downdate_slack  # noqa: F401
from .result import COV_MAX_N, Posterior

__all__ = ["COV_MAX_N", "NOISE", "Posterior", "posterior"]

# doctest finds examples only on objects defined in the module it is given: these re-exported
# ones are named here, so that running this package's examples runs theirs.
__test__ = {"posterior": posterior, "Posterior": Posterior}
