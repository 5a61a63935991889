"""Reading one depth of a gridded NetCDF field (SPEC §6; World Ocean Atlas layout) with
:func:`open_netcdf`: the file, grid and value checks, the box and depth selection, fill values.
Needs xarray and a netCDF engine (the ``ocean`` extra).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..fields import GriddedField
from ..io import regular_file
from ..memory import check_memory
from .checks import _check_bbox, _check_depth

_LAT_NAMES = ("lat", "latitude", "nav_lat", "y", "yaxlevitr")
_LON_NAMES = ("lon", "longitude", "nav_lon", "x", "xaxlevitr")
_DEPTH_NAMES = ("depth", "z", "lev", "level", "deptht", "zaxlevitr")


def _find_dim(da, names, units_hint, what):
    """The dimension of ``da`` that is the ``what`` axis: by CF units / standard_name, then by name."""
    for dim in da.dims:
        c = da.coords.get(dim)
        attrs = c.attrs if c is not None else {}
        if attrs.get("standard_name") == what or str(attrs.get("units", "")).lower() in units_hint:
            return dim
    for dim in da.dims:
        if dim.lower() in names:
            return dim
    return None


def _import_xarray():
    try:
        import xarray
    except ImportError as e:  # the ``ocean`` extra is optional
        raise ImportError("open_netcdf needs xarray and a netCDF engine (netCDF4 or h5netcdf): "
                          "pip install torchfield[ocean]") from e
    return xarray


def _depth_weights(levels: np.ndarray, depth: float):
    """``[(index, weight), ...]`` that give ``depth`` linearly between the bracketing levels."""
    order = np.argsort(levels)
    z = levels[order]
    if not (z[0] <= depth <= z[-1]):
        raise ValueError(f"depth {depth:g} m is outside the file's depth levels {z[0]:g}..{z[-1]:g} m")
    hit = np.nonzero(z == depth)[0]
    if hit.size:
        return [(int(order[hit[0]]), 1.0)]
    hi = int(np.searchsorted(z, depth))
    lo = hi - 1
    w = (depth - z[lo]) / (z[hi] - z[lo])
    return [(int(order[lo]), 1.0 - w), (int(order[hi]), w)]


def _lon_frame(lon: np.ndarray, lon_min: float, lon_max: float):
    """Longitudes and box bounds in one frame: -180..180, or 0..360 for a box across 180E."""
    wrap = lambda a: ((np.asarray(a, dtype=np.float64) + 180.0) % 360.0) - 180.0
    if lon_max - lon_min >= 360.0:
        return wrap(lon), -180.0, 180.0
    a, b = float(wrap(lon_min)), float(wrap(lon_max))
    if lon_max == 180.0:
        b = 180.0
    if a <= b:
        return wrap(lon), a, b
    return np.mod(lon, 360.0), a % 360.0, b % 360.0  # crosses the antimeridian


#: Cells (lat x lon x depth levels read) open_netcdf reads at most, unless told otherwise.
DEFAULT_MAX_CELLS = 16_000_000
#: Salinity outside this range (psu) is refused as corrupt or as an undeclared fill value.
SALINITY_RANGE = (0.0, 45.0)

_DEGREE_UNITS = {
    "lat": ("degrees_north", "degree_north", "degrees_n", "degree_n", "degreesn", "degrees", "degree", "deg"),
    "lon": ("degrees_east", "degree_east", "degrees_e", "degree_e", "degreese", "degrees", "degree", "deg"),
}


def _looks_geographic(cname, attrs) -> bool:
    """A variable that by its name, standard_name or units holds latitudes or longitudes."""
    return (str(cname).lower() in _LAT_NAMES + _LON_NAMES or attrs.get("standard_name") in ("latitude", "longitude")
            or str(attrs.get("units", "")).lower() in _DEGREE_UNITS["lat"][:5] + _DEGREE_UNITS["lon"][:5])


_REGRID = ("open_netcdf reads regular latitude/longitude grids (1-D coordinates); regrid the file "
           "first (e.g. `cdo remapbil` or xESMF onto a regular grid)")


def _check_regular_grid(ds, da, variable, lat_dim, lon_dim, name):
    """Refuse a curvilinear grid (2-D latitude/longitude) or axes without degree coordinates."""
    for cname, c in {**ds.coords, **da.coords}.items():
        if c.ndim >= 2 and _looks_geographic(cname, c.attrs):
            raise ValueError(
                f"{name}: {variable!r} is on a curvilinear grid: coordinate {cname!r} is {c.ndim}-D "
                f"{tuple(c.dims)}, so its indices are not degrees. {_REGRID}")
    # NEMO-style files keep nav_lat/nav_lon as data variables without a `coordinates` attribute
    # that would make them coordinates: the 1-D y/x beside them are mere indices.
    for cname, c in ds.data_vars.items():
        if (cname != variable and c.ndim >= 2 and {lat_dim, lon_dim} & set(c.dims)
                and _looks_geographic(cname, c.attrs)):
            raise ValueError(
                f"{name}: {variable!r} is on a curvilinear grid: variable {cname!r} holds 2-D "
                f"{'latitudes' if 'lat' in str(cname).lower() else 'coordinates'} {tuple(c.dims)}, so "
                f"the {lat_dim!r}/{lon_dim!r} axes are indices, not degrees. {_REGRID}")
    for dim, axis in ((lat_dim, "lat"), (lon_dim, "lon")):
        if dim not in da.coords:
            raise ValueError(f"{name}: dimension {dim!r} of {variable!r} has no coordinate values (only "
                             f"indices 0..{da.sizes[dim] - 1}), so its {axis}itudes are unknown")
        c = da.coords[dim]
        units = str(c.attrs.get("units", "")).strip().lower()
        if units and units not in _DEGREE_UNITS[axis]:
            raise ValueError(f"{name}: coordinate {dim!r} is in {units!r}, not degrees: a projected grid? "
                             "open_netcdf reads regular latitude/longitude grids")
        if not units and str(dim).lower() in ("x", "y") and c.ndim == 1 and c.size >= 2 and np.array_equal(
                np.asarray(c.values), np.arange(c.size)):
            raise ValueError(f"{name}: coordinate {dim!r} of {variable!r} has no units and holds the indices "
                             f"0..{c.size - 1}, not {axis}itudes: a curvilinear or projected grid? {_REGRID}; "
                             f"if they really are degrees, give {dim!r} units='{_DEGREE_UNITS[axis][0]}'")


def _check_axis(values: np.ndarray, dim: str, name: str, periodic: bool):
    """Coordinates must be finite and strictly monotonic (longitudes: modulo 360)."""
    if not np.isfinite(values).all():
        raise ValueError(f"{name}: coordinate {dim!r} holds {int((~np.isfinite(values)).sum())} "
                         "non-finite value(s)")
    if values.size < 2:
        return
    d = np.diff(values)
    if periodic and not ((d > 0).all() or (d < 0).all()):
        d = (d + 180.0) % 360.0 - 180.0  # e.g. 170, 175, 180, -175: monotonic across 180E
    dup = np.nonzero(d == 0)[0]
    if dup.size:
        i = int(dup[0])
        raise ValueError(f"{name}: coordinate {dim!r} repeats {values[i]:g} at indices {i} and {i + 1} "
                         f"({dup.size} repeat(s)): which cell is meant is ambiguous")
    if not ((d > 0).all() or (d < 0).all()):
        i = int(np.nonzero(np.sign(d) != np.sign(d[0]))[0][0])
        around = ", ".join(f"{x:g}" for x in values[max(i - 1, 0):i + 2])
        raise ValueError(f"{name}: coordinate {dim!r} is not monotonic: it turns at index {i} "
                         f"(... {around} ...); sort the file along {dim!r}")


def _check_latitudes(lat: np.ndarray, dim: str, name: str):
    """Latitudes lie in -90..90 degrees; a file beyond that is not in degrees north (or is corrupt)."""
    bad = np.abs(lat) > 90.0
    if bad.any():
        raise ValueError(f"{name}: coordinate {dim!r} holds {int(bad.sum())} latitude(s) beyond -90..90 "
                         f"degrees (e.g. {lat[bad][0]:g}): not degrees north, or a corrupt axis. "
                         "open_netcdf reads regular latitude/longitude grids")


def _valid_bounds(attrs: dict, encoding: dict):
    """``(low, high)`` from CF ``valid_min``/``valid_max``/``valid_range`` in the decoded units."""
    lo = hi = None
    if "valid_range" in attrs:
        r = np.asarray(attrs["valid_range"], dtype=np.float64).ravel()
        if r.size == 2:
            lo, hi = float(r[0]), float(r[1])
    if "valid_min" in attrs:
        lo = float(np.asarray(attrs["valid_min"], dtype=np.float64).ravel()[0])
    if "valid_max" in attrs:
        hi = float(np.asarray(attrs["valid_max"], dtype=np.float64).ravel()[0])
    # CF: for packed data the valid bounds are in the packed (stored) units
    scale = float(np.asarray(encoding.get("scale_factor", 1.0)).ravel()[0])
    offset = float(np.asarray(encoding.get("add_offset", 0.0)).ravel()[0])
    if "scale_factor" in encoding or "add_offset" in encoding:
        lo = None if lo is None else lo * scale + offset
        hi = None if hi is None else hi * scale + offset
        if lo is not None and hi is not None and lo > hi:
            lo, hi = hi, lo
    return lo, hi


def _mask_invalid(layer: np.ndarray, vlo, vhi) -> np.ndarray:
    """NaN where one depth level holds netCDF's default fill (beyond 1e20 in magnitude) or a value
    outside ``valid_min``/``valid_max``; applied per level, before any interpolation in depth."""
    bad = np.abs(layer) > 1e20
    if vlo is not None:
        bad |= layer < vlo
    if vhi is not None:
        bad |= layer > vhi
    return np.where(bad, np.nan, layer)


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _check_netcdf_file(path: Path) -> None:
    """Refuse what no NetCDF library should open: nothing there, a FIFO, device or folder
    (refused without opening it: opening a FIFO blocks), an empty file, and a file that is
    neither NetCDF-3 (``CDF\\x01``, ``\\x02``, ``\\x05``) nor HDF5 (NetCDF-4) by its first bytes."""
    try:
        st = regular_file(path, "NetCDF file")
    except FileNotFoundError:
        raise FileNotFoundError(f"no such NetCDF file: {path}") from None
    if st.st_size == 0:
        raise ValueError(f"NetCDF file {path} is empty (0 bytes): an interrupted download or copy?")
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    with os.fdopen(fd, "rb") as f:
        head = f.read(8)
        if head[:3] == b"CDF" and head[3:4] in (b"\x01", b"\x02"):
            return _check_classic_complete(path)
        if head[:4] == b"CDF\x05":  # 64-bit data (CDF-5): no header check here
            return
        offset = 0  # the HDF5 superblock sits at 0, 512, 1024, 2048, ... (after a user block)
        while offset + 8 <= st.st_size and offset <= 1 << 24:
            f.seek(offset)
            if f.read(8) == _HDF5_SIGNATURE:
                return
            offset = 512 if offset == 0 else 2 * offset
    raise ValueError(f"{path} is not a NetCDF file: it starts with {head!r}, neither 'CDF' (NetCDF-3) nor "
                     "the HDF5 signature (NetCDF-4)")


def _check_classic_complete(path: Path) -> None:
    """A NetCDF-3 file must hold every byte its header declares: the netCDF library reads a
    truncated tail as fill values or zeros without a word. scipy's reader maps the variables
    (no data is read) and fails where the file is too short."""
    import warnings

    from scipy.io import netcdf_file

    with open(path, "rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            nc = netcdf_file(fh, mmap=True)
        except (ValueError, IndexError, TypeError, OSError, EOFError):
            raise ValueError(f"NetCDF file {path} is shorter than its header declares, or corrupt "
                             f"({path.stat().st_size} bytes): truncated? Download or copy it again") from None
        nc.close()


def _unreadable(path: Path, e: Exception) -> str:
    reason = (getattr(e, "strerror", None) or str(e) or type(e).__name__).splitlines()[0]
    return (f"NetCDF file {path} could not be read ({reason}): truncated or corrupt? "
            "Download or copy it again")


def _check_plausible(v: np.ndarray, lat, lon, rng, name, variable, units):
    lo, hi = rng
    bad = np.isfinite(v) & ((v < lo) | (v > hi))
    if not bad.any():
        return
    ia, io = np.nonzero(bad)
    first = ", ".join(f"{v[a, o]:g} at ({lat[a]:g}N, {lon[o]:g}E)" for a, o in list(zip(ia, io))[:3])
    raise ValueError(
        f"{name}: {int(bad.sum())} value(s) of {variable!r} lie outside the plausible range "
        f"{lo:g}..{hi:g} {units} (first: {first}). An undeclared fill value (e.g. -9999 without "
        "_FillValue or missing_value)? Declare it in the file, or pass plausible_range=(low, high) "
        "(field.plausible_range in the app), or None to accept any value")


def open_netcdf(path: str | os.PathLike[str], variable: str = "s_an", depth: float | None = 25,
                bbox: tuple[float, float, float, float] | None = None,
                time_index: int | None = None, units: str = "psu",
                plausible_range: tuple[float, float] | str | None = "auto",
                max_cells: int | None = DEFAULT_MAX_CELLS) -> GriddedField:
    """Read one depth of a gridded NetCDF field (World Ocean Atlas layout) as a :class:`GriddedField`.

    Parameters
    ----------
    path : a WOA13/18/23 file or any CF-like file with ``variable(time?, depth?, lat, lon)``.
    variable : the data variable (WOA: ``s_an`` objectively analysed salinity, ``s_mn`` the
        statistical mean, ...).
    depth : metres. A standard level is read as is; a depth between two levels is their linear
        interpolation in depth (a cell that is NaN, or invalid, at either level stays NaN);
        outside the levels raises. ``None`` for a variable without a depth axis (or with a
        single level, which is then read as is).
    bbox : ``(lat_min, lat_max, lon_min, lon_max)`` in degrees, inclusive bounds on the cell
        centres; longitudes in -180..180 or 0..360 in either the file or the box
        (``lon_min > lon_max`` after wrapping is a box across 180E). ``None``: the whole grid.
    time_index : index along the time axis (any axis besides latitude, longitude and depth)
        where it is longer than 1 (monthly/seasonal files): required there, negative indices
        count from the end. A length-1 time axis (annual WOA files) is taken as is (0 or -1 may
        be passed); a ``time_index`` for a file without a time axis is refused.
    units : the returned field's units label; the file's own ``units`` is in ``meta``.
    plausible_range : ``(low, high)``: refuse (ValueError, with the count and the first
        locations) a box holding finite values outside it, typically a fill value the file does
        not declare; ``"auto"`` (default): :data:`SALINITY_RANGE` (0..45) when ``units`` is
        ``"psu"``, else no check; ``None``: no check.
    max_cells : refuse, before reading any data, a selection of more than this many cells
        (latitudes x longitudes x depth levels read; default :data:`DEFAULT_MAX_CELLS`);
        ``None`` for no budget. The memory limit of :mod:`torchfield.memory` applies as well.

    Fill values become NaN, on each depth level before interpolating: xarray's CF decoding of
    ``_FillValue``/``missing_value``, values outside ``valid_min``/``valid_max``/``valid_range``
    (in packed units for packed data, as CF says), and values beyond 1e20 in magnitude
    (netCDF's default fill for files lacking the attribute). Refused, with what to do, as a
    one-line ``ValueError`` naming the file: a path that is not a regular file (a FIFO, device
    or folder, refused without opening it), an empty file, a file that is not NetCDF, a
    truncated or corrupt one; curvilinear grids (2-D latitude/longitude, as coordinates or as
    data variables such as NEMO's ``nav_lat``), axes without degree coordinates, latitudes
    beyond +-90, duplicated or non-monotonic coordinates, a selection over the cell budget.
    """
    xr = _import_xarray()
    path = Path(path)
    _check_netcdf_file(path)
    depth = _check_depth(depth, allow_none=True)
    bbox = _check_bbox(bbox)
    if time_index is not None and (isinstance(time_index, bool) or not isinstance(time_index, (int, np.integer))):
        raise TypeError(f"time_index must be an integer index along the file's time axis, got {time_index!r}")
    try:
        # decode_times=False: WOA's "months since 1955-01-01" on a 360_day calendar need not decode.
        with xr.open_dataset(path, decode_times=False) as ds:
            return _read_netcdf(ds, path, variable, depth, bbox, time_index, units, plausible_range, max_cells)
    except (OSError, RuntimeError) as e:  # netCDF4/HDF5: "NetCDF: HDF error", "Invalid argument", ...
        raise ValueError(_unreadable(path, e)) from None
    except ValueError as e:
        if "did not find a match in any of xarray's currently installed IO backends" in str(e):
            raise ValueError(f"{path} is not a NetCDF file xarray can read (no installed engine recognises "
                             "it): truncated or corrupt?") from None
        raise


def _read_netcdf(ds, path: Path, variable, depth, bbox, time_index, units, plausible_range, max_cells):
    if variable not in ds.data_vars:
        raise KeyError(f"variable {variable!r} not in {path.name}; data variables: {sorted(ds.data_vars)}")
    da = ds[variable]
    lat_dim = _find_dim(da, _LAT_NAMES, ("degrees_north", "degree_north", "degrees_n"), "latitude")
    lon_dim = _find_dim(da, _LON_NAMES, ("degrees_east", "degree_east", "degrees_e"), "longitude")
    if lat_dim is None or lon_dim is None:
        raise ValueError(f"{variable!r} has dims {da.dims}; could not tell which are latitude and longitude")
    _check_regular_grid(ds, da, variable, lat_dim, lon_dim, path.name)
    depth_dim = _find_dim(da, _DEPTH_NAMES, (), "depth")
    if depth_dim in (lat_dim, lon_dim):
        depth_dim = None
    attrs = dict(da.attrs)
    encoding = dict(da.encoding)
    title = str(ds.attrs.get("title", ""))
    empty = [d for d in da.dims if da.sizes[d] == 0]
    if empty:
        raise ValueError(f"{path.name}: {variable!r} holds no data: its axis {empty[0]!r} has length 0")
    # Remaining axes (time, ...): length 1 is squeezed, one longer axis is chosen by time_index.
    extra = [d for d in da.dims if d not in (lat_dim, lon_dim, depth_dim)]
    long_axes = [d for d in extra if da.sizes[d] > 1]
    if len(long_axes) > 1:
        raise ValueError(f"{path.name}: {variable!r} has {len(long_axes)} axes besides latitude, longitude and "
                         f"depth longer than 1 ({', '.join(f'{d!r} of {da.sizes[d]}' for d in long_axes)}); "
                         "open_netcdf selects along one time axis only: extract the slice first "
                         "(e.g. `cdo seltimestep` or `ncks -d`)")
    if time_index is not None and not extra:
        raise ValueError(f"{path.name}: {variable!r} has no time axis (dims {da.dims}), but time_index="
                         f"{time_index} was given; pass time_index=None (field.time_index=null in the app)")
    sel = {}
    for dim in extra:
        size = da.sizes[dim]
        if time_index is None:
            if size > 1:
                raise ValueError(
                    f"{path.name}: {variable!r} has a time axis {dim!r} of length {size} (e.g. monthly or "
                    f"seasonal fields); choose one with time_index=0..{size - 1} (field.time_index in the app)")
            sel[dim] = 0
        else:
            if not -size <= time_index < size:
                raise IndexError(f"{path.name}: time_index {time_index} is out of range for the time axis "
                                 f"{dim!r} of length {size} (valid: {-size}..{size - 1})")
            sel[dim] = int(time_index)
    da = da.isel(sel)
    levels, weights = None, None
    if depth_dim is not None:
        levels = np.asarray(da[depth_dim].values, dtype=np.float64)
        if depth is None and levels.size == 1:
            depth, weights = float(levels[0]), [(0, 1.0)]
        elif depth is None:
            raise ValueError(f"{path.name}: {variable!r} has a depth axis {depth_dim!r} with {levels.size} levels "
                             f"({levels.min():g}..{levels.max():g} m); pass depth= in metres (field.depth in the app)")
        else:
            weights = _depth_weights(levels, depth)
    elif depth is not None:
        raise ValueError(f"{path.name}: {variable!r} has no depth axis (dims {da.dims}), so depth={depth:g} cannot "
                         "be chosen; pass depth=None (field.depth=null in the app)")
    lat = np.asarray(da[lat_dim].values, dtype=np.float64)
    lon = np.asarray(da[lon_dim].values, dtype=np.float64)
    _check_axis(lat, lat_dim, path.name, periodic=False)
    _check_latitudes(lat, lat_dim, path.name)
    _check_axis(lon, lon_dim, path.name, periodic=True)
    lat_min, lat_max, lon_min, lon_max = (
        (-90.0, 90.0, -180.0, 180.0) if bbox is None else tuple(float(b) for b in bbox))
    if lat_min > lat_max:
        raise ValueError(f"bbox lat_min {lat_min:g} > lat_max {lat_max:g}; bbox is (lat_min, lat_max, lon_min, lon_max)")
    lon_f, a, b = _lon_frame(lon, lon_min, lon_max)
    ila = np.nonzero((lat >= lat_min) & (lat <= lat_max))[0]
    ilo = np.nonzero((lon_f >= a) & (lon_f <= b))[0]
    if ila.size < 2 or ilo.size < 2:
        raise ValueError(
            f"bbox {bbox} selects {ila.size} latitude(s) x {ilo.size} longitude(s) of {path.name} "
            f"(file: lat {lat.min():g}..{lat.max():g}, lon {lon.min():g}..{lon.max():g}); "
            "a field needs at least 2 x 2 cell centres")
    ilo = ilo[np.argsort(lon_f[ilo], kind="stable")]
    ila = ila[np.argsort(lat[ila], kind="stable")]
    # Files holding both 0 and 360 (or -180 and 180) repeat a column: keep the first.
    _, first = np.unique(lon_f[ilo], return_index=True)
    ilo = ilo[np.sort(first)]
    cells = int(ila.size) * int(ilo.size) * (1 if weights is None else len(weights))
    levels_note = "" if weights is None else f" x {len(weights)} depth level(s)"
    if max_cells is not None and cells > max_cells:
        raise ValueError(
            f"{path.name}: the box selects {ila.size} latitudes x {ilo.size} longitudes{levels_note} "
            f"= {cells} cells, more than max_cells={max_cells}; pass a smaller bbox "
            "(field.bbox in the app), or a larger max_cells if the machine can hold it")

    check_memory(cells * 8 * 2, f"reading {cells} cells of {variable!r} from {path.name}",
                 hint="pass a smaller bbox")
    da = da.isel({lat_dim: ila, lon_dim: ilo})
    vlo, vhi = _valid_bounds(attrs, encoding)
    if weights is None:
        v = _mask_invalid(np.asarray(da.transpose(lat_dim, lon_dim).values, dtype=np.float64), vlo, vhi)
    else:
        # Validity per level, then the interpolation: -1 (invalid) at 20 m and 36 at 30 m must
        # give NaN at 25 m, not a plausible-looking 17.5.
        v = 0.0
        for idx, w in weights:
            layer = np.asarray(da.isel({depth_dim: idx}).transpose(lat_dim, lon_dim).values, dtype=np.float64)
            v = v + w * _mask_invalid(layer, vlo, vhi)
    lat_sel, lon_sel = lat[ila], lon_f[ilo]
    if plausible_range == "auto":
        plausible_range = SALINITY_RANGE if units == "psu" else None
    if plausible_range is not None:
        _check_plausible(v, lat_sel, lon_sel, tuple(float(x) for x in plausible_range), path.name,
                         variable, units)
    if np.isnan(v).all():
        raise ValueError(f"bbox {bbox} of {path.name} holds only land / no-data cells"
                         + ("" if depth is None else f" at {depth:g} m"))
    meta = {
        "path": str(path), "variable": variable, "depth_m": None if depth is None else float(depth),
        "levels_used": None if weights is None else [(float(levels[i]), float(w)) for i, w in weights],
        "bbox": bbox, "file_units": attrs.get("units"), "long_name": attrs.get("long_name"),
        "title": title, "land_cells": int(np.isnan(v).sum()),
    }
    if weights is not None and len(weights) == 2:
        meta["interpolation"] = (f"{float(depth):g} m is not a level of the file: linear interpolation in "
                                 f"depth between {levels[weights[0][0]]:g} m and {levels[weights[1][0]]:g} m")
    return GriddedField(lat_sel, lon_sel, v, units=units, meta=meta)
