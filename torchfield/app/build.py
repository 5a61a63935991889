"""Validated configs to library objects: network, accessible set, field, observer.

No Hydra here beyond the config dataclasses; the optional parts of the library
(``torchfield.ocean`` for salinity) are imported when asked for, so a missing module
fails that job with a message saying what is missing rather than the whole app.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import torch

import torchfield as tf

from .config import (
    AppConfig,
    FieldConf,
    FieldKind,
    NetworkConf,
    NetworkKind,
    SensorKind,
    SensorsConf,
)

__all__ = ["Field", "build_accessible", "build_field", "build_network", "build_observer", "optional_module"]


def optional_module(name: str, feature: str):
    """Import ``torchfield.<name>`` or raise a RuntimeError that says which feature needs it."""
    try:
        return importlib.import_module(f"torchfield.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"torchfield.{name}":
            raise  # the module exists but one of its own dependencies is missing
        raise RuntimeError(f"{feature} needs torchfield.{name}, which this installation does not "
                           "have yet") from e


def build_network(conf: NetworkConf) -> tf.Network:
    kind = conf.kind
    if kind is NetworkKind.chain:
        return tf.chain(conf.n)
    if kind is NetworkKind.ring:
        return tf.ring(conf.n)
    if kind is NetworkKind.grid:
        return tf.grid(*conf.shape())
    if kind is NetworkKind.torus:
        return tf.torus(*conf.shape())
    if kind is NetworkKind.random_geometric:
        return tf.random_geometric(conf.n, conf.radius, seed=conf.seed)
    raise AssertionError(kind)  # the Enum makes this unreachable


def build_accessible(conf: SensorsConf, net: tf.Network) -> torch.Tensor:
    k = conf.count if conf.count is not None else tf.sensor_count(conf.ratio, net.n)
    return net.first(k) if conf.kind is SensorKind.first else net.random(k, seed=conf.seed)


@dataclass
class Field:
    """The true field at the robots, with what the figure needs to draw it."""

    values: torch.Tensor  # (N,) float64
    units: str = ""
    extent: tuple | None = None  # (lon_min, lon_max, lat_min, lat_max) for geographic fields
    meta: dict | None = None


def build_field(conf: FieldConf, net: tf.Network) -> Field:
    if conf.kind is FieldKind.gaussian:
        return Field(tf.gaussian_field(net.positions, center=tuple(conf.center), width=conf.width,
                                       amplitude=conf.amplitude))
    ocean = optional_module("ocean", "field=salinity")
    if conf.path:
        kwargs = {"variable": conf.variable, "depth": conf.depth}
        if conf.bbox is not None:
            kwargs["bbox"] = tuple(conf.bbox)
        gf = ocean.open_netcdf(conf.path, **kwargs)
    else:
        gf = ocean.salinity(box=conf.box, depth=conf.depth)
    values = torch.as_tensor(gf.at(net.positions, land=conf.land.name), dtype=torch.float64)
    lon, lat = [float(v) for v in gf.lon], [float(v) for v in gf.lat]
    # SPEC §6: the unit square spans the first to the last cell centre.
    extent = (lon[0], lon[-1], lat[0], lat[-1])
    return Field(values, units=str(getattr(gf, "units", "") or ""), extent=extent,
                 meta=dict(getattr(gf, "meta", {}) or {}))


def resolve_device(name: str) -> torch.device:
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device={name}: CUDA is not available on this machine (use device=cpu)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise RuntimeError(f"device={name}: MPS is not available on this machine (use device=cpu)")
    return dev


def build_observer(conf: AppConfig, net: tf.Network, accessible) -> tf.Observer:
    opts = {} if conf.propagator.tol is None else {"tol": conf.propagator.tol}
    return tf.Observer(net, accessible, T=conf.T, rate=conf.rate, propagator=conf.propagator.name.name,
                       dtype=conf.torch_dtype, device=resolve_device(conf.device), **opts)
