"""Tracking a field that changes window by window: filter, smoother, evidence (SPEC §12).

``track(obs, y, q=..., sigma=..., prior_std=...)`` filters and smooths J windows at once and
returns a :class:`Track`; :class:`Tracker` runs the same filter online, one window per
:meth:`Tracker.update`. The modules, one job each:

``model``        the state-space model's arguments, validated (q, sigma, F, prior, prior_cov)
``windows``      splitting y into windows; each window's information ``H^T H``, ``H^T y``
``fast``         the exact fast case: one eigenbasis, N scalar recursions per window
``information``  the general case: dense covariances in information form, RTS smoother
``evidence``     choosing q, sigma, a by the marginal likelihood
``online``       :class:`Tracker` (and the filter engine both paths share)
``api``          :func:`track`
``export``       a Track as xarray / CF NetCDF with a ``window`` dimension
"""

from .api import track
from .export import track_to_xarray, write_track_netcdf
from .online import ROUTES, Tracker
from .result import Track

__all__ = ["ROUTES", "Track", "Tracker", "track", "track_to_xarray", "write_track_netcdf"]
