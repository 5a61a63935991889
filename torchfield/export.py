"""Results in the formats oceanographers open: an xarray Dataset and CF-1.8 NetCDF.

:func:`to_xarray` lays a reconstruction out on the dimensions ``field`` (one entry per
reconstructed field of a batch) and ``robot``: the true values (when known), the estimate,
the posterior standard deviation (when a :class:`~torchfield.Posterior` is given) and a flag
for the accessible robots, with the robots' positions as coordinates. A field read from a
gridded file (:func:`torchfield.salinity`, :func:`torchfield.open_netcdf`) also gives every
robot its latitude and longitude: the unit square maps onto the box spanned by the first and
last cell centres (SPEC §6).

:func:`write_netcdf` writes that Dataset as CF-1.8 NetCDF-4, which xarray, ncview and Panoply
read. Both need the ``ocean`` extra (``pip install torchfield[ocean]``).

Practical salinity is written with the CF units ``"1"`` and the standard name
``sea_water_practical_salinity`` (the CF way to write "psu"); other fields keep their units.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import secrets
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from ._version import __version__
from .fields import GriddedField
from .layout import as_accessible
from .networks import Network
from .observer import Observer
from .posterior import Posterior
from .solvers import Reconstruction

if TYPE_CHECKING:  # pragma: no cover
    import xarray

    ArrayLike = torch.Tensor | np.ndarray | Sequence[float]

__all__ = ["to_xarray", "write_netcdf"]

_PAPER = ("R. K. Ramachandran and S. Berman, The Effect of Communication Topology on Scalar Field "
          "Estimation by Networked Robotic Swarms")
_PSU = ("psu", "pss-78", "pss78", "practical salinity units")


def _xarray() -> Any:
    try:
        import xarray
    except ImportError as e:  # the ``ocean`` extra is optional
        raise ImportError("to_xarray and write_netcdf need xarray and a netCDF engine (netCDF4 or "
                          "h5netcdf): pip install torchfield[ocean]") from e
    return xarray


def _numpy(t: Any, what: str) -> np.ndarray:
    if isinstance(t, torch.Tensor):
        t = t.detach().cpu()
        if t.is_complex():
            raise TypeError(f"{what} must be real, got a complex tensor")
        return t.double().numpy()
    a = np.asarray(t, dtype=np.float64)
    return a


def _fields(a: np.ndarray, n: int, what: str) -> np.ndarray:
    """``a`` as (B, N): (N,) is one field."""
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[-1] != n:
        raise ValueError(f"{what} must have shape (N,) or (B, N) with N = {n} robots, got {a.shape}")
    return a


def _network_and_accessible(network: Any, accessible: Any) -> tuple[Network, Any, Observer | None]:
    obs = None
    if isinstance(network, Observer):
        obs = network
        if obs.batched:
            raise ValueError("to_xarray writes one network; the observer holds a batch of "
                             f"{obs.topologies} topologies: export each one with its own Observer")
        network = obs.network
        if accessible is None:
            accessible = obs.accessible

    if getattr(network, "switching", False):  # switching links: the robots where the field was sampled
        network = network.networks[0]
    if not isinstance(network, Network):
        raise TypeError(f"network must be a torchfield Network or Observer, got {type(network).__name__}")
    return network, accessible, obs


def _is_psu(units: str) -> bool:
    return units.strip().lower() in _PSU


def _attr(v: object) -> Any:
    """A value NetCDF can store as an attribute, or None to leave it out."""
    if v is None:
        return None
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, (int, float, np.integer, np.floating)):
        return v.item() if isinstance(v, np.generic) else v
    if isinstance(v, str):
        return v
    if isinstance(v, torch.Tensor) and v.numel() == 1:
        return v.item()
    try:
        return json.dumps(v, default=str)
    except (TypeError, ValueError):
        return str(v)


def _truth_and_geography(field: Any, network: Network, land: str) -> tuple[Any, str, Any, dict]:
    """``(truth (B, N) or None, units, extent or None, meta)`` from what ``field`` is."""

    if field is None:
        return None, "", None, {}
    if isinstance(field, GriddedField):
        return field.at(network.positions, land=land), field.units, field.extent, dict(field.meta)
    if hasattr(field, "values") and not isinstance(field, (np.ndarray, torch.Tensor)):
        # Any object with the true values at the robots and, optionally, units/extent/meta.
        extent = getattr(field, "extent", None)
        return (field.values, str(getattr(field, "units", "") or ""),
                None if extent is None else tuple(float(e) for e in extent),
                dict(getattr(field, "meta", None) or {}))
    return field, "", None, {}



def position_coords(pos: np.ndarray, position_units: str | None = None) -> dict:
    """The robots' ``x``, ``y`` coordinates (N,) with CF attributes: "unit square, units 1" only
    where they are (the generated networks, no units given); else the units given (the metres
    of a swarm's log), or none where none are known."""
    on_square = bool(((pos >= -1e-9) & (pos <= 1 + 1e-9)).all())
    out = {}
    for c, way in (("x", "west to east"), ("y", "south to north")):
        if position_units is None and on_square:
            attrs = {"long_name": f"robot position on the unit square, {way}", "units": "1"}
        else:
            attrs = {"long_name": f"robot position, {way}"}
            if position_units:
                attrs["units"] = str(position_units)
        out[c] = ("robot", pos[:, "xy".index(c)], attrs)
    return out


def geographic_coords(pos: np.ndarray, extent: Sequence[float]) -> dict:
    """``lat``, ``lon`` (N,) of unit-square positions mapped onto ``extent`` = (lon0, lon1, lat0,
    lat1) in degrees (a gridded field's box)."""
    lon0, lon1, lat0, lat1 = (float(e) for e in extent)
    return {"lat": ("robot", lat0 + pos[:, 1] * (lat1 - lat0),
                    {"standard_name": "latitude", "long_name": "latitude", "units": "degrees_north"}),
            "lon": ("robot", lon0 + pos[:, 0] * (lon1 - lon0),
                    {"standard_name": "longitude", "long_name": "longitude", "units": "degrees_east"})}


def quantity_names(units: str, name: str | None) -> tuple[str, str, str, str]:
    """``(units, name, cf_units, quantity)`` of a field: the variables' prefix (``"salinity"``
    for psu, else ``"value"``, unless ``name`` is given), the CF units (psu is ``"1"``) and the
    quantity's long name."""
    psu = _is_psu(units)
    name = ("salinity" if psu else "value") if name is None else str(name)
    quantity = ("sea water practical salinity" if psu
                else name if name != "value" else "field value")
    return units, name, "1" if psu else units, quantity


def global_attrs(title: str) -> dict:
    """The CF global attributes every file torchfield writes starts with."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return {"Conventions": "CF-1.8", "title": title, "source": f"torchfield {__version__}",
            "history": f"{stamp} written by torchfield {__version__}"}


def observer_attrs(obs: Observer) -> dict:
    """``T_s`` and ``rate_hz`` of an observer, to 12 significant digits: a rate that carries a
    rounding error (1 / 0.09999999999999964) would otherwise write T = M / rate as
    29.999999999999893 s."""
    return {"T_s": float(f"{obs.T:.12g}"), "rate_hz": float(f"{obs.rate:.12g}")}


def _estimate_of(result: Any) -> tuple[Any, Any, str | None, str | None]:
    """``(estimate, lam, lam rule, route)`` of a Reconstruction, a Posterior (no route) or the
    estimate itself (None for the rest)."""
    lam: Any = None
    rule: str | None = None
    route: str | None = None
    raw: Any
    if isinstance(result, Reconstruction):
        raw, lam, rule, route = result.x0, result.lam, result.lam_rule, result.route
    elif isinstance(result, Posterior):
        raw, lam, rule = result.mean, result.lam, result.rule
    else:
        raw = result
    return raw, lam, rule, route


def _coords(net: Network, B: int, position_units: str | None,
            robot_coords: Mapping[str, tuple[Any, Mapping[str, Any]]] | None,
            extent: Any, meta: dict) -> dict:
    """The Dataset's coordinates: ``robot``, ``field``, the positions, the ``robot_coords``
    given and, for a geographic field, ``lat``/``lon`` and its ``depth``."""
    n = net.n
    pos = net.positions.detach().cpu().double().numpy()
    coords: dict = {
        "robot": ("robot", np.arange(n), {"long_name": "robot label"}),
        "field": ("field", np.arange(B), {"long_name": "index of the reconstructed field in the batch"}),
        **position_coords(pos, position_units),
    }
    for cname, (cvalues, cattrs) in dict(robot_coords or {}).items():
        cv = np.asarray(cvalues)
        if cv.shape != (n,):
            raise ValueError(f"robot_coords[{cname!r}] must have shape ({n},), got {cv.shape}")
        coords[str(cname)] = ("robot", cv, dict(cattrs))
    if extent is not None:
        coords.update(geographic_coords(pos, extent))
        depth = meta.get("depth_m")
        if isinstance(depth, (int, float)) and math.isfinite(depth):
            coords["depth"] = ((), float(depth), {"standard_name": "depth", "long_name": "depth",
                                                  "units": "m", "positive": "down"})
    return coords


def _dataset_attrs(net: Network, quantity: str, k: int, obs: Observer | None, rule: str | None,
                   route: str | None, meta: dict, attrs: Mapping[str, Any] | None) -> dict:
    """The Dataset's global attributes (before :func:`_attr` makes them storable): the CF ones,
    the network, the observer, the lam rule and route, the field's provenance and ``attrs``."""
    g: dict = {**global_attrs(f"torchfield reconstruction of {quantity} on {net.name}"),
               "references": _PAPER, "network": net.name, "N": net.n, "k": k}
    if obs is not None:
        g.update(observer_attrs(obs), propagator=obs.propagator_name)
    if rule:
        g["lam_rule"] = rule
    if route:
        g["route"] = route
    for key, v in meta.items():
        g[f"field_{key}"] = v
    if meta.get("citation"):
        g["references"] = f"{_PAPER}; data: {meta['citation']}"
    for key, v in dict(attrs or {}).items():
        g[str(key)] = v
    return g


def to_xarray(result: Reconstruction | Posterior | ArrayLike, network: Network | Observer,
              posterior: Posterior | None = None, field: GriddedField | ArrayLike | Any = None, *,
              accessible: ArrayLike | None = None, units: str | None = None,
              name: str | None = None, land: str = "error",
              attrs: Mapping[str, Any] | None = None, position_units: str | None = None,
              robot_coords: Mapping[str, tuple[Any, Mapping[str, Any]]] | None = None) -> xarray.Dataset:
    """A reconstruction as an :class:`xarray.Dataset` on the dimensions ``(field, robot)``.

    Parameters
    ----------
    result : :class:`~torchfield.Reconstruction` (its ``x0``, ``lam``, ``lam_rule`` and route
        are used), a :class:`~torchfield.Posterior` (its mean), or the estimate itself,
        shape (N,) or (B, N).
    network : the :class:`~torchfield.Network`, or the :class:`~torchfield.Observer` that
        read it (which also gives the accessible robots, T and the sampling rate).
    posterior : a :class:`~torchfield.Posterior` of the same fields: adds its ``std``.
    field : the true field: a :class:`~torchfield.GriddedField` (sampled at the robots; adds
        latitude and longitude, its units and its provenance), an object with ``values`` at
        the robots and optional ``units``, ``extent`` (lon_min, lon_max, lat_min, lat_max)
        and ``meta``, or the true values, shape (N,) or (B, N).
    accessible : indices of the read robots (default: the observer's).
    units : units of the values (default: the field's; ``"psu"`` becomes CF's ``"1"``).
    name : prefix of the variable names (default ``"salinity"`` for psu, else ``"value"``).
    land : how a :class:`~torchfield.GriddedField` is sampled (``"error"`` or ``"nearest"``).
    attrs : global attributes to add, e.g. the run's identity (run id, overrides, config hash).
    position_units : the units of the network's positions, e.g. ``"m"`` for a swarm's own log
        (:class:`~torchfield.SwarmLog`). Default: ``"1"`` (the unit square) for positions on the
        unit square; positions off it are written without units (they are not known).
    robot_coords : further coordinates on ``robot``, ``{name: (values (N,), attributes)}``, e.g.
        the robots' ``lat``/``lon`` of a log given in degrees.

    Returns
    -------
    xarray.Dataset with the variables ``{name}_estimate``, ``{name}_true`` and ``{name}_std``
    (field, robot) (the last two when known), ``accessible`` (robot), ``lam`` and ``sigma``
    (field) when known; the coordinates ``robot``, ``field``, ``x``, ``y`` (unit square) and,
    for a geographic field, ``lat``/``lon`` (robot) and a scalar ``depth``.

    Raises
    ------
    ImportError without xarray; TypeError / ValueError on inputs of the wrong kind or shape.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.grid(4)
    >>> obs = tf.Observer(net, net.first(5), T=5.0, rate=10.0)
    >>> x0 = tf.gaussian_field(net.positions)
    >>> rec = tf.reconstruct(obs, obs.observe(x0), lam=1e-6)
    >>> from torchfield.export import to_xarray
    >>> ds = to_xarray(rec, obs, field=x0)
    >>> dict(ds.sizes)
    {'field': 1, 'robot': 16}
    >>> int(ds["accessible"].sum())
    5
    """
    xr = _xarray()

    net, accessible, obs = _network_and_accessible(network, accessible)
    n = net.n
    raw, lam, rule, route = _estimate_of(result)
    est = _fields(_numpy(raw, "the estimate"), n, "the estimate")
    B = est.shape[0]
    truth, f_units, extent, meta = _truth_and_geography(field, net, land)
    if truth is not None:
        truth = _fields(_numpy(truth, "the true field"), n, "the true field")
        if truth.shape[0] not in (1, B):
            raise ValueError(f"the true field holds {truth.shape[0]} fields, the estimate {B}")
        truth = np.broadcast_to(truth, est.shape)
    units, name, cf_units, quantity = quantity_names(f_units if units is None else str(units), name)
    psu = _is_psu(units)

    def var(data: np.ndarray, what: str, long_name: str,
            standard_name: str | None = None) -> tuple[str, tuple]:
        a = {"long_name": long_name}
        if cf_units:
            a["units"] = cf_units
        if psu:
            a["standard_name"] = ("sea_water_practical_salinity" if standard_name is None
                                  else f"sea_water_practical_salinity {standard_name}")
            a["comment"] = "practical salinity (PSS-78), often written psu"
        return (f"{name}_{what}", (("field", "robot"), data, a))

    data = dict([var(est, "estimate", f"estimated {quantity} at t = 0")])
    if truth is not None:
        data.update([var(np.array(truth), "true", f"true {quantity} at t = 0")])
    sigma = None
    if posterior is not None:
        if not isinstance(posterior, Posterior):
            raise TypeError(f"posterior must be a torchfield Posterior, got {type(posterior).__name__}")
        std = _numpy(posterior.std, "the posterior std")
        if std.ndim == 1:
            std = std[None]
        std = np.broadcast_to(_fields(std, n, "the posterior std"), est.shape)
        data.update([var(np.array(std), "std", f"posterior standard deviation of the estimated {quantity}",
                         "standard_error")])
        sigma = posterior.sigma
        if lam is None:
            lam, rule = posterior.lam, posterior.rule
    flag = np.zeros(n, dtype=np.int8)
    if accessible is not None:
        flag[as_accessible(accessible, n).reshape(-1).numpy()] = 1
        data["accessible"] = (("robot",), flag, {
            "long_name": "robot read by the observer (accessible)", "flag_values": np.array([0, 1], np.int8),
            "flag_meanings": "not_read read"})
    for key, v, long_name, u in (("lam", lam, "Tikhonov weight lambda", "s"),
                                 ("sigma", sigma, "noise standard deviation per sample", cf_units)):
        if v is None:
            continue
        a = _numpy(v, key).reshape(-1)
        if a.size not in (1, B):
            raise ValueError(f"{key} holds {a.size} values for {B} fields")
        data[key] = (("field",), np.broadcast_to(a, (B,)).copy(),
                     {"long_name": long_name, **({"units": u} if u else {})})

    coords = _coords(net, B, position_units, robot_coords, extent, meta)
    ds = xr.Dataset(data, coords=coords)
    g = _dataset_attrs(net, quantity, int(flag.sum()), obs, rule, route, meta, attrs)
    ds.attrs = {k: a for k, v in g.items() if (a := _attr(v)) is not None}
    return ds


def write_netcdf(path: str | os.PathLike[str], result: xarray.Dataset | Reconstruction | Posterior | ArrayLike,
                 network: Network | Observer | None = None, posterior: Posterior | None = None,
                 field: GriddedField | ArrayLike | Any = None, **kwargs: Any) -> Path:
    """Write a reconstruction as CF-1.8 NetCDF-4 at ``path``, atomically; returns the path.

    ``result`` is an :class:`xarray.Dataset` from :func:`to_xarray`, or anything
    :func:`to_xarray` takes, with ``network``, ``posterior``, ``field`` and its keyword
    arguments (``accessible``, ``units``, ``name``, ``land``, ``attrs``). A crash leaves the
    old file or the new one, never a partial file.

    Examples
    --------
    >>> import tempfile, pathlib, xarray
    >>> import torchfield as tf
    >>> net = tf.grid(4)
    >>> obs = tf.Observer(net, net.first(5), T=5.0, rate=10.0)
    >>> field = tf.salinity()
    >>> x0 = field.at(net.positions)
    >>> rec = tf.reconstruct(obs, obs.observe(x0), lam=1e-6, prior="consensus")
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "estimate.nc"
    >>> from torchfield.export import write_netcdf
    >>> _ = write_netcdf(path, rec, obs, field=field, attrs={"run_id": "example"})
    >>> with xarray.open_dataset(path) as ds:
    ...     print(ds.attrs["Conventions"], ds["lat"].attrs["units"], ds.attrs["run_id"])
    CF-1.8 degrees_north example
    """
    xr = _xarray()
    data: Any = result
    if isinstance(data, xr.Dataset):
        ds = data
    elif network is None:
        raise TypeError("write_netcdf needs the network (or the Observer) beside a result; "
                        "or pass the Dataset from to_xarray")
    else:
        ds = to_xarray(data, network, posterior=posterior, field=field, **kwargs)
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise type(e)(e.errno, f"cannot create the folder of {path}: {e.strerror}",
                      str(path.parent)) from None
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; write_netcdf needs a file path (e.g. "
                                f"{path / 'estimate.nc'})")
    encoding = {}
    for vname in list(ds.coords) + list(ds.data_vars):
        if ds[vname].dtype.kind == "f":
            # CF: coordinates hold no missing values; a data variable declares NaN as its fill
            # value only where it holds one (e.g. no posterior std for a noise-free field).
            missing = vname in ds.data_vars and bool(np.isnan(ds[vname].values).any())
            encoding[vname] = {"_FillValue": np.nan if missing else None}
    tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
    try:
        ds.to_netcdf(tmp, format="NETCDF4", encoding=encoding, engine=_engine())
        os.replace(tmp, path)
    except PermissionError as e:  # netCDF4 names its temporary file; the user knows the path
        raise PermissionError(e.errno, f"cannot write {path}: permission denied in the folder "
                              f"{path.parent} (not writable by this user?)", str(path)) from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _engine() -> Literal["netcdf4", "h5netcdf"]:
    try:
        import netCDF4  # noqa: F401
        return "netcdf4"
    except ImportError:
        pass
    try:
        import h5netcdf  # noqa: F401
        return "h5netcdf"
    except ImportError:
        pass
    raise ImportError("write_netcdf needs a NetCDF-4 engine: pip install netCDF4 (or h5netcdf)")
