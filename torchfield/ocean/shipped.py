"""The shipped Atlantic salinity extracts (SPEC §6): :func:`salinity_boxes` lists them,
:func:`salinity` loads one box at one depth as a :class:`~torchfield.fields.GriddedField`
(25 m: the mean of the Levitus 20 m and 30 m levels). Provenance and citations:
``torchfield/data/salinity/PROVENANCE.md``.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import numpy as np
import torch

from ..fields import GriddedField
from .checks import _check_depth

#: Depths (m) the shipped extracts provide: 0 (WOA13), 20 and 30 (Levitus 1982), 25 (their mean).
SHIPPED_DEPTHS = (0.0, 20.0, 25.0, 30.0)

_LAYER_TAGS = {0.0: "woa13_0m", 20.0: "levitus82_20m", 30.0: "levitus82_30m"}

_CITATIONS = {
    "woa13": ("Zweng, M.M, J.R. Reagan, J.I. Antonov, R.A. Locarnini, A.V. Mishonov, T.P. Boyer, "
              "H.E. Garcia, O.K. Baranova, D.R. Johnson, D. Seidov, M.M. Biddle, 2013. World Ocean "
              "Atlas 2013, Volume 2: Salinity. S. Levitus, Ed., A. Mishonov Technical Ed.; NOAA Atlas "
              "NESDIS 74, 39 pp."),
    "levitus82": ("Levitus, S., 1982: Climatological Atlas of the World Ocean. NOAA Professional "
                  "Paper 13, U.S. Government Printing Office, Washington, D.C., 173 pp."),
}


_INTERP_25 = ("25 m is not a level of the shipped products: this field is the linear interpolation "
              "in depth between the Levitus (1982) 20 m and 30 m levels, i.e. exactly their mean "
              "(25 m lies halfway). The paper used World Ocean Atlas salinity at 25 m.")


def _data_dir():
    return resources.files("torchfield") / "data" / "salinity"


@lru_cache(maxsize=1)
def _manifest() -> dict:
    return json.loads((_data_dir() / "manifest.json").read_text())


def salinity_boxes() -> dict:
    """The shipped boxes: ``{name: info}`` with ``description``, ``lat_range``, ``lon_range``
    (first and last cell centres, degrees N / E), ``shape`` (ny, nx) and ``depths`` (m).

    Iterating gives the names (``natl_subtropical``, ``natl_front``, ``satl_gyre``).

    Examples
    --------
    >>> import torchfield as tf
    >>> sorted(tf.salinity_boxes())
    ['natl_front', 'natl_subtropical', 'satl_gyre']
    """
    boxes: dict = {}
    for entry in _manifest()["shared"]:
        b = boxes.setdefault(entry["box"], {
            "description": entry["description"], "lat_range": tuple(entry["lat_range"]),
            "lon_range": tuple(entry["lon_range"]), "shape": tuple(entry["shape"]), "depths": [],
        })
        b["depths"].append(float(entry["depth_m"]))
    for b in boxes.values():
        b["depths"] = tuple(sorted(set(b["depths"]) | {25.0}))
    return boxes


def _load_layer(box: str, depth: float) -> GriddedField:
    stem = f"{box}_{_LAYER_TAGS[depth]}"
    with (_data_dir() / f"{stem}.npz").open("rb") as f, np.load(f, allow_pickle=False) as d:
        lat, lon = d["lat"], d["lon"]
        values = d["salinity_psu"].astype(np.float64)  # float32 on disk; the upcast is exact
        info = {k: str(d[k]) for k in ("product", "units", "source", "description")}
    family = "woa13" if depth == 0.0 else "levitus82"
    meta = {
        "box": box, "depth_m": depth, "product": info["product"], "citation": _CITATIONS[family],
        "units_as_stored": info["units"], "source": info["source"], "description": info["description"],
        "files": [f"{stem}.npz"], "provenance": "torchfield/data/salinity/PROVENANCE.md",
    }
    return GriddedField(lat, lon, values, units="psu", meta=meta)


def salinity(box: str = "natl_subtropical", depth: float = 25) -> GriddedField:
    """A shipped salinity extract as a :class:`GriddedField` (psu), ``[lat, lon]`` on 1-degree cells.

    Parameters
    ----------
    box : one of :func:`salinity_boxes` (``natl_subtropical`` -- the paper's case --,
        ``natl_front``, ``satl_gyre``).
    depth : metres; 0 (WOA13 annual ``s_an``), 20 or 30 (Levitus 1982 annual), or 25: the mean
        of the Levitus 20 m and 30 m fields, i.e. their linear interpolation in depth (no WOA
        25 m level ships; ``meta["interpolation"]`` says so).

    The product, citation, source file and this interpolation note are in ``field.meta``.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> field = tf.salinity("natl_subtropical", depth=25)
    >>> field
    GriddedField(30x30, lat 10.5..39.5, lon -59.5..-30.5, units='psu', land cells=0)
    >>> field.at(torch.tensor([[0.0, 0.0], [1.0, 1.0]]))  # the box's corners, psu
    tensor([35.3875, 36.0885], dtype=torch.float64)
    """
    boxes = salinity_boxes()
    if box not in boxes:
        raise ValueError(f"unknown salinity box {box!r}; shipped boxes: {sorted(boxes)} "
                         "(use open_netcdf for your own file)")
    d = _check_depth(depth, allow_none=False)
    if d not in SHIPPED_DEPTHS:
        raise ValueError(f"depth {depth!r} m is not shipped; shipped depths: 0 (WOA13), 20, 30 "
                         "(Levitus 1982) and 25 (mean of 20 and 30). For other depths read a WOA "
                         "file with open_netcdf(path, depth=...)")
    if d != 25.0:
        return _load_layer(box, d)
    f20, f30 = _load_layer(box, 20.0), _load_layer(box, 30.0)
    if not (torch.equal(f20.lat, f30.lat) and torch.equal(f20.lon, f30.lon)):
        raise RuntimeError(f"shipped 20 m and 30 m grids of {box!r} differ; the package data are corrupt")
    values = 0.5 * (f20.values + f30.values)  # exact in float64 for float32 data
    meta = dict(f20.meta, depth_m=25.0, interpolation=_INTERP_25,
                files=f20.meta["files"] + f30.meta["files"],
                product=f20.meta["product"] + "; 25 m = mean of the 20 m and 30 m levels")
    return GriddedField(f20.lat, f20.lon, values, units="psu", meta=meta)
