"""Structural uncertainty: derivatives with respect to the link weights, calibration, the
observability radius, model mismatch and the continuum limit (docs/structure.md; SPEC §3 for J,
§10 for the definitions).

Everything here treats the edge weights ``w`` (E,) of a network as variables of the model
``y_m = C exp(-L(w) t_m) x0``, ``L(w) = sum_e w_e b_e b_e^T`` with ``b_e = e_i - e_j`` for
edge ``e = (i, j)`` of ``net.edges`` (in that order). Weights are rates (1/s); fields are in
field units.

- :func:`weight_gradient` (``Observer.weight_gradient``): ``dJ/dw`` by a hand-written adjoint
  in the Laplacian's eigenbasis (the Daleckii-Krein formula).
- :func:`calibrate`: the weights (and, optionally, the fields) that fit the data best, by
  Gauss-Newton (Levenberg-Marquardt) with the hand-written Jacobian.
- :func:`observability_radius`: the smallest edge-weight change that makes the network
  unobservable, with a certified lower bound.
- :func:`model_mismatch`: reconstruction error with the nominal weights when the data come
  from perturbed ones, beside the first-order prediction (:func:`series_derivative`).
- :func:`heat_strip_trace`, :func:`lattice_strip_trace`: the continuum limit of the Gramian trace
  (the heat equation read on a boundary strip).

One module per idea: :mod:`.model` (``L(w)``, :func:`with_weights`, the dense model),
:mod:`.calibrate`, :mod:`.radius`, :mod:`.mismatch`, :mod:`.continuum`; the weight gradient
and its divided-difference kernel live in :mod:`torchfield.linkgrad`, below the observer, which
uses them (the derivative of the matrix exponential is explained there).
"""

from ..linkgrad import CLOSE_GAP, exp_derivative_kernel, weight_gradient
from .calibrate import Calibration, calibrate
from .continuum import heat_strip_trace, lattice_strip_trace
from .mismatch import Mismatch, model_mismatch, series_derivative
from .model import laplacian_from_weights, with_weights
from .radius import ObservabilityRadius, observability_radius

__all__ = [
    "CLOSE_GAP",
    "Calibration",
    "Mismatch",
    "ObservabilityRadius",
    "calibrate",
    "exp_derivative_kernel",
    "heat_strip_trace",
    "laplacian_from_weights",
    "lattice_strip_trace",
    "model_mismatch",
    "observability_radius",
    "series_derivative",
    "weight_gradient",
    "with_weights",
]
