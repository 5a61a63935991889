"""Propagators: one sample step ``exp(-L h)``, ``h = 1/rate``, for a batch of topologies (SPEC §2, §4).

Every propagator works on a *state* that it alone interprets (physical values, modal
coordinates, a sparse-friendly layout) for a batch of ``G`` topologies on the same ``N``
robots and ``B`` fields per topology, and offers:

- ``encode(x)`` / ``decode(s)``: fields ``x`` of shape (G, B, N) to and from the state;
- ``step(s)``: ``exp(-L h)`` applied once. It is self-adjoint (``L`` is symmetric), so the
  same step serves the forward sweep and the discrete adjoint recursion of SPEC §3;
- ``read(s)``: the accessible robots' values ``C x``, shape (G, B, k);
- ``scatter(r)``: the state of ``C^T r`` for ``r`` of shape (G, B, k);
- ``gramian(M)``: the sampled Gramian of SPEC §3 in closed form where the propagator
  knows the spectrum, else ``None`` (the Observer then probes it column by column);
  ``modal_gramian(M)`` the same in the state's (modal) coordinates, cheaper to form.
- ``weighted_time_sum(y, w)``: the state of ``sum_m w_m exp(-L t_m) C^T y_m`` (the data
  part of the normal equations, SPEC §3) by a few large matrix products where the propagator
  knows the spectrum, else ``None`` (the Observer then runs the adjoint sweep);
  ``time_reads(s, M)`` its transpose, the reads ``C exp(-L t_m) x`` of every sample
  ``m = 0..M`` at once (else ``None``: the Observer steps the forward sweep).

The registry (:data:`PROPAGATORS`, :func:`make_propagator`):

``expm``      dense ``torch.matrix_exp(-L h)``; exact; O(N^2) per step; moderate N.
``rk4``       classical RK4 on the sparse Laplacian (for linear autonomous ODEs it equals
              the 4th-order Taylor polynomial, evaluated by Horner in 4 sparse products),
              with sub-steps chosen from the spectrum bound so that the propagated state's
              error is at most ``tol`` (default 1e-11) relative to ``||x0||`` at every sample
              over [0, T]; O(E) per sub-step; any N. Stiff links (large ``h ||L||``) need many
              sub-steps: work estimated above :data:`SLOW_SECONDS` is refused where an exact
              propagator fits (:func:`check_work`; ``allow_slow=True`` runs it).
``chebyshev`` the truncated Chebyshev expansion of ``exp(-L h)`` on the sparse Laplacian
              (Bessel coefficients, degree chosen so that the error is at most ``tol``,
              default 1e-13, relative to ``||x0||`` at every sample over [0, T]); O(E) per
              degree, ~10-30 degrees per sample (more as ``||L|| h`` grows: about
              ``sqrt(||L|| h)`` times a few); any N, any graph; refused as rk4 is.
``eigh``      exact through the eigendecomposition ``L = V diag(lambda) V^T``; the state is
              modal, a step is elementwise; O(N k) per step; moderate N.
``spectral``  exact: for chains and grids the orthonormal DCT-II (SPEC §4), for rings and
              tori the discrete Hartley transform (a real orthonormal Fourier basis), both on
              ``torch.fft`` at O(N log N) per step for any N; ``eigh`` for other graphs, with a
              warning (ask for ``eigh`` or ``auto`` there).
``auto``      the fastest choice accurate to rounding: ``eigh`` up to :data:`EIGH_MAX_N` robots, then
              ``spectral`` for lattices; for other graphs ``eigh`` up to
              :data:`EIGH_GENERAL_MAX_N`, then ``chebyshev``.

No propagator differentiates through ``torch.linalg.eigh`` (its backward is undefined for
the repeated eigenvalues that grids have): the spectrum is a constant of the model.

The modules: :mod:`.base` (the interface, its capability flags and the sweeps
:func:`sweep_reads` / :func:`sweep_sums`), :mod:`.expm`, :mod:`.stepping` (``rk4`` and
``chebyshev``), :mod:`.modal` (what the exact spectral propagators share: the modal state and
the time products as GEMMs), :mod:`.eigh`, :mod:`.lattice` (``spectral``) and
:mod:`.registry` (the names, ``auto``'s choice and the refusal of slow work). The tunable
sizes and thresholds (:data:`EIGH_MAX_N`, :data:`SLOW_SECONDS`, :data:`SERIAL_ELEMENTS`, ...)
may be set on the package, ``torchfield.propagators.SERIAL_ELEMENTS = 0``: the modules that
read them see the new value.
"""

from __future__ import annotations

import sys
from types import ModuleType

from ..sampling import trapezoid_weights
from ..threads import single_threaded  # noqa: F401  (replaced on the package by benchmarks)
from . import base, eigh, expm, lattice, modal, registry, stepping
from .base import (  # noqa: F401
    BLOCK_ELEMENTS,
    RK4_WARN_WORK,
    Propagator,
    sweep_reads,
    sweep_sums,
)
from .eigh import EighPropagator
from .expm import ExpmPropagator, matrix_exp  # noqa: F401
from .lattice import (  # noqa: F401
    RHS_CACHE_ELEMENTS,
    LatticePropagator,
    lattice_transform,
    whole_rows,
)
from .modal import (  # noqa: F401
    DECAY_CACHE_ELEMENTS,
    RHS_ELEMENTS,
    SERIAL_ELEMENTS,
    _ModalPropagator,
    serial,
)
from .registry import (  # noqa: F401
    EIGH_GENERAL_MAX_N,
    EIGH_MAX_N,
    PROPAGATORS,
    SLOW_SECONDS,
    build_propagator,
    capabilities,
    check_solve_work,
    check_work,
    make_propagator,
    reported_name,
    resolve_propagator,
    solve_sweeps,
    warn_spectral_fallback,
)
from .stepping import (  # noqa: F401
    MULADD_SECONDS,
    OP_SECONDS,
    ChebyshevPropagator,
    RK4Propagator,
    _SparsePropagator,
    chebyshev_coefficients,
    rk4_substeps,
)

__all__ = [
    "EIGH_MAX_N",
    "PROPAGATORS",
    "ChebyshevPropagator",
    "EighPropagator",
    "ExpmPropagator",
    "LatticePropagator",
    "Propagator",
    "RK4Propagator",
    "chebyshev_coefficients",
    "check_solve_work",
    "check_work",
    "make_propagator",
    "reported_name",
    "resolve_propagator",
    "rk4_substeps",
    "solve_sweeps",
    "sweep_reads",
    "sweep_sums",
    "trapezoid_weights",
]

_PARTS = (base, eigh, expm, lattice, modal, registry, stepping)
_UNSET = object()


class _Package(ModuleType):
    """The package's module type: setting one of its names (a tunable size such as
    ``SERIAL_ELEMENTS``, or ``single_threaded``, which benchmarks replace) sets it as well in
    each of its modules that holds the same object there, as those modules read their own
    globals."""

    def __setattr__(self, name: str, value) -> None:
        old = self.__dict__.get(name, _UNSET)
        if old is not _UNSET:
            for part in _PARTS:
                if part.__dict__.get(name, _UNSET) is old:
                    setattr(part, name, value)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
