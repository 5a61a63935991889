"""The Hydra application: configured reconstructions, sweeps and their aggregation.

A thin layer over the library (which never imports Hydra): :mod:`.config` declares the
structured configs and validates them, :mod:`.build` turns a validated config into library
objects, :mod:`.run` does one job and writes its files, :mod:`.main` is the ``torchfield``
console script (``python -m torchfield``), :mod:`.collect` gathers a multirun into a table.
Usage: ``docs/app.md``.
"""
