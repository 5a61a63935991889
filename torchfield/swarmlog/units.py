"""Units of a swarm log (SPEC §13): positions in metres or degrees, times in seconds, link
weights in 1/s; degrees become local metres by an equirectangular projection.

The projection: about the robots' centroid ``(lat0, lon0)`` (the means of their latitudes and
of their longitudes, the longitudes first unwrapped about the first robot's so a swarm across
the antimeridian stays together),

    x = R cos(lat0) (lon - lon0),   y = R (lat - lat0)      (angles in radians)

with ``R = 6 371 008.8 m``, the IUGG mean Earth radius. Its distances differ from great-circle
(haversine) distances by a relative ``|dlat| tan|lat0|`` or so (dlat the swarm's half-extent
in latitude, radians): 2e-4 across 2 km at 45 degrees, 2e-3 across 20 km. It is meant for
swarms of kilometres, not of hundreds of kilometres.
"""

from __future__ import annotations

import math

import numpy as np

from .validate import SwarmLogError

__all__ = ["EARTH_RADIUS_M", "POSITION_UNITS", "equirectangular", "haversine", "position_units",
           "rate_units", "time_units"]

#: The IUGG mean Earth radius (m), the sphere of :func:`equirectangular` and :func:`haversine`.
EARTH_RADIUS_M = 6_371_008.8

#: Accepted spellings of the position units, and what each means.
POSITION_UNITS = {
    "m": "m", "metre": "m", "metres": "m", "meter": "m", "meters": "m",
    "degrees": "degrees", "degree": "degrees", "deg": "degrees",
}
_TIME_UNITS = ("s", "second", "seconds", "sec")
_RATE_UNITS = ("1/s", "s-1", "s^-1", "/s", "hz", "per second")

PROJECTION = ("equirectangular about the robots' centroid: x = R cos(lat0) (lon - lon0), "
              "y = R (lat - lat0), R = 6371008.8 m (IUGG mean Earth radius)")


def position_units(value, where: str) -> str:
    """``"m"`` or ``"degrees"`` for an accepted spelling; ValueError naming ``where`` else."""
    key = str(value).strip().lower()
    if key not in POSITION_UNITS:
        raise SwarmLogError(f"{where}: position units {value!r} are not known; use \"m\" (metres, "
                         "columns x, y) or \"degrees\" (columns lat, lon)")
    return POSITION_UNITS[key]


def time_units(value, where: str) -> str:
    if str(value).strip().lower() not in _TIME_UNITS:
        raise SwarmLogError(f"{where}: time units {value!r} are not known; sample times and t_on/t_off "
                         "are in seconds (\"s\")")
    return "s"


def rate_units(value, where: str) -> str:
    if str(value).strip().lower() not in _RATE_UNITS:
        raise SwarmLogError(f"{where}: link weight units {value!r} are not known; link weights are "
                         "rates in 1/s (\"1/s\")")
    return "1/s"


def equirectangular(lat, lon) -> tuple[np.ndarray, tuple[float, float]]:
    """Local metres ``(N, 2)`` (x east, y north) of degrees ``lat, lon`` (N,), and the origin
    ``(lat0, lon0)`` in degrees (the module docstring states the method)."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    ref = lon[0] if lon.size else 0.0
    lon_u = ref + (lon - ref + 180.0) % 360.0 - 180.0  # unwrapped about the first robot
    lat0, lon0 = float(lat.mean()), float(lon_u.mean())
    k = math.pi / 180.0
    x = EARTH_RADIUS_M * math.cos(lat0 * k) * (lon_u - lon0) * k
    y = EARTH_RADIUS_M * (lat - lat0) * k
    return np.stack([x, y], 1), (lat0, (lon0 + 180.0) % 360.0 - 180.0)


def haversine(lat1, lon1, lat2, lon2):
    """Great-circle distance (m) on the sphere of radius :data:`EARTH_RADIUS_M`."""
    k = math.pi / 180.0
    p1, p2 = np.asarray(lat1) * k, np.asarray(lat2) * k
    dp, dl = p2 - p1, (np.asarray(lon2) - np.asarray(lon1)) * k
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(a))
