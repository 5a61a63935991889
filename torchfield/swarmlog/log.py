"""A swarm's own log in memory (SPEC §13): robots and their positions, links (or links that
come and go), the accessible robots' timestamped samples, and the units of each.

:class:`SwarmLog` turns it into what the library takes: :attr:`SwarmLog.network` (a
:class:`~torchfield.Network`, or a :class:`~torchfield.Schedule` when links carry
``t_on``/``t_off``), :meth:`SwarmLog.observer` and :attr:`SwarmLog.y`, so that
``tf.reconstruct(log.observer(), log.y, lam=...)`` runs as on any observer. Robots are indexed
in the order of ``robots.csv``; ``y``'s columns are the accessible robots in that order.

Which sample model the observer uses (:meth:`SwarmLog.model`):

* ``"grid"``: every sample time is ``m / rate`` (to a relative 1e-9) for the nominal rate of
  ``swarm.json`` (or, without one, the rate of the smallest gap between sample times, when the
  grid it gives is at most 10 times the number of samples): the observer of SPEC §2 on that grid,
  and a sample not received is a NaN of ``y`` (SPEC §9's mask: its neighbours keep the grid's
  trapezoid weights). This is exactly ``tf.Observer(net, accessible, T=M / rate, rate=rate)``.
* ``"times"``: each robot's own times with its own trapezoid weights (SPEC §13),
  ``tf.Observer(net, accessible, times=...)`` and ``y`` on the union of the times.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from .. import export
from ..networks import from_edges
from ..observer import Observer
from ..sampling import union_grid
from ..schedule import switching
from . import csvio, netcdfio
from . import units as units_mod
from . import validate as V
from .meta import META_KEYS, parse_meta  # noqa: F401  (META_KEYS re-exported)
from .validate import SwarmLogError, Table

__all__ = ["SwarmLog", "SwarmLogError"]

#: A sample time is on the grid ``m / rate`` when ``|t rate - m| <= GRID_TOL max(m, 1)``.
GRID_TOL = 1e-9
#: Without a nominal rate, the inferred grid is used only if it has at most this many cells
#: per received sample (else the per-robot times are).
INFERRED_GRID_MAX_FILL = 10

@dataclass(eq=False)
class SwarmLog:
    """A swarm's log (SPEC §13). Build it with :func:`torchfield.read_swarm` or
    :meth:`from_arrays`; the arrays are checked there, not here.

    Attributes
    ----------
    robots : (N,) str robot ids, in ``robots.csv`` order (robot index i is ``robots[i]``).
    coords : (N, 2) float64 positions as given: x, y in metres, or lat, lon in degrees.
    position_units : ``"m"`` or ``"degrees"``.
    accessible : (k,) int64 indices of the robots that are read, ascending.
    links : (E, 2) int64 robot indices; ``weights`` (E,) rates in 1/s; ``t_on``, ``t_off``
        (E,) seconds (``inf``: never off) or None for links present throughout.
    sample_robot, sample_time, sample_value : (S,) the samples in long form, grouped by robot
        (then window), each robot's times increasing; times in s since the robots sampled the
        field, values in ``units``. ``sample_window`` (S,) int64 or None.
    quantity, units : what was sampled and its units (``"salinity"``, ``"psu"``).
    rate : nominal sampling rate in Hz, or None.
    provenance : free text; ``meta``: any further JSON-able description.
    """

    robots: np.ndarray
    coords: np.ndarray
    position_units: str
    accessible: np.ndarray
    links: np.ndarray
    weights: np.ndarray
    t_on: np.ndarray | None
    t_off: np.ndarray | None
    sample_robot: np.ndarray
    sample_time: np.ndarray
    sample_value: np.ndarray
    sample_window: np.ndarray | None = None
    quantity: str = "value"
    units: str = ""
    rate: float | None = None
    provenance: str = ""
    meta: dict = field(default_factory=dict)
    source: str = "arrays"
    _cache: dict = field(default_factory=dict, repr=False)

    # ------------------------------------------------------------------ description
    @property
    def n(self) -> int:
        return len(self.robots)

    @property
    def k(self) -> int:
        return len(self.accessible)

    @property
    def positions(self) -> torch.Tensor:
        """(N, 2) float64 positions in metres (x east, y north); degrees by
        :func:`torchfield.swarmlog.units.equirectangular` about the robots' centroid."""
        if "positions" not in self._cache:
            if self.position_units == "degrees":
                xy, origin = units_mod.equirectangular(self.coords[:, 0], self.coords[:, 1])
                self._cache["origin"] = origin
            else:
                xy = self.coords
            self._cache["positions"] = torch.as_tensor(np.array(xy, dtype=np.float64))
        return self._cache["positions"]

    @property
    def origin(self) -> tuple[float, float] | None:
        """``(lat0, lon0)`` (degrees) of the local metres, or None for positions in metres."""
        if self.position_units != "degrees":
            return None
        self.positions  # noqa: B018 -- computes the origin
        return self._cache["origin"]

    @property
    def windows(self) -> tuple[int, ...]:
        """The window labels of the samples (SPEC §12), ``(0,)`` without a ``window`` column."""
        if self.sample_window is None:
            return (0,)
        return tuple(int(w) for w in np.unique(self.sample_window))

    def _split(self, a: np.ndarray) -> list[np.ndarray]:
        self._single("per-robot series")
        bounds = np.searchsorted(self.sample_robot, self.accessible, side="left")
        ends = np.searchsorted(self.sample_robot, self.accessible, side="right")
        return [a[s:e] for s, e in zip(bounds, ends)]

    @property
    def times(self) -> list[np.ndarray]:
        """Each accessible robot's sample times (s), a list of k arrays in ``accessible`` order."""
        return self._split(self.sample_time)

    @property
    def values(self) -> list[np.ndarray]:
        """Each accessible robot's sample values (``units``), aligned with :attr:`times`."""
        return self._split(self.sample_value)

    def _single(self, what: str):
        if self.sample_window is not None and len(self.windows) > 1:
            raise ValueError(f"the log holds {len(self.windows)} windows of a changing field "
                             f"(SPEC §12); take the {what} of one: log.window(j) for j in "
                             f"{list(self.windows)[:5]}")

    def __repr__(self) -> str:
        return (f"SwarmLog({self.source}: N={self.n} robots ({self.position_units}), "
                f"{len(self.links)} links{' (switching)' if self.t_on is not None or self.t_off is not None else ''}, "
                f"k={self.k} read, {len(self.sample_time)} samples of {self.quantity}"
                f"{f' ({self.units})' if self.units else ''}"
                f"{f', {len(self.windows)} windows' if len(self.windows) > 1 else ''})")

    # ------------------------------------------------------------------ network
    @property
    def network(self):
        """The :class:`~torchfield.Network` of the links (positions in metres), or, when links
        carry ``t_on``/``t_off``, the :class:`~torchfield.Schedule` of the networks between
        consecutive switch times (SPEC §9)."""
        if "network" not in self._cache:
            self._cache["network"] = _network(self)
        return self._cache["network"]

    # ------------------------------------------------------------------ sample model
    def _grid(self, rate: float) -> np.ndarray | None:
        """Each sample's grid index ``m`` for ``t = m / rate``, or None off the grid."""
        idx = self.sample_time * rate
        m = np.rint(idx)
        if not (np.abs(idx - m) <= GRID_TOL * np.maximum(m, 1.0)).all():
            return None
        same = (self.sample_robot[1:] == self.sample_robot[:-1]) & (m[1:] == m[:-1])
        return None if same.any() else m.astype(np.int64)

    def _inferred_rate(self) -> float | None:
        t = np.unique(self.sample_time)
        if t.size < 2:
            return None
        h = float(np.diff(t).min())
        rate = float(f"{1.0 / h:.9g}")
        m = self._grid(rate)
        if m is None or (int(m.max()) + 1) * self.k > INFERRED_GRID_MAX_FILL * len(self.sample_time):
            return None
        return rate

    def model(self, rate: float | None = None) -> tuple[str, float | None]:
        """``("grid", rate)`` when every sample time lies on ``m / rate`` (``rate`` given, else
        the nominal rate, else the inferred one: module docstring), else ``("times", None)``."""
        self._single("sample model")
        key = ("model", rate)
        if key not in self._cache:
            r = rate if rate is not None else self.rate
            if r is not None and self._grid(float(r)) is None:
                if rate is not None:
                    raise ValueError(f"the sample times do not all lie on the grid m / {rate:g} Hz")
                r = None  # a nominal rate the times keep only roughly: their own times
            elif r is None:
                r = self._inferred_rate()
            self._cache[key] = ("grid", float(r)) if r is not None else ("times", None)
        return self._cache[key]

    def observer(self, model: str = "auto", rate: float | None = None, propagator: str = "auto",
                 dtype=torch.float64, device=None, **options):
        """The :class:`~torchfield.Observer` of this log (module docstring for the models).

        ``model``: ``"auto"`` (the grid where the times lie on one, else per-robot times),
        ``"grid"`` (an error off the grid) or ``"times"``. ``rate`` (Hz): the grid's rate in
        place of the nominal one. The rest as :class:`~torchfield.Observer`."""

        kind, r = self._resolve(model, rate)
        acc = torch.as_tensor(self.accessible)
        if kind == "grid":
            M = int(self._grid(r).max())
            if M < 1:
                raise ValueError("every sample is at t = 0: a reconstruction needs samples at two "
                                 "or more times")
            return Observer(self.network, acc, T=M / r, rate=r, propagator=propagator, dtype=dtype,
                            device=device, **options)
        return Observer(self.network, acc, times=self.times, propagator=propagator, dtype=dtype,
                        device=device, **options)

    def _resolve(self, model: str, rate: float | None) -> tuple[str, float | None]:
        if model not in ("auto", "grid", "times"):
            raise ValueError(f"model must be 'auto', 'grid' or 'times', got {model!r}")
        kind, r = self.model(rate)
        if model == "grid" and kind != "grid":
            raise ValueError("the sample times lie on no uniform grid (give the nominal rate in "
                             "swarm.json, or use model='times')")
        return ("times", None) if model == "times" else (kind, r)

    def series(self, model: str = "auto", rate: float | None = None, dtype=torch.float64) -> torch.Tensor:
        """The measured series of :meth:`observer` (same ``model``, ``rate``): (M+1, k), NaN
        where a robot has no sample (lost on the grid; another robot's time otherwise)."""
        kind, r = self._resolve(model, rate)
        if kind == "grid":
            m = self._grid(r)
            y = np.full((int(m.max()) + 1, self.k), np.nan)
            col = np.searchsorted(self.accessible, self.sample_robot)
            y[m, col] = self.sample_value
        else:
            _, y = union_grid(self.times, self.values)
            return torch.as_tensor(y).to(dtype)
        return torch.as_tensor(y, dtype=dtype)

    @property
    def y(self) -> torch.Tensor:
        """:meth:`series` of the default model: ``tf.reconstruct(log.observer(), log.y, ...)``."""
        if "y" not in self._cache:
            self._cache["y"] = self.series()
        return self._cache["y"]

    def received_fraction(self) -> float:
        """Received samples over the samples of the grid (1.0 for per-robot times: every sample
        of a robot's own times is one it has)."""
        kind, r = self.model()
        if kind != "grid":
            return 1.0
        return len(self.sample_time) / ((int(self._grid(r).max()) + 1) * self.k)

    # ------------------------------------------------------------------ results
    def to_xarray(self, result, posterior=None, attrs: dict | None = None):
        """A reconstruction (or posterior) of this log as an :class:`xarray.Dataset`
        (:func:`torchfield.to_xarray`) with the log's quantity, units, robot ids, positions in
        metres (and lat/lon for a log in degrees, with the projection stated) and provenance."""
        import re

        ids = np.asarray(self.robots, dtype=str).astype(object)
        extra: dict = {"robot_id": (ids, {"long_name": "robot id (robots.csv)"})}
        g = {"quantity": self.quantity, "position_units": "m", "swarm_log": self.source,
             "provenance": self.provenance, "sample_model": self.model()[0]}
        if self.position_units == "degrees":
            extra["lat"] = (self.coords[:, 0], {"standard_name": "latitude", "units": "degrees_north"})
            extra["lon"] = (self.coords[:, 1], {"standard_name": "longitude", "units": "degrees_east"})
            g["projection"] = units_mod.PROJECTION
            g["projection_origin_lat_lon"] = list(self.origin)
        slug = re.sub(r"\W+", "_", self.quantity.strip().lower()).strip("_")
        name = None if slug in ("", "value") or units_mod_is_psu(self.units) else slug
        obs = self.observer()
        return export.to_xarray(result, obs, posterior=posterior, units=self.units, name=name,
                         attrs={**g, **(attrs or {})}, position_units="m", robot_coords=extra)

    def write_estimate(self, path, result, posterior=None, attrs: dict | None = None) -> Path:
        """:meth:`to_xarray` written as CF-1.8 NetCDF (:func:`torchfield.write_netcdf`)."""

        return export.write_netcdf(path, self.to_xarray(result, posterior, attrs))

    # ------------------------------------------------------------------ parts
    def window(self, j: int) -> SwarmLog:
        """The log of window ``j`` alone (SPEC §12): its samples, the robots read in it."""
        if self.sample_window is None:
            if j != 0:
                raise ValueError(f"window {j}: the log has no window column (its one window is 0)")
            return self
        keep = self.sample_window == int(j)
        if not keep.any():
            raise ValueError(f"window {j}: no sample; the windows are {list(self.windows)[:10]}")
        read = np.unique(self.sample_robot[keep])
        return replace(self, accessible=read, sample_robot=self.sample_robot[keep],
                       sample_time=self.sample_time[keep], sample_value=self.sample_value[keep],
                       sample_window=None, _cache={})

    def select(self, robots) -> SwarmLog:
        """The same log with only ``robots`` read (ids or robot indices, each accessible)."""
        pick = []
        index = {r: i for i, r in enumerate(self.robots)}
        for r in np.atleast_1d(np.asarray(robots, dtype=object)):
            i = index.get(str(r)) if not isinstance(r, (int, np.integer)) else int(r)
            if i is None or not 0 <= i < self.n or i not in set(self.accessible.tolist()):
                raise ValueError(f"robot {r!r} is not an accessible robot of the log")
            pick.append(i)
        acc = np.unique(np.asarray(pick, dtype=np.int64))
        keep = np.isin(self.sample_robot, acc)
        return replace(self, accessible=acc, sample_robot=self.sample_robot[keep],
                       sample_time=self.sample_time[keep], sample_value=self.sample_value[keep],
                       sample_window=None if self.sample_window is None else self.sample_window[keep],
                       _cache={})

    # ------------------------------------------------------------------ files
    def write(self, path) -> Path:
        """Write the log as a folder (robots.csv, links.csv, samples.csv, swarm.json) or, for a
        path ending in ``.nc``, one CF-1.8 timeSeries NetCDF file; read back by
        :func:`torchfield.read_swarm` bit for bit. Returns the path."""
        path = Path(path)
        if path.suffix == ".nc":
            return netcdfio.write_netcdf(self, path)

        return csvio.write_folder(self, path)

    def meta_dict(self) -> dict:
        """What ``swarm.json`` holds."""
        d = {"quantity": self.quantity, "units": self.units, "position_units": self.position_units,
             "rate": self.rate, "provenance": self.provenance, "time_units": "s",
             "weight_units": "1/s"}
        if self.meta:
            d["meta"] = self.meta
        return d

    @classmethod
    def from_arrays(cls, positions, links, times, values, *, weights=None, t_on=None, t_off=None,
                    accessible=None, robots=None, windows=None, position_units: str = "m",
                    quantity: str = "value", units: str = "", rate: float | None = None,
                    provenance: str = "", meta: dict | None = None) -> SwarmLog:
        """A log from arrays in memory, checked as a file is.

        Parameters
        ----------
        positions : (N, 2) x, y in metres, or lat, lon in degrees (``position_units="degrees"``).
        links : (E, 2) robot indices.
        times, values : the samples: sequences of k arrays aligned with ``accessible`` (robot
            indices), or dicts ``{robot index: array}``; times in s, values in ``units``.
        weights : (E,) link weights in 1/s (default 1).
        t_on, t_off : (E,) seconds (``inf``: never off), for links that come and go.
        accessible : the robot index of each series (ascending order is not needed).
        robots : (N,) ids (default ``"0"`` ... ``"N-1"``).
        windows : optional, as ``times``: each sample's window (SPEC §12).
        position_units, quantity, units, rate, provenance, meta : as in ``swarm.json``.
        """
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 2:
            raise SwarmLogError(f"positions: expected (N, 2), got shape {pos.shape}")
        n = len(pos)
        pu = units_mod.position_units(position_units, "position_units")
        ids = np.array([str(i) for i in range(n)] if robots is None else
                       [str(r) for r in robots], dtype=object)
        if len(ids) != n:
            raise SwarmLogError(f"robots: {len(ids)} ids for {n} positions")
        changed = [i for i, r in enumerate(ids) if r != r.strip() or r in ("NA", "N/A", "null", "NaN")]
        if changed:  # a written log must read back as the same ids
            raise SwarmLogError(f"robots entry {changed[0]}: id {ids[changed[0]]!r} would not read "
                                "back from a CSV file as itself (surrounding spaces, or a word "
                                "that CSV readers take as missing); give ids without them")
        ids = V.robot_ids(V.Table("robots"), ids)
        if isinstance(times, dict):
            acc = list(times) if accessible is None else list(accessible)
            times = [times[a] for a in acc]
            values = [values[a] for a in acc]
            windows = None if windows is None else [windows[a] for a in acc]
        elif accessible is None:
            raise SwarmLogError("accessible: give the robot index of each series in times")
        else:
            acc = list(np.asarray(accessible).reshape(-1))
        if len(times) != len(acc) or len(values) != len(acc) or (windows is not None and len(windows) != len(acc)):
            raise SwarmLogError(f"times, values (and windows) need one array per accessible robot "
                                f"({len(acc)})")
        e = np.asarray(links).reshape(-1, 2) if np.size(links) else np.zeros((0, 2))
        cnt = [np.size(t) for t in times]
        if any(np.size(v) != c for v, c in zip(values, cnt)):
            raise SwarmLogError("values: each robot needs as many values as times")
        robot = np.repeat(np.asarray(acc, dtype=np.int64), cnt)
        cat = (lambda xs: np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1) for x in xs])
               if xs else np.zeros(0))
        flag = np.zeros(n, dtype=bool)
        flag[np.asarray(acc, dtype=np.int64)] = True
        return assemble(
            robots_t=Table("positions"), ids=ids, coords=pos, degrees=pu == "degrees", flag=flag,
            links_t=Table("links"), a=_index(Table("links"), e[:, 0], n),
            b=_index(Table("links"), e[:, 1], n),
            weight=np.ones(len(e)) if weights is None else np.asarray(weights, np.float64).reshape(-1),
            t_on=None if t_on is None else np.asarray(t_on, np.float64).reshape(-1),
            t_off=None if t_off is None else np.asarray(t_off, np.float64).reshape(-1),
            samples_t=Table("samples"), s_robot=robot, s_time=cat(times), s_value=cat(values),
            s_window=None if windows is None else V.integers(Table("windows"), "window", cat(windows), "window"),
            meta=parse_meta({"quantity": quantity, "units": units, "position_units": pu,
                             "rate": rate, "provenance": provenance, "meta": meta or {}},
                            "arguments", pu == "degrees"),
            source="arrays")


def units_mod_is_psu(u: str) -> bool:
    return export._is_psu(u)


def _index(table: Table, a, n: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    bad = np.flatnonzero((a != np.round(a)) | (a < 0) | (a >= n))
    if bad.size:
        table.fail(f"robot index {a[bad[0]]:g} is not in 0..{n - 1}", bad[0])
    return a.astype(np.int64)


def assemble(*, robots_t: Table, ids, coords, degrees: bool, flag, links_t: Table, a, b, weight,
             t_on, t_off, samples_t: Table, s_robot, s_time, s_value, s_window, meta: dict,
             source: str) -> SwarmLog:
    """Check every table (:mod:`.validate`) and build the log in its canonical order."""
    n = len(ids)
    V.positions(robots_t, ("lat", "lon") if degrees else ("x", "y"), coords[:, 0], coords[:, 1], degrees)
    for name, arr in (("weight", weight), ("t_on", t_on), ("t_off", t_off)):
        if arr is not None and arr.shape != a.shape:
            links_t.fail(f"{name} has {arr.size} entries for {a.size} links", column=name)
    V.links(links_t, a, b, weight, t_on, t_off)
    if not (s_time.shape == s_value.shape == s_robot.shape):
        samples_t.fail("time, robot and value need one entry per sample")
    order = V.samples(samples_t, s_robot, s_time, s_value, s_window)
    read = np.zeros(n, dtype=bool)
    read[s_robot] = True
    acc = V.accessible_read(robots_t, samples_t, flag, read, ids)
    if t_off is not None:
        t_off = np.where(np.isnan(t_off), np.inf, t_off)
    log = SwarmLog(
        robots=np.asarray(ids, dtype=object), coords=np.ascontiguousarray(coords, dtype=np.float64),
        position_units="degrees" if degrees else "m", accessible=np.flatnonzero(acc).astype(np.int64),
        links=np.stack([a, b], 1).astype(np.int64), weights=np.array(weight, np.float64),
        t_on=None if t_on is None else np.array(t_on, np.float64),
        t_off=None if t_off is None else np.array(t_off, np.float64),
        sample_robot=s_robot[order], sample_time=s_time[order],
        sample_value=s_value[order], sample_window=None if s_window is None else s_window[order],
        quantity=meta["quantity"], units=meta["units"], rate=meta["rate"],
        provenance=meta["provenance"], meta=meta["meta"], source=source)
    return log


def _network(log: SwarmLog):
    pos = log.positions
    name = f"swarm log ({log.n} robots)"
    if log.t_on is None and log.t_off is None:
        return from_edges(log.links, log.n, log.weights, positions=pos, name=name)
    E = len(log.links)
    on = np.zeros(E) if log.t_on is None else log.t_on
    off = np.full(E, np.inf) if log.t_off is None else log.t_off
    starts = np.unique(np.concatenate([[0.0], on, off[np.isfinite(off)]]))
    first = np.searchsorted(starts, on)       # the interval each link comes on at
    last = np.searchsorted(starts, off)       # ... and the first one it is off in
    nets, times, prev = [], [], None
    for i, t in enumerate(starts):
        active = np.flatnonzero((first <= i) & (last > i))
        if prev is not None and np.array_equal(active, prev):
            continue  # the links did not change: the same interval goes on
        nets.append(from_edges(log.links[active], log.n, log.weights[active], positions=pos,
                               name=f"{name} from t = {t:g} s", allow_empty=True))
        times.append(float(t))
        prev = active
    return nets[0] if len(nets) == 1 else switching(nets, times)
