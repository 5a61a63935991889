"""The depth and box arguments of the salinity readers (SPEC §6), checked alike by
:func:`~torchfield.ocean.salinity` and :func:`~torchfield.ocean.open_netcdf`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np


def _check_depth(depth, allow_none: bool) -> float | None:
    """A depth in metres as a float: a real number (not a string, not a bool), finite; None
    only where ``allow_none`` (a file without a depth axis). Shared by :func:`salinity` and
    :func:`open_netcdf`, so both take and refuse the same values."""
    if depth is None and allow_none:
        return None
    if isinstance(depth, bool) or not isinstance(depth, (int, float, np.integer, np.floating)):
        raise TypeError("depth must be a number of metres"
                        + (", or None for a file without a depth axis" if allow_none else "")
                        + f", got {depth!r}")
    if not math.isfinite(float(depth)):
        raise ValueError(f"depth must be a finite number of metres, got {depth!r}")
    return float(depth)


def _check_bbox(bbox) -> tuple[float, float, float, float] | None:
    """``(lat_min, lat_max, lon_min, lon_max)``: four finite real numbers (degrees), or None."""
    if bbox is None:
        return None
    form = "bbox must be 4 numbers (lat_min, lat_max, lon_min, lon_max) in degrees"
    if isinstance(bbox, (str, bytes, Mapping)) or not isinstance(bbox, Iterable):
        raise TypeError(f"{form}, got {bbox!r}")
    values = list(bbox)
    if len(values) != 4:
        raise ValueError(f"{form}, got {len(values)} value(s): {bbox!r}")
    for name, v in zip(("lat_min", "lat_max", "lon_min", "lon_max"), values):
        if isinstance(v, (bool, str, bytes)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise TypeError(f"{form}; {name} is {v!r}")
        if not math.isfinite(float(v)):
            raise ValueError(f"{form}; {name} is {v!r}, not finite")
    lat0, lat1, lon0, lon1 = (float(v) for v in values)
    return lat0, lat1, lon0, lon1
