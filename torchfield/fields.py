"""Scalar fields sampled at robot positions (SPEC §6)."""

from __future__ import annotations

import numpy as np
import torch

from .errors import ModelWarning

__all__ = ["GriddedField", "gaussian_field"]


def gaussian_field(positions: torch.Tensor | np.ndarray, center: tuple[float, float] = (0.5, 0.5),
                   width: float = 0.15, amplitude: float = 1.0,
                   dtype: torch.dtype = torch.float64, domain=None) -> torch.Tensor:
    """``f(p) = amplitude * exp(-|p - c|^2 / (2 w^2))`` at ``positions`` (..., 2) -> (...).

    ``center`` and ``width`` are on the unit square (SPEC §1), the default being the paper's
    test bump: without ``domain``, ``c = center`` and ``w = width`` in the units of the
    positions, which suits positions on the unit square only (the networks' default).

    ``domain``: the area the unit square stands for, ``(x_min, x_max, y_min, y_max)`` in the
    positions' units (e.g. metres), or ``"positions"`` for the positions' bounding box. Then
    ``c = (x_min + center[0] (x_max - x_min), y_min + center[1] (y_max - y_min))`` and
    ``w = width * max(x_max - x_min, y_max - y_min)``: the same bump on a swarm's own area.
    ``domain=(0, 1, 0, 1)`` gives the unit-square values exactly.

    Warns (:class:`~torchfield.errors.ModelWarning`) without ``domain`` for positions far off
    the unit square (beyond [-1, 2]^2), where the bump would be nearly 0 everywhere.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> tf.gaussian_field(torch.tensor([[0.5, 0.5], [0.65, 0.5]]))
    tensor([1.0000, 0.6065], dtype=torch.float64)
    >>> tf.gaussian_field(torch.tensor([[200.0, 150.0], [260.0, 150.0]]), domain=(0, 400, 0, 300))
    tensor([1.0000, 0.6065], dtype=torch.float64)
    """
    p = torch.as_tensor(positions, dtype=dtype)
    if p.shape[-1:] != (2,):
        raise ValueError(f"positions must have shape (..., 2), got {tuple(p.shape)}")
    if not width > 0:
        raise ValueError(f"width must be > 0, got {width}")
    if domain is None:
        if p.numel() and bool(((p < -1) | (p > 2)).any()):
            import warnings

            lo, hi = p.reshape(-1, 2).amin(0).tolist(), p.reshape(-1, 2).amax(0).tolist()
            warnings.warn(f"gaussian_field: positions span x {lo[0]:g}..{hi[0]:g}, y {lo[1]:g}..{hi[1]:g}, "
                          "far off the unit square its center and width are given on; pass "
                          "domain='positions' (or the area's (x_min, x_max, y_min, y_max))",
                          ModelWarning, stacklevel=2)
        c = torch.as_tensor(center, dtype=dtype, device=p.device)
        return amplitude * torch.exp(-((p - c) ** 2).sum(-1) / (2 * width**2))
    if isinstance(domain, str):
        if domain != "positions":
            raise ValueError(f"domain must be 'positions' or (x_min, x_max, y_min, y_max), got {domain!r}")
        flat = p.reshape(-1, 2)
        box: tuple[float, ...] = (float(flat[:, 0].min()), float(flat[:, 0].max()),
                                  float(flat[:, 1].min()), float(flat[:, 1].max()))
    else:
        box = tuple(float(v) for v in domain)
        if len(box) != 4:
            raise ValueError(f"domain must be (x_min, x_max, y_min, y_max), got {domain!r}")
    x0, x1, y0, y1 = box
    span = max(x1 - x0, y1 - y0)
    if not (np.isfinite(box).all() and x1 >= x0 and y1 >= y0 and span > 0):
        raise ValueError(f"domain {box} must be a finite box of positive size (x_min <= x_max, "
                         "y_min <= y_max)")
    c = torch.tensor([x0 + center[0] * (x1 - x0), y0 + center[1] * (y1 - y0)], dtype=dtype,
                     device=p.device)
    w = width * span
    return amplitude * torch.exp(-((p - c) ** 2).sum(-1) / (2 * w**2))


# ----------------------------------------------------------------------------- gridded fields

_LAND_MODES = ("error", "nearest")

# A query within this many cells of a grid node is read at the node itself. Positions go
# through ``lon0 + x * (lon1 - lon0)`` and back, which costs a few ulps; without the snap a
# robot placed on one of the data's own cell centres would read a 1e-16 blend of two cells
# instead of the stored value. 1e-9 of a 1-degree cell is 0.1 mm: physically nothing.
_SNAP_CELLS = 1e-9


def _axis(a, what: str) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(a, dtype=np.float64))
    if t.dim() != 1 or t.numel() < 2:
        raise ValueError(f"{what} must be a 1-D array of at least 2 cell centres, got shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{what} contains NaN or inf coordinates")
    if not (t[1:] > t[:-1]).all():
        raise ValueError(f"{what} must be strictly increasing (south to north / west to east); "
                         f"got {t[:5].tolist()}{' ...' if t.numel() > 5 else ''}")
    return t


class GriddedField:
    """A scalar field on a regular lat/lon grid of cell centres (SPEC §6), e.g. salinity in psu.

    Parameters
    ----------
    lat : (ny,) strictly increasing cell-centre latitudes, degrees north.
    lon : (nx,) strictly increasing cell-centre longitudes, degrees east.
    values : (ny, nx) field values indexed ``[lat, lon]``; NaN marks land / no data.
        Stored as float64 (float32 data upcast exactly).
    units : label of the values (``"psu"`` for salinity).
    meta : free-form provenance (product, depth, citation, ...), kept as a dict.

    The unit square of the robot positions maps linearly onto the box spanned by the first
    and last cell centres: ``lon = lon[0] + x (lon[-1] - lon[0])``,
    ``lat = lat[0] + y (lat[-1] - lat[0])`` (x west to east, y south to north).

    Examples
    --------
    >>> import torchfield as tf
    >>> f = tf.GriddedField([10.0, 11.0], [-50.0, -49.0], [[35.0, 36.0], [37.0, 38.0]])
    >>> f.extent
    (-50.0, -49.0, 10.0, 11.0)
    >>> f.at([[0.5, 0.5], [0.0, 1.0]])
    tensor([36.5000, 37.0000], dtype=torch.float64)
    """

    def __init__(self, lat: torch.Tensor | np.ndarray, lon: torch.Tensor | np.ndarray,
                 values: torch.Tensor | np.ndarray, units: str = "psu", meta: dict | None = None) -> None:
        self.lat = _axis(lat, "lat")
        self.lon = _axis(lon, "lon")
        v = torch.as_tensor(np.asarray(values, dtype=np.float64))
        shape = (self.lat.numel(), self.lon.numel())
        if tuple(v.shape) != shape:
            raise ValueError(f"values must have shape (len(lat), len(lon)) = {shape}, got {tuple(v.shape)}")
        if torch.isinf(v).any():
            raise ValueError(f"values contain {int(torch.isinf(v).sum())} inf entries; only NaN may mark land")
        if torch.isnan(v).all():
            raise ValueError("values are all NaN: the grid holds no ocean (data) cell")
        self.values = v
        self.units = str(units)
        self.meta = dict(meta or {})

    # ------------------------------------------------------------------ description
    @property
    def shape(self) -> tuple[int, ...]:
        """``(ny, nx)``."""
        return tuple(self.values.shape)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(lon_min, lon_max, lat_min, lat_max)`` of the cell centres: the box the unit square maps to
        (the ``extent`` argument of :func:`torchfield.plots.plot_field_comparison`)."""
        return (float(self.lon[0]), float(self.lon[-1]), float(self.lat[0]), float(self.lat[-1]))

    @property
    def land(self) -> torch.Tensor:
        """(ny, nx) bool, True on land / no-data (NaN) cells."""
        return torch.isnan(self.values)

    def __repr__(self) -> str:
        ny, nx = self.shape
        lon0, lon1, lat0, lat1 = self.extent
        return (f"GriddedField({ny}x{nx}, lat {lat0:g}..{lat1:g}, lon {lon0:g}..{lon1:g}, "
                f"units={self.units!r}, land cells={int(self.land.sum())})")

    # ------------------------------------------------------------------ land filling
    def filled(self) -> GriddedField:
        """A copy whose NaN cells take the value of the nearest ocean cell.

        Nearest in grid-index space (Euclidean; for a uniform 1-degree grid that is degrees of
        lat/lon), via ``scipy.ndimage.distance_transform_edt``; equidistant ties are broken
        by scipy's scan order. Ocean cells are unchanged.
        """
        land = self.land
        if not land.any():
            return GriddedField(self.lat, self.lon, self.values.clone(), self.units, self.meta)
        from scipy.ndimage import distance_transform_edt

        _, (ii, jj) = distance_transform_edt(land.numpy(), return_indices=True)
        v = self.values.numpy()[ii, jj]
        return GriddedField(self.lat, self.lon, v, self.units,
                            dict(self.meta, land_filled="nearest ocean cell"))

    # ------------------------------------------------------------------ sampling
    def _fractional(self, q: torch.Tensor, axis: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Left node index (long) and weight of the right node in [0, 1] for coordinates ``q``."""
        n = axis.numel()
        i = (torch.searchsorted(axis, q, right=True) - 1).clamp(0, n - 2)
        u = i + (q - axis[i]) / (axis[i + 1] - axis[i])  # fractional index
        r = u.round()
        u = torch.where((u - r).abs() <= _SNAP_CELLS, r, u)
        i = u.floor().long().clamp(0, n - 2)
        return i, u - i

    def at(self, positions: torch.Tensor | np.ndarray, land: str = "error") -> torch.Tensor:
        """Bilinear values at robot ``positions`` (..., 2) on the unit square -> (...) float64.

        ``land="error"`` (default) raises ``ValueError`` naming the lat/lon of the NaN cells a
        robot's value would draw on; ``land="nearest"`` first fills every NaN cell from the
        nearest ocean cell (:meth:`filled`), then interpolates.
        """
        if land not in _LAND_MODES:
            raise ValueError(f"land must be one of {_LAND_MODES}, got {land!r}")
        p = torch.as_tensor(positions, dtype=torch.float64)
        if p.shape[-1:] != (2,):
            raise ValueError(f"positions must have shape (..., 2), got {tuple(p.shape)}")
        if not torch.isfinite(p).all():
            raise ValueError("positions contain NaN or inf")
        outside = (p < 0) | (p > 1)
        if outside.any():
            bad = p[outside.any(-1)]
            raise ValueError(f"{bad.shape[0]} position(s) lie outside the unit square [0, 1]^2, which maps "
                             f"onto the grid's box; first: {bad[0].tolist()}")
        grid = self.filled() if land == "nearest" else self
        lead = p.shape[:-1]
        p = p.reshape(-1, 2)
        lon0, lon1, lat0, lat1 = grid.extent
        qlon = lon0 + p[:, 0] * (lon1 - lon0)
        qlat = lat0 + p[:, 1] * (lat1 - lat0)
        j, tx = grid._fractional(qlon, grid.lon)
        i, ty = grid._fractional(qlat, grid.lat)
        V = grid.values
        corners = [(i, j, (1 - ty) * (1 - tx)), (i, j + 1, (1 - ty) * tx),
                   (i + 1, j, ty * (1 - tx)), (i + 1, j + 1, ty * tx)]
        out = torch.zeros(p.shape[0], dtype=torch.float64)
        bad = torch.zeros_like(V, dtype=torch.bool)
        for ci, cj, w in corners:
            v = V[ci, cj]
            used = w != 0
            # A zero weight must not let a neighbouring NaN (land) poison the value: 0 * NaN = NaN.
            out = out + torch.where(used, w * torch.nan_to_num(v), torch.zeros_like(w))
            hit = used & torch.isnan(v)
            bad[ci[hit], cj[hit]] = True
        if bad.any():
            cells = bad.nonzero().tolist()
            names = ", ".join(f"({float(self.lat[a]):g}N, {float(self.lon[b]):g}E)" for a, b in cells[:10])
            more = f" and {len(cells) - 10} more" if len(cells) > 10 else ""
            raise ValueError(f"robots fall on {len(cells)} land / no-data (NaN) cell(s) at (lat, lon) "
                             f"{names}{more}; pass land='nearest' to fill them from the nearest ocean cell")
        return out.reshape(lead)
