"""Robot tracks (SPEC §9): :class:`Trajectories` (positions sampled at a few times) and the
mobility models :func:`random_waypoint` and :func:`lawnmower`, sampled at ``t_s = s / rate``;
with the checks of their arguments.

Positions are in area units (the unit square by default, as every network's positions,
SPEC §1), times in seconds, speeds in area units per second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..layout import check_number
from ..memory import check_memory, estimate_bytes
from ..sampling import sample_count

_F64 = torch.float64


def _count(value, what: str) -> int:
    """An integer >= 1 (an integral float passes; booleans do not)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer, float)):
        raise TypeError(f"{what} must be an integer >= 1, got {value!r}")
    if not (math.isfinite(value) and float(value).is_integer() and value >= 1):
        raise ValueError(f"{what} must be an integer >= 1, got {value!r}")
    return int(value)


def _area(area) -> tuple[float, float]:
    try:
        w, h = area
    except (TypeError, ValueError):
        raise ValueError(f"area must be a pair (width, height), got {area!r}") from None
    return (check_number(w, "area width", unit="area units"),
            check_number(h, "area height", unit="area units"))


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer or a numpy Generator, got {seed!r}")
    return np.random.default_rng(int(seed))


def _as_float64(value, what: str) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        if value.is_complex() or value.dtype == torch.bool:
            raise TypeError(f"{what} must be real numbers, got a {value.dtype} tensor")
        return value.detach().to("cpu", _F64)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be an array of real numbers, got {type(value).__name__}") from None
    return torch.from_numpy(arr.copy())


def _check_tracks(positions, times) -> tuple[torch.Tensor, torch.Tensor]:
    """Positions (S, N, 2) and times (S,) as float64 CPU tensors, or one ValueError naming the
    problem: shapes, non-finite positions (how many, and the first time index), times that do
    not start at 0 or do not strictly increase."""
    pos = _as_float64(positions, "positions")
    if pos.dim() != 3 or pos.shape[2] != 2 or pos.shape[0] < 1 or pos.shape[1] < 1:
        raise ValueError("positions must have shape (S, N, 2) (sample times, robots, x/y) with "
                         f"S >= 1 and N >= 1, got {tuple(pos.shape)}")
    t = _as_float64(times, "times")
    if t.shape != (pos.shape[0],):
        raise ValueError(f"times must have shape (S,) = ({pos.shape[0]},), one per sample of "
                         f"positions, got {tuple(t.shape)}")
    bad = ~torch.isfinite(pos)
    if bad.any():
        s, i = (int(v) for v in bad.any(2).nonzero()[0])
        raise ValueError(f"positions hold {int(bad.sum())} NaN or inf coordinate(s), the first at "
                         f"time index {s} (robot {i})")
    if not torch.isfinite(t).all():
        s = int((~torch.isfinite(t)).nonzero()[0, 0])
        raise ValueError(f"times must be finite; times[{s}] = {float(t[s])}")
    if float(t[0]) != 0.0:
        raise ValueError(f"times must start at 0 (the field is sampled at t = 0), got "
                         f"times[0] = {float(t[0]):g} s")
    step = torch.diff(t) <= 0
    if step.any():
        s = int(step.nonzero()[0, 0]) + 1
        raise ValueError(f"times must be strictly increasing: times[{s}] = {float(t[s]):g} s "
                         f"follows times[{s - 1}] = {float(t[s - 1]):g} s")
    return pos, t


def _sample_count(T, rate) -> tuple[float, float, int]:
    """``(T, rate, S)``: the checked duration and rate and the number of samples
    ``S = round(T * rate) + 1``, counted before anything of that length is allocated."""
    T = check_number(T, "duration T", unit="s")
    rate = check_number(rate, "sampling rate", unit="Hz")
    if not math.isfinite(T * rate):
        raise ValueError(f"duration T = {T:g} s at {rate:g} Hz gives more samples than a float "
                         "can count; a shorter T or a lower rate")
    return T, rate, sample_count(T, rate) + 1


def _sample_times(S: int, rate: float) -> np.ndarray:
    return np.arange(S, dtype=np.float64) / rate


@dataclass(frozen=True, eq=False)
class Trajectories:
    """Robot tracks sampled at a few times (SPEC §9).

    Attributes
    ----------
    positions : (S, N, 2) float64 tensor
        ``positions[s, i]`` is robot i's position (area units, x east, y north) at ``times[s]``.
    times : (S,) float64 tensor
        Sample times in seconds: ``times[0] == 0``, strictly increasing.
    area : (width, height) or None
        The area the robots move in (from the mobility models; informative, drawn by
        :func:`tracks_figure`).

    Positions and times are validated and converted to float64 CPU tensors on construction
    (ValueError on wrong shapes, NaN or inf positions, or bad times).

    Examples
    --------
    >>> import torch
    >>> from torchfield.motion import Trajectories
    >>> tr = Trajectories(torch.zeros(3, 4, 2), torch.tensor([0.0, 0.5, 1.0]))
    >>> tr.n, tr.duration, tr.positions.dtype
    (4, 1.0, torch.float64)
    """

    positions: torch.Tensor
    times: torch.Tensor
    area: tuple[float, float] | None = None

    def __post_init__(self):
        pos, t = _check_tracks(self.positions, self.times)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "times", t)
        if self.area is not None:
            object.__setattr__(self, "area", _area(self.area))

    @property
    def n(self) -> int:
        """Number of robots N."""
        return int(self.positions.shape[1])

    @property
    def duration(self) -> float:
        """The last sample time (s)."""
        return float(self.times[-1])

    def __repr__(self) -> str:
        return (f"Trajectories(N={self.n}, samples={len(self.times)}, "
                f"duration={self.duration:g} s, area={self.area})")


def random_waypoint(n: int, speed: float, T: float, seed=0, pause: float = 0.0,
                    area=(1.0, 1.0), rate: float = 10.0, start=None) -> Trajectories:
    """Tracks of the random-waypoint mobility model (SPEC §9), sampled at ``t_s = s / rate``.

    Each robot starts at a uniform random point of the area, picks a uniform random waypoint,
    goes there in a straight line at ``speed``, waits ``pause`` seconds, and repeats; it moves
    from t = 0 (no initial pause). Robots are independent. The random numbers come from
    ``numpy.random.default_rng(seed)`` in this order: the start points ``(N, 2)``, then the
    waypoints one leg at a time for all robots, ``(N, 2)`` per leg, each uniform in
    ``[0, 1)`` times ``(width, height)`` -- so the tracks depend only on the seed, N, the area,
    and (through where each robot is at t) ``speed`` and ``pause``.

    Parameters
    ----------
    n : int
        Number of robots N (>= 1).
    speed : float
        Speed between waypoints, area units per second (> 0).
    T : float
        Duration in seconds (> 0); the last sample is at ``round(T * rate) / rate``.
    seed : int or numpy.random.Generator
        Seed of the waypoints (default 0); a Generator is used (and advanced) as given.
    pause : float
        Wait at each waypoint, seconds (>= 0, default 0).
    area : (width, height)
        The rectangle ``[0, width] x [0, height]`` in area units (default the unit square).
    rate : float
        Sampling rate of the positions, Hz (> 0, default 10, the observers' rate).
    start : (N, 2) array-like, optional
        Where the robots are at t = 0 (inside the area), e.g. a network's ``positions``: the
        swarm starts in that formation and disperses. Default: uniform random starts (drawn
        first from the stream); given, no start points are drawn.

    Returns
    -------
    Trajectories
        ``positions`` (S, N, 2) with ``S = round(T * rate) + 1``, ``times`` ``s / rate``.

    Raises
    ------
    TypeError, ValueError
        If ``n`` is not an integer >= 1, or ``speed``, ``T``, ``rate`` or the area sides are
        not finite and > 0, or ``pause`` is negative.
    MemoryLimitError
        If the tracks (or the waypoints they need) would not fit in memory.

    Notes
    -----
    The classic model's robots are not uniformly spread at later times (they cross the centre
    more often than the edges); start the observation late if the stationary spread matters.

    Examples
    --------
    >>> from torchfield.motion import random_waypoint
    >>> tr = random_waypoint(5, speed=0.2, T=3.0, seed=1)
    >>> tr.positions.shape, tr.times[-1].item()
    (torch.Size([31, 5, 2]), 3.0)
    >>> step = (tr.positions[1:] - tr.positions[:-1]).norm(dim=-1) * 10.0  # speed per interval
    >>> bool((step <= 0.2 + 1e-12).all()), round(step.median().item(), 12)
    (True, 0.2)
    """
    n = _count(n, "number of robots n")
    speed = check_number(speed, "speed", unit="area units/s")
    T, rate, S = _sample_count(T, rate)
    pause = check_number(pause, "pause", strict=False, unit="s")
    W, H = _area(area)
    rng = _rng(seed)
    # Each leg lasts pause + |d| / speed, and E|d| >= max(W, H) / 3 for uniform points; the
    # times (S,) themselves are counted too, and nothing is allocated before the check.
    legs = math.ceil((S - 1) / rate / (pause + max(W, H) / (3.0 * speed))) + 2
    check_memory(estimate_bytes(S, n, 2, copies=2) + estimate_bytes(S)
                 + estimate_bytes(2 * legs + 1, n, 3, copies=3),
                 f"random_waypoint(n={n})'s tracks ({S} samples) and their ~{legs} legs",
                 hint="fewer robots, a shorter T, a lower rate or a lower speed")
    t = _sample_times(S, rate)
    scale = np.array([W, H])
    if start is None:
        points = [rng.random((1, n, 2)) * scale]  # P_0: the starts
    else:
        p0 = _as_float64(start, "start").numpy()
        if p0.shape != (n, 2):
            raise ValueError(f"start must have shape (n, 2) = ({n}, 2), got {p0.shape}")
        if not np.isfinite(p0).all():
            raise ValueError(f"start has {int((~np.isfinite(p0)).any(1).sum())} robot(s) with NaN "
                             "or inf coordinates")
        if (p0 < 0).any() or (p0 > scale).any():
            raise ValueError(f"start positions must lie in the area [0, {W:g}] x [0, {H:g}]")
        points = [p0[None]]
    arrive, depart = [np.zeros((1, n))], [np.zeros((1, n))]
    block = max(8, math.ceil(1.25 * legs))
    while depart[-1][-1].min() < t[-1]:  # until every robot's track covers the last sample
        w = rng.random((block, n, 2)) * scale  # leg-major: the stream does not depend on block
        prev = np.concatenate([points[-1][-1:], w[:-1]])
        tau = np.hypot(*(w - prev).transpose(2, 0, 1)) / speed  # (block, n) travel times
        a = depart[-1][-1] + np.cumsum(tau + pause, axis=0) - pause
        points.append(w)
        arrive.append(a)
        depart.append(a + pause)
        block = max(8, math.ceil(0.25 * legs))
    P, A, D = np.concatenate(points), np.concatenate(arrive), np.concatenate(depart)
    if pause > 0:  # knots (arrive_l, P_l), (depart_l, P_l): still in between
        knot_t = np.stack([A, D], 1).reshape(-1, n)[1:]
        knot_p = np.repeat(P, 2, axis=0)[1:]
    else:
        knot_t, knot_p = A, P
    out = np.empty((S, n, 2))
    for i in range(n):  # straight legs at constant speed: linear between the knots
        for c in range(2):
            out[:, i, c] = np.interp(t, knot_t[:, i], knot_p[:, i, c])
    return Trajectories(torch.from_numpy(out), torch.from_numpy(t), (W, H))


def lawnmower(n: int, speed: float, T: float, lanes: int = 4, area=(1.0, 1.0),
              rate: float = 10.0) -> Trajectories:
    """Boustrophedon (lawnmower) coverage tracks, sampled at ``t_s = s / rate`` (SPEC §9).

    The area is cut into N vertical strips of width ``W / N``, one per robot, and each strip
    into ``lanes`` vertical lanes of spacing ``dx = W / (N lanes)``. Robot i starts on the
    bottom edge (y = 0) at the centre of its strip's first lane, runs up the lane, moves
    ``dx`` across along the top edge, runs down the next lane, and so on; after its last lane
    it sweeps the same path back, and repeats (one pass is ``lanes H + (lanes - 1) dx`` long).
    Even strips take their lanes left to right, odd strips right to left (mirrored), so
    neighbours 2j, 2j+1 meet across their shared boundary at the end of each pass and
    2j+1, 2j+2 at its start: the links switch even though every robot moves in step.

    Lane centres: robot i's lane j is at ``x = i W/N + (j + 1/2) dx`` for even i and
    ``x = (i + 1) W/N - (j + 1/2) dx`` for odd i; together the ``N lanes`` lanes are the
    centres ``(m + 1/2) dx``, m = 0..N lanes - 1, of the whole area.

    Parameters
    ----------
    n : int
        Number of robots N (>= 1).
    speed : float
        Speed along the path, area units per second (> 0).
    T : float
        Duration in seconds (> 0); one full pass takes ``(lanes H + (lanes - 1) dx) / speed``.
    lanes : int
        Lanes per robot (>= 1, default 4).
    area : (width, height)
        The rectangle ``[0, width] x [0, height]`` (default the unit square).
    rate : float
        Sampling rate of the positions, Hz (> 0, default 10).

    Returns
    -------
    Trajectories
        ``positions`` (S, N, 2), ``S = round(T * rate) + 1``; deterministic (no randomness).

    Raises
    ------
    TypeError, ValueError
        If ``n`` or ``lanes`` is not an integer >= 1, or ``speed``, ``T``, ``rate`` or the
        area sides are not finite and > 0.
    MemoryLimitError
        If the tracks would not fit in memory.

    Examples
    --------
    >>> from torchfield.motion import lawnmower
    >>> tr = lawnmower(2, speed=0.5, T=4.0, lanes=2)
    >>> tr.positions[0].tolist()  # on the bottom edge, at the strips' outer lanes
    [[0.125, 0.0], [0.875, 0.0]]
    >>> [round(v, 6) for v in tr.positions[-1, :, 0].tolist()]  # t = 4 s: side by side
    [0.375, 0.625]
    """
    n = _count(n, "number of robots n")
    speed = check_number(speed, "speed", unit="area units/s")
    T, rate, S = _sample_count(T, rate)
    lanes = _count(lanes, "lanes")
    W, H = _area(area)
    # the tracks (S, n, 2) twice and the path's arc positions (S,) a few times, before any
    check_memory(estimate_bytes(S, n, 2, copies=2) + estimate_bytes(S, copies=4),
                 f"lawnmower(n={n})'s tracks ({S} samples)",
                 hint="fewer robots, a shorter T or a lower rate")
    t = _sample_times(S, rate)
    strip = W / n
    dx = strip / lanes
    # The path in strip coordinates: xi from the strip's starting side, two vertices per lane.
    xi_v = np.repeat((np.arange(lanes) + 0.5) * dx, 2)
    y_v = np.tile([0.0, H, H, 0.0], lanes)[: 2 * lanes]
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xi_v), np.diff(y_v)))])
    length = arc[-1]
    u = np.mod(speed * t, 2.0 * length)
    u = np.where(u > length, 2.0 * length - u, u)  # back and forth along the path
    xi, y = np.interp(u, arc, xi_v), np.interp(u, arc, y_v)
    i = np.arange(n)
    x = np.where(i % 2 == 0, i * strip + xi[:, None], (i + 1) * strip - xi[:, None])
    out = np.stack([x, np.broadcast_to(y[:, None], x.shape)], axis=-1)
    return Trajectories(torch.from_numpy(np.ascontiguousarray(out)), torch.from_numpy(t), (W, H))
