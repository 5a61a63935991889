"""Real ocean salinity (SPEC §6): the shipped Atlantic extracts, a WOA NetCDF reader, and the
scripted salinity reconstructions of the paper's validation.

Shipped data (``torchfield/data/salinity/``, provenance and citations in ``PROVENANCE.md``
there): three Atlantic boxes of 1-degree cell centres, each at three layers,

* depth 0 m  -- World Ocean Atlas 2013 annual objectively analysed ``s_an`` (Zweng et al. 2013);
* depth 20 m, 30 m -- Levitus (1982) NODC annual climatology;
* depth 25 m -- **not a WOA level**: the linear interpolation in depth between the Levitus
  20 m and 30 m levels, i.e. exactly their mean (25 m lies halfway). The paper validates on
  WOA at 25 m; no WOA 25 m field could be shipped.

:func:`open_netcdf` reads a user's own WOA13/18/23 file through xarray (the ``ocean`` extra:
``pip install torchfield[ocean]``). :func:`salinity_study` runs the paper's salinity case
(grid 10x10 over ``natl_subtropical`` at 25 m, 30 accessible robots, T = 50 s at 10 Hz) and its
extensions (N = 400, 2500; chain beside grid; noise; zero vs consensus prior).

The package's modules: :mod:`~torchfield.ocean.shipped` (the shipped extracts),
:mod:`~torchfield.ocean.netcdf` (:func:`open_netcdf`), :mod:`~torchfield.ocean.study`
(:func:`salinity_study`) and :mod:`~torchfield.ocean.checks` (the depth and box arguments).
"""

from .checks import _check_bbox, _check_depth  # noqa: F401
from .netcdf import (  # noqa: F401
    _DEGREE_UNITS,
    _DEPTH_NAMES,
    _HDF5_SIGNATURE,
    _LAT_NAMES,
    _LON_NAMES,
    _REGRID,
    DEFAULT_MAX_CELLS,
    SALINITY_RANGE,
    _check_axis,
    _check_classic_complete,
    _check_latitudes,
    _check_netcdf_file,
    _check_plausible,
    _check_regular_grid,
    _depth_weights,
    _find_dim,
    _import_xarray,
    _lon_frame,
    _looks_geographic,
    _mask_invalid,
    _read_netcdf,
    _unreadable,
    _valid_bounds,
    open_netcdf,
)
from .shipped import (  # noqa: F401
    _CITATIONS,
    _INTERP_25,
    _LAYER_TAGS,
    SHIPPED_DEPTHS,
    _data_dir,
    _load_layer,
    _manifest,
    salinity,
    salinity_boxes,
)
from .study import _ROW_FIELDS, _networks, _write_rows, log, salinity_study  # noqa: F401

__all__ = ["DEFAULT_MAX_CELLS", "SALINITY_RANGE", "SHIPPED_DEPTHS", "open_netcdf", "salinity", "salinity_boxes", "salinity_study"]

# doctest looks for examples only in what a module defines itself: listed here, the public
# names defined in the submodules have their examples run with this module's.
__test__ = {name: globals()[name] for name in __all__ if callable(globals()[name])}
