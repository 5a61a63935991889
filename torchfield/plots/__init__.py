"""Figures: actual, estimated and |error| fields side by side (the paper's Figs. "estimate chain/grid"),
a network's sensor sets, and regularisation-parameter curves.

matplotlib with the non-interactive Agg backend; every ``plot_*`` function writes a PNG
atomically (:func:`torchfield.io.atomic_write`) and returns its path, and every ``*_figure``
function builds the same :class:`matplotlib.figure.Figure` without writing it (for notebooks
and tests; close it with ``plt.close(fig)``). Inputs are numpy arrays, tensors or lists.

How a field is drawn depends on where the robots are (:func:`plot_layout`):

* ``"lattice"`` -- positions on a regular lattice (grids, tori, chains and rings laid on the
  square serpentine lattice, lattices with missing cells): filled contours on the lattice's
  own triangulation;
* ``"line"`` -- collinear positions (chains and rings of non-square length), duplicate or
  non-finite positions, fewer than 3 robots: value against robot index, actual and estimate
  on one axis, ``|error|`` (and the standard deviation) below;
* ``"scatter"`` -- any other layout (random geometric graphs, irregular positions): robots as
  dots coloured by value.

Geographic fields pass ``extent=(lon_min, lon_max, lat_min, lat_max)`` to get longitude and
latitude axes (°W/°E, °S/°N); ``units`` labels the colourbars (e.g. ``"psu"``).

The modules, one figure family each:

``layout``   how a field is drawn on given positions (:func:`plot_layout`)
``axes``     round levels (:func:`nice_levels`), colourbars, map axes, frames, legends
``fields``   :func:`plot_field_comparison`: actual, estimate, ``|error|`` and std side by side
``maps``     :func:`plot_estimate_map`: an estimate without ground truth, as surfaces
``sensors``  :func:`plot_sensor_sets`: a network with its chosen sensor sets
``lambdas``  :func:`plot_lambda_curves`: regularisation-parameter curves
``sweep``    :func:`plot_sweep`: error against sensor ratio from a collected sweep
``_common``  the Agg backend, colormaps (:func:`field_colormap`), writing a PNG atomically
"""

from ._common import (
    _save,  # noqa: F401 -- torchfield.analysis writes its figures with it
    field_colormap,
)
from .axes import (
    _lat_label,  # noqa: F401 -- the map axes' tick labels, importable here
    _lon_label,  # noqa: F401
    nice_levels,
)
from .fields import (
    SHARED_SCALE_MIN_OVERLAP,  # noqa: F401 -- plot_field_comparison's default threshold
    field_comparison_figure,
    plot_field_comparison,
)
from .lambdas import lambda_curves_figure, plot_lambda_curves
from .layout import plot_layout
from .maps import estimate_map_figure, plot_estimate_map
from .sensors import plot_sensor_sets, sensor_sets_figure
from .sweep import plot_sweep

__all__ = ["estimate_map_figure", "field_colormap", "field_comparison_figure", "lambda_curves_figure",
           "nice_levels", "plot_estimate_map", "plot_field_comparison", "plot_lambda_curves", "plot_layout", "plot_sensor_sets",
           "plot_sweep", "sensor_sets_figure"]
