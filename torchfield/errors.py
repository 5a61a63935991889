"""The library's own warnings and errors, below every module that raises them (so that no
two modules import each other for a class)."""

from __future__ import annotations

__all__ = ["AccuracyWarning", "DivergenceError", "ModelWarning"]


class AccuracyWarning(UserWarning):
    """A result could not certify its accuracy (e.g. ``error_bound`` above the threshold, or a
    low-rank choice that may lie below what the rank resolves)."""


class DivergenceError(FloatingPointError):
    """An optimiser produced NaN/inf or a growing objective, or G + lam I is not positive
    definite to working precision."""


class ModelWarning(UserWarning):
    """The data and the choices made for them disagree: a prior far from the data, or a lam
    rule whose choice sits at the end of its candidates (the answer is then likely poor, though
    computed correctly)."""
