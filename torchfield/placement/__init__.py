"""Choosing which robots to read: sensor placement on the sampled Gramian (SPEC §8).

The package keeps every name of the former ``torchfield.placement`` module:

- :mod:`._core`: :func:`place_sensors`, :func:`placement_criterion`, :class:`Placement`, the greedy
  and the exchange (swap) search;
- :mod:`.relaxation`: the convex relaxation of Joshi & Boyd (2009) and the rigorous bound on the
  best k-set it gives (:func:`relaxation_bound`, :class:`Relaxation`);
- :mod:`.constraints`: cost/budget, minimum-distance and region constraints
  (:class:`InfeasibleConstraintError`);
- :mod:`.priors`: the smooth (squared-exponential) prior covariance of noise-aware placement
  (:func:`prior_covariance`, SPEC §8).

See ``docs/placement.md`` for the guarantees and the measured gaps.
"""

from ._core import CRITERIA, METHODS, Placement, place_sensors, placement_criterion
from .constraints import InfeasibleConstraintError
from .priors import prior_covariance
from .relaxation import Relaxation, relaxation_bound

__all__ = ["CRITERIA", "METHODS", "InfeasibleConstraintError", "Placement", "Relaxation",
           "place_sensors", "placement_criterion", "prior_covariance", "relaxation_bound"]
