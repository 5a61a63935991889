"""The library's own warnings and errors, below every module that raises them (so that no
two modules import each other for a class)."""

from __future__ import annotations

__all__ = ["AccuracyWarning", "ConfigError", "DivergenceError", "FolderBusy",
           "InfeasibleConstraintError", "MemoryLimitError", "ModelWarning", "SwarmLogError"]


class AccuracyWarning(UserWarning):
    """A result could not certify its accuracy (e.g. ``error_bound`` above the threshold, or a
    low-rank choice that may lie below what the rank resolves).

    Examples
    --------
    >>> import torch, warnings, torchfield as tf
    >>> obs = tf.Observer(tf.chain(8), [0], T=5.0, rate=10.0)
    >>> with warnings.catch_warnings(record=True) as caught:  # one CG iteration is not enough
    ...     warnings.simplefilter("always")
    ...     res = tf.reconstruct(obs, obs.observe(torch.arange(8.0)), method="cg", max_iter=1)
    >>> [w.category.__name__ for w in caught], res.converged.item()
    (['AccuracyWarning'], False)
    """


class DivergenceError(FloatingPointError):
    """An optimiser produced NaN/inf or a growing objective, or G + lam I is not positive
    definite to working precision."""


class InfeasibleConstraintError(ValueError):
    """No set of k robots satisfies a constraint of :func:`~torchfield.placement.place_sensors`.

    ``constraint`` names it (``"budget"``, ``"min_distance"``, ``"regions"`` or ``"together"``).
    """

    def __init__(self, message: str, constraint: str):
        super().__init__(message)
        self.constraint = constraint


class MemoryLimitError(MemoryError):
    """An estimated allocation exceeds the memory limit; the message gives both and what to change.

    Attributes: ``nbytes`` (the estimate), ``limit`` (bytes), ``what``.
    """

    def __init__(self, message: str, nbytes: int = 0, limit: int = 0, what: str = ""):
        super().__init__(message)
        self.nbytes, self.limit, self.what = nbytes, limit, what


class ModelWarning(UserWarning):
    """The data and the choices made for them disagree: a prior far from the data, or a lam
    rule whose choice sits at the end of its candidates (the answer is then likely poor, though
    computed correctly).

    Examples
    --------
    >>> import warnings, torchfield as tf
    >>> obs = tf.Observer(tf.chain(8), [0], T=5.0, rate=10.0)
    >>> with warnings.catch_warnings(record=True) as caught:  # noiseless data, too coarse a grid
    ...     warnings.simplefilter("always")
    ...     choice = tf.choose_lam(obs, obs.observe(obs.network.positions[:, 0]), lams=[1e-3, 1e-1])
    >>> [w.category.__name__ for w in caught]
    ['ModelWarning']
    """


class ConfigError(ValueError):
    """A configuration value of the app (``python -m torchfield``) is out of range or
    inconsistent; the message names the key."""


class SwarmLogError(ValueError):
    """A swarm log that cannot be read as it is; the message names the file, row and column."""


class FolderBusy(RuntimeError):
    """Another run of the app holds the output folder's lock."""

