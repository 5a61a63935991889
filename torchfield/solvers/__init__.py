"""Reconstruction of the initial field: minimise J of SPEC §3 for every field of a batch.

One public entry point, :func:`reconstruct`, with the solvers in a registry (:data:`SOLVERS`):

``auto``    (default) the fastest exact route: ``direct`` through a form of G that holds it
            as a matrix (closed form for spectral propagators; block by block for grids read
            on whole rows, any N that fits in memory), else ``cg`` with matrix-free sweeps.
``cg``      conjugate gradient on the normal equations ``(G + lam I) x = b`` (SPEC §3).
            ``operator="sweep"``: every product is one forward and one adjoint sweep (any N,
            any propagator); ``"gramian"``: products with G held as a matrix; ``"auto"``
            picks the matrix where it is closed-form. Every field has its own step sizes and
            stopping test; converged fields are frozen while the rest go on.
``direct``  ``x*`` by Cholesky factorisations of ``G + lam I`` (dense, modal or per block).
``lbfgs``   ``torch.optim.LBFGS`` (strong Wolfe), **per problem**: torch's L-BFGS flattens a
            batch into one vector with one line search (pytorch #49993).
``adam``    ``torch.optim.Adam`` on the batch (elementwise, so fields stay independent).

Every result certifies itself (:class:`Reconstruction`): the residual of the normal
equations is recomputed at the end, and ``error_bound`` bounds the distance to the exact
minimiser from it and a lower bound on the spectrum of ``G + lam I``. ``converged`` is
True only where that bound is below ``max_error_bound`` (default 1e-3). In float32 the
default is mixed-precision refinement: the expensive products and factorisations run in
float32 and the residuals and corrections are accumulated in float64.

With a Gaussian prior covariance (``prior_cov=C``, ``sigma``; SPEC §8, "Smooth priors") the
weight ``lam I`` is replaced by the matrix ``Lam = sigma^2 h C^-1`` (a
:class:`~torchfield.normal.prior.PriorPrecision` on the normal equations): ``x*`` is then the
posterior mean ``(G + Lam)^-1 (b0 + Lam prior)``, by ``direct`` (dense or modal form) or ``cg``,
and the certificate's lower bound on the spectrum is ``lambda_min(Lam) >= sigma^2 h /
lambda_max(C)``.

The package's modules: :mod:`.api` (:func:`reconstruct`), :mod:`.problem` (its checked
arguments), :mod:`.methods` (:data:`SOLVERS`) with :mod:`.cg` and :mod:`.optim` (L-BFGS, Adam),
:mod:`.refine` (mixed precision), :mod:`.rules` (lam chosen by a rule), :mod:`.certificate`,
:mod:`.scaling` (data of unit size) and :mod:`.result` (:class:`Reconstruction`).
"""

# the private names re-exported are those the posterior, the tests and the scripts use
from ..errors import AccuracyWarning, DivergenceError
from .api import reconstruct
from .certificate import SPECTRUM_FOR_BOUND_MAX_N, _certify  # noqa: F401
from .cg import _pcg, _pcg_certified  # noqa: F401
from .methods import SOLVERS
from .problem import _prior_precision  # noqa: F401
from .refine import (  # noqa: F401
    REFINE_INNER_ITER,
    REFINE_INNER_TOL,
    REFINE_OUTER_ESTIMATE,
    _refined,
)
from .result import Reconstruction

__all__ = ["SOLVERS", "AccuracyWarning", "DivergenceError", "Reconstruction", "reconstruct"]

# doctest finds examples only on objects defined in the module it is given: these re-exported
# ones are named here, so that running this package's examples runs theirs.
__test__ = {"reconstruct": reconstruct, "Reconstruction": Reconstruction}
