"""A :class:`~torchfield.tracking.Track` as xarray and CF-1.8 NetCDF with a time dimension.

The dimensions are ``window`` (one per window, with the coordinate ``time``: the window's start
in seconds after the first) and ``robot`` (with the robots' positions, and latitude/longitude
for a geographic field), plus ``history`` for a batch. Variables: ``{name}_estimate`` and
``{name}_std`` (smoothed), ``{name}_filtered`` and ``{name}_filtered_std``, ``{name}_true``
(when given). Needs the ``ocean`` extra, as :func:`torchfield.to_xarray`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..export import (
    _attr,
    _is_psu,
    _network_and_accessible,
    _numpy,
    _truth_and_geography,
    _xarray,
    geographic_coords,
    global_attrs,
    observer_attrs,
    position_coords,
    quantity_names,
)
from ..export import write_netcdf as _write
from ..layout import as_accessible

__all__ = ["track_to_xarray", "write_track_netcdf"]


def track_to_xarray(track, network, field=None, *, times=None, units: str | None = None,
                    name: str | None = None, attrs: dict | None = None,
                    position_units: str | None = None):
    """The track on the dimensions ``(window, robot)`` (``(history, window, robot)`` for a batch).

    Parameters
    ----------
    track : Track
    network : the Network or Observer (gives positions; an Observer also the accessible robots).
    field : the true fields (J, N) (or (B, J, N)), or an object with ``values`` (J, N) and
        optional ``units``, ``extent``, ``meta`` (e.g. a synthetic drift of a GriddedField).
    times : the windows' start times in seconds (J,); default 0, 1, 2, … (window index).
    units, name, attrs, position_units : as :func:`torchfield.to_xarray` (``position_units``:
        the units of the network's positions, e.g. ``"m"``; default: the unit square or none).

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> obs = tf.Observer(tf.chain(6), [0], T=2.0, rate=5.0)
    >>> y = torch.stack([obs.observe(torch.ones(6, dtype=torch.float64) * j) for j in range(3)])
    >>> ds = tf.track_to_xarray(tf.track(obs, y, q=0.1, sigma=0.01, prior_std=1.0), obs)
    >>> dict(ds.sizes)
    {'window': 3, 'robot': 6}
    """
    if not all(hasattr(track, a) for a in ("mean", "std", "filtered_mean", "filtered_std", "J")):
        raise TypeError(f"track must be a torchfield Track (tf.track, Tracker.smooth), got "
                        f"{type(track).__name__}")
    xr = _xarray()
    net, accessible, obs = _network_and_accessible(network, None)
    n, J = net.n, track.J
    mean = _numpy(track.mean, "the track's mean")
    if mean.shape[-1] != n:
        raise ValueError(f"the track holds fields of N = {mean.shape[-1]} robots, the network {n}")
    batched = mean.ndim == 3
    dims = ("history", "window", "robot") if batched else ("window", "robot")
    truth, f_units, extent, meta = _truth_and_geography(field, net, "nearest") if field is not None \
        else (None, "", None, {})
    if truth is not None:
        truth = _numpy(truth, "the true fields")
        if truth.shape[-2:] != (J, n):
            raise ValueError(f"the true fields must be (J, N) = ({J}, {n}), got {truth.shape}")
        truth = np.broadcast_to(truth, mean.shape)
    units, name, cf_units, quantity = quantity_names(f_units if units is None else str(units), name)
    psu = _is_psu(units)

    def var(data, long_name, standard=None):
        a = {"long_name": long_name}
        if cf_units:
            a["units"] = cf_units
        if psu:
            a["standard_name"] = "sea_water_practical_salinity" + (f" {standard}" if standard else "")
        return (dims, np.asarray(data), a)

    data = {
        f"{name}_estimate": var(mean, f"smoothed {quantity} at the start of each window"),
        f"{name}_std": var(_numpy(track.std, "std"), f"smoothed posterior standard deviation of {quantity}",
                           "standard_error"),
        f"{name}_filtered": var(_numpy(track.filtered_mean, "filtered mean"),
                                f"filtered {quantity} (windows up to this one)"),
        f"{name}_filtered_std": var(_numpy(track.filtered_std, "filtered std"),
                                    f"filtered posterior standard deviation of {quantity}", "standard_error"),
    }
    if truth is not None:
        data[f"{name}_true"] = var(np.array(truth), f"true {quantity} at the start of each window")
    if accessible is not None:
        flag = np.zeros(n, dtype=np.int8)
        flag[as_accessible(accessible, n).reshape(-1).numpy()] = 1
        data["accessible"] = (("robot",), flag, {"long_name": "robot read by the observer (accessible)",
                                                 "flag_values": np.array([0, 1], np.int8),
                                                 "flag_meanings": "not_read read"})
    wl = _numpy(track.info["window_log_likelihood"], "log-likelihood")
    data["window_log_likelihood"] = (dims[:-1], wl, {"long_name": "log-likelihood of each window's "
                                                                  "samples given the earlier ones"})
    t = np.arange(J, dtype=float) if times is None else _numpy(times, "times").reshape(-1)
    if t.shape != (J,):
        raise ValueError(f"times must hold one start time per window ({J}), got {t.shape}")
    pos = net.positions.detach().cpu().double().numpy()
    coords: dict = {
        "window": ("window", np.arange(J), {"long_name": "window index"}),
        "time": ("window", t, {"standard_name": "time", "long_name": "start of the window",
                               "units": "s" if times is not None else "1"}),
        "robot": ("robot", np.arange(n), {"long_name": "robot label"}),
        **position_coords(pos, position_units),
    }
    if batched:
        coords["history"] = ("history", np.arange(mean.shape[0]), {"long_name": "independent history"})
    if extent is not None:
        coords.update(geographic_coords(pos, extent))
    ds = xr.Dataset(data, coords=coords)

    g: dict = {
        **global_attrs(f"torchfield track of {quantity} on {net.name} ({J} windows)"),
        "network": net.name, "N": n, "route": track.route, "route_reason": track.route_reason,
        "model": "x_{j+1} - p = a (x_j - p) + eps_j, eps_j ~ N(0, Q); SPEC 12",
    }
    for key in ("q", "sigma", "a"):
        v = getattr(track, key)
        if v is not None and (not hasattr(v, "numel") or v.numel() == 1):
            g[key] = float(v)
    if not hasattr(track.log_likelihood, "numel"):
        g["log_likelihood"] = float(track.log_likelihood)
    if obs is not None:
        g.update(observer_attrs(obs))
    for k, v in meta.items():
        g[f"field_{k}"] = v
    for k, v in dict(attrs or {}).items():
        g[str(k)] = v
    ds.attrs = {k: a for k, v in g.items() if (a := _attr(v)) is not None
                and not (isinstance(a, float) and not math.isfinite(a))}
    return ds


def write_track_netcdf(path, track, network=None, field=None, **kwargs: Any):
    """Write a track (or the Dataset of :func:`track_to_xarray`) as CF-1.8 NetCDF-4, atomically
    (:func:`torchfield.write_netcdf`); returns the path."""
    xr = _xarray()
    ds = track if isinstance(track, xr.Dataset) else track_to_xarray(track, network, field, **kwargs)
    return _write(path, ds)
