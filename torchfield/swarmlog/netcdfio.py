"""A swarm log as one CF-1.8 NetCDF file, ``featureType = "timeSeries"`` (SPEC §13).

The robots are the stations (dimension ``station``) and the samples a contiguous ragged array
(dimension ``obs``, CF-1.8 §9.3.3): ``row_size(station)`` (``sample_dimension = "obs"``) counts
each robot's samples, stored robot after robot, so irregular per-robot times are kept as they
are (an unread robot has 0). Variables::

    robot(station)       str, cf_role = "timeseries_id"
    x, y(station)        m  (or lat, lon(station), degrees_north / degrees_east)
    accessible(station)  0/1
    row_size(station)    samples per robot
    time(obs)            s since the robots sampled the field (axis T)
    value(obs)           the quantity, in its units (long_name = the quantity)
    window(obs)          window of a changing field (when the log has windows)
    link_a, link_b(link) station indices (0-based) of each link
    link_weight(link)    s-1;  link_t_on, link_t_off(link) s (when links come and go; inf: stays on)

and the global attributes ``Conventions``, ``featureType``, ``quantity``, ``units``,
``position_units``, ``rate`` (nominal, Hz; absent when none), ``provenance``, ``meta`` (JSON).
Floats are stored as float64: a file written and read back holds the same bits.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

import numpy as np

from .._version import __version__
from ..export import _engine
from . import units as units_mod
from . import validate as V
from .meta import parse_meta
from .validate import SwarmLogError, Table

__all__ = ["parse_netcdf", "write_netcdf"]


def _xarray():
    try:
        import xarray as xr
    except ImportError as e:  # the ``ocean`` extra
        raise ImportError("a NetCDF swarm log needs xarray and netCDF4: pip install "
                          "torchfield[ocean]") from e
    return xr


def to_dataset(log):
    """The log as an :class:`xarray.Dataset` in the layout of the module docstring."""
    xr = _xarray()

    counts = np.bincount(log.sample_robot, minlength=log.n).astype(np.int64)
    flag = np.zeros(log.n, dtype=np.int8)
    flag[log.accessible] = 1
    geo = log.position_units == "degrees"
    if geo:
        pos = {"lat": (("station",), log.coords[:, 0], {"standard_name": "latitude", "long_name": "latitude",
                                                        "units": "degrees_north"}),
               "lon": (("station",), log.coords[:, 1], {"standard_name": "longitude", "long_name": "longitude",
                                                        "units": "degrees_east"})}
    else:
        pos = {"x": (("station",), log.coords[:, 0], {"long_name": "robot position, west to east",
                                                      "units": "m", "axis": "X"}),
               "y": (("station",), log.coords[:, 1], {"long_name": "robot position, south to north",
                                                      "units": "m", "axis": "Y"})}
    where = "lat lon" if geo else "x y"
    coords = {
        "robot": (("station",), np.asarray(log.robots, dtype=str).astype(object),
                  {"cf_role": "timeseries_id", "long_name": "robot id"}),
        **pos,
        "time": (("obs",), log.sample_time, {"standard_name": "time", "axis": "T", "units": "s",
                                             "long_name": "time since the robots sampled the field"}),
    }
    value_attrs = {"long_name": log.quantity, "coordinates": f"time {where} robot"}
    if log.units:
        value_attrs["units"] = log.units
    data = {
        "value": (("obs",), log.sample_value, value_attrs),
        "row_size": (("station",), counts, {"long_name": "number of samples of each robot",
                                            "sample_dimension": "obs"}),
        "accessible": (("station",), flag, {"long_name": "robot read (accessible)",
                                            "flag_values": np.array([0, 1], np.int8),
                                            "flag_meanings": "not_read read"}),
        "link_a": (("link",), log.links[:, 0], {"long_name": "station index of a link's first robot (0-based)"}),
        "link_b": (("link",), log.links[:, 1], {"long_name": "station index of a link's second robot (0-based)"}),
        "link_weight": (("link",), log.weights, {"long_name": "link weight (rate of consensus)", "units": "s-1"}),
    }
    if log.sample_window is not None:
        data["window"] = (("obs",), log.sample_window, {"long_name": "window of a changing field"})
    if log.t_on is not None:
        data["link_t_on"] = (("link",), log.t_on, {"long_name": "time the link comes on", "units": "s"})
    if log.t_off is not None:
        data["link_t_off"] = (("link",), log.t_off, {"long_name": "time the link goes off (inf: stays on)",
                                                     "units": "s"})
    ds = xr.Dataset(data, coords=coords)
    attrs = {"Conventions": "CF-1.8", "featureType": "timeSeries",
             "title": f"swarm log: {log.quantity} read by {log.k} of {log.n} robots",
             "source": f"torchfield {__version__}", "quantity": log.quantity, "units": log.units,
             "position_units": log.position_units, "provenance": log.provenance,
             "time_units": "s", "weight_units": "1/s"}
    if geo:
        attrs["projection"] = units_mod.PROJECTION
    if log.rate is not None:
        attrs["rate"] = float(log.rate)
    if log.meta:
        attrs["meta"] = json.dumps(log.meta)
    ds.attrs = attrs
    return ds


def write_netcdf(log, path) -> Path:
    """Write ``log`` to ``path`` atomically (NetCDF-4, the module docstring's layout). ``log``: a
    :class:`~torchfield.SwarmLog` (not imported here: the log imports its writers)."""

    ds = to_dataset(log)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    enc = {v: {"_FillValue": None} for v in list(ds.coords) + list(ds.data_vars)
           if ds[v].dtype.kind == "f"}
    tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
    try:
        ds.to_netcdf(tmp, format="NETCDF4", encoding=enc, engine=_engine())
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise
    return path


def parse_netcdf(path) -> dict:
    """The log in the NetCDF file ``path``; :class:`SwarmLogError` names the variable and entry
    of the first problem."""
    xr = _xarray()
    path = Path(path)
    name = path.name
    try:
        ds = xr.open_dataset(path, decode_times=False, decode_timedelta=False, mask_and_scale=False)
    except (OSError, ValueError) as e:
        raise SwarmLogError(f"{name}: cannot be opened as NetCDF ({e})") from None
    with ds:
        if ds.attrs.get("featureType") != "timeSeries":
            raise SwarmLogError(f"{name}: featureType {ds.attrs.get('featureType')!r}; a swarm log "
                                "is a CF timeSeries file (featureType = \"timeSeries\")")
        have = set(ds.variables)
        degrees = bool(have & {"lat", "lon"})
        if degrees and have & {"x", "y"}:
            raise SwarmLogError(f"{name}: positions mix x/y (metres) with lat/lon (degrees)")
        pair = ("lat", "lon") if degrees else ("x", "y")
        need = ("robot", *pair, "row_size", "time", "value", "link_a", "link_b", "link_weight")
        for v in need:
            if v not in have:
                raise SwarmLogError(f"{name}: missing variable {v!r} (a swarm log holds "
                                    f"{', '.join(need)})")

        def var(v):
            return ds[v].values

        rt = Table(f"{name} station", columns={c: c for c in ("robot", *pair, "accessible")})
        ids = V.robot_ids(rt, var("robot").astype(str))
        coords = np.stack([V.numeric(rt, c, var(c)) for c in pair], 1)
        flag = V.flags(rt, "accessible", V.numeric(rt, "accessible", var("accessible"))) \
            if "accessible" in have else None
        counts = V.integers(rt, "row_size", V.numeric(rt, "row_size", var("row_size")), "row_size")
        lt = Table(f"{name} link", columns={"a": "link_a", "b": "link_b", "weight": "link_weight",
                                            "t_on": "link_t_on", "t_off": "link_t_off"})
        n = len(ids)
        a = V.integers(lt, "a", V.numeric(lt, "a", var("link_a")), "station index")
        b = V.integers(lt, "b", V.numeric(lt, "b", var("link_b")), "station index")
        for col, arr in (("a", a), ("b", b)):
            bad = np.flatnonzero(arr >= n)
            if bad.size:
                lt.fail(f"station index {arr[bad[0]]} is not in 0..{n - 1}", bad[0], col)
        weight = V.numeric(lt, "weight", var("link_weight"))
        t_on = V.numeric(lt, "t_on", var("link_t_on")) if "link_t_on" in have else None
        t_off = V.numeric(lt, "t_off", var("link_t_off"), allow_missing=True) if "link_t_off" in have else None
        st = Table(f"{name} obs", columns={"time": "time", "value": "value", "window": "window"})
        time = V.numeric(st, "time", var("time"))
        value = V.numeric(st, "value", var("value"))
        if int(counts.sum()) != len(time):
            rt.fail(f"row_size sums to {int(counts.sum())} but the file holds {len(time)} samples",
                    column="row_size")
        robot = np.repeat(np.arange(n, dtype=np.int64), counts)
        window = V.integers(st, "window", V.numeric(st, "window", var("window")), "window") \
            if "window" in have else None
        raw = {k: ds.attrs[k] for k in ("quantity", "units", "position_units", "rate", "provenance",
                                        "time_units", "weight_units") if k in ds.attrs}
        if "meta" in ds.attrs:
            try:
                raw["meta"] = json.loads(ds.attrs["meta"])
            except (TypeError, json.JSONDecodeError):
                raise SwarmLogError(f"{name}: global attribute 'meta' is not JSON") from None
        if isinstance(raw.get("rate"), np.generic):
            raw["rate"] = raw["rate"].item()
        meta = parse_meta(raw, f"{name} global attributes", degrees)
    if t_off is not None:
        t_off = np.where(np.isnan(t_off), np.inf, t_off)
    return dict(robots_t=rt, ids=ids, coords=coords, degrees=degrees, flag=flag, links_t=lt,
                    a=a, b=b, weight=weight, t_on=t_on, t_off=t_off, samples_t=st, s_robot=robot,
                    s_time=time, s_value=value, s_window=window, meta=meta, source=str(path))
