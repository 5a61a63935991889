"""Choosing which robots to read: sensor placement on the sampled Gramian (SPEC §8).

The package keeps every name of the former ``torchfield.placement`` module:

- :mod:`.api`: :func:`place_sensors`, :func:`placement_criterion`, :func:`relaxation_bound`;
  :mod:`.result`: :class:`Placement`;
- the steps of the search, one per module: :mod:`.problem` (the checked arguments),
  :mod:`.greedy`, :mod:`.swap` (the exchange refinement), :mod:`.baselines`, :mod:`.search`
  (one network's search and its certificate), :mod:`.bayes` (the Bayesian criteria),
  :mod:`.models` (the sampled-Gramian models), :mod:`._common` (what they all share);
- :mod:`.relaxation`: the convex relaxation of Joshi & Boyd (2009) and the rigorous bound on the
  best k-set it gives (:class:`Relaxation`);
- :mod:`.constraints`: cost/budget, minimum-distance and region constraints
  (:class:`InfeasibleConstraintError`);
- :mod:`.priors`: the smooth (squared-exponential) prior covariance of noise-aware placement
  (:func:`prior_covariance`, SPEC §8).

See ``docs/placement.md`` for the guarantees and the measured gaps.
"""

from ..errors import InfeasibleConstraintError
from .api import CRITERIA, METHODS, Placement, place_sensors, placement_criterion, relaxation_bound
from .priors import prior_covariance
from .relaxation import Relaxation

__all__ = ["CRITERIA", "METHODS", "InfeasibleConstraintError", "Placement", "Relaxation",
           "place_sensors", "placement_criterion", "prior_covariance", "relaxation_bound"]
