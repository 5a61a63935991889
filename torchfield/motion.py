"""Robot motion -> switching networks (SPEC §9): where the robots go, and who hears whom when.

A mobility model samples each robot's track at ``t_s = s / rate`` as :class:`Trajectories`
(:func:`random_waypoint`, :func:`lawnmower`, or your own positions); :func:`proximity_schedule`
turns tracks into a :class:`~torchfield.schedule.Schedule` of proximity graphs (robots within
``radius`` of each other are linked), with a new interval only where the links change, ready
for ``Observer(schedule, accessible, ...)``. :func:`tracks_figure` draws the tracks and the
number of links over time.

The links are sampled: the graph seen at ``t_s`` is held until ``t_{s+1}`` (a zero-order hold
of the motion). Positions are in area units (the unit square by default, as every network's
positions, SPEC §1), times in seconds, speeds in area units per second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .io import atomic_write
from .layout import check_choice, check_number
from .memory import check_memory, estimate_bytes
from .networks import RADIUS_RTOL, Network, from_edges, within_radius
from .sampling import sample_count
from .schedule import Schedule, switching

__all__ = ["Trajectories", "lawnmower", "plot_tracks", "proximity_schedule", "random_waypoint",
           "tracks_figure"]

_F64 = torch.float64
#: Swarms up to this many robots test every pair at each sample; larger ones use a KD-tree.
BRUTE_FORCE_MAX = 256
#: Robot pairs up to this many are linked without a memory check of the worst case (all linked).
_PAIRS_UNCHECKED = 2_000_000


# --------------------------------------------------------------------------- validation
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


# --------------------------------------------------------------------------- trajectories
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


# --------------------------------------------------------------------------- schedules
def _links(p: np.ndarray, radius: float, smooth: bool, pairs=None) -> tuple[np.ndarray, np.ndarray]:
    """The proximity graph of positions p (N, 2): edges (E, 2) with i < j in lexicographic
    order, and their weights (E,). Distances are ``sqrt(dx^2 + dy^2)``. ``pairs``, the
    ``triu_indices`` of every robot pair, tests them all; without it a KD-tree finds the
    candidate pairs (with a margin far above its rounding and the rule's tolerance) and the
    same test decides: :func:`~torchfield.networks.within_radius`, strict for smooth weights
    (which are 0 at the radius)."""
    n = len(p)
    if pairs is not None:
        cand = pairs
    else:
        from scipy.spatial import cKDTree  # 1-2 s to import: only for large swarms

        tree = cKDTree(p)
        reach = radius * (1 + 1e3 * RADIUS_RTOL)  # every pair the rule could link, and more
        if n * (n - 1) // 2 > _PAIRS_UNCHECKED:  # the pairs the query would return, counted first
            count = (int(tree.count_neighbors(tree, reach)) - n) // 2
            check_memory(estimate_bytes(count, 5, copies=2), f"the {count} links of {n} robots",
                         hint="a smaller radius")
        cand = tree.query_pairs(reach, output_type="ndarray")
        cand = np.sort(cand.astype(np.int64).reshape(-1, 2), axis=1)
        cand = cand[np.lexsort((cand[:, 1], cand[:, 0]))]
    delta = p[cand[:, 1]] - p[cand[:, 0]]
    d = np.sqrt(delta[:, 0] ** 2 + delta[:, 1] ** 2)
    keep = within_radius(d, radius, strict=smooth)  # a smooth weight is 0 at the radius: no link
    e, d = cand[keep], d[keep]
    w = (1.0 - (d / radius) ** 2) ** 2 if smooth else np.ones(len(e))
    return np.ascontiguousarray(e), w


def _network(e: np.ndarray, w: np.ndarray, n: int, p: np.ndarray, name: str) -> Network:
    if len(e):
        return from_edges(e, n, w, positions=p, name=name)
    # from_edges refuses an empty edge list (a lone network must propagate); inside a schedule
    # an interval without links is allowed: nothing moves while the robots are out of range.
    return Network(n, torch.zeros((0, 2), dtype=torch.long), torch.zeros(0, dtype=_F64),
                   torch.from_numpy(p.copy()), name, "general", ())


def proximity_schedule(trajectories, radius: float, times=None, weights: str = "unit") -> Schedule:
    """The switching schedule of proximity graphs along robot tracks (SPEC §9).

    At each sample time ``t_s`` robots i and j are linked when their distance
    ``d_ij = |p_i(t_s) - p_j(t_s)|`` is at most ``radius`` (the unit-disk graph), and that graph
    acts until ``t_{s+1}``. A distance within ``RADIUS_RTOL * radius`` (1e-9 of it,
    :data:`~torchfield.networks.RADIUS_RTOL`) of the radius counts as the radius, so robots
    meant to be exactly ``radius`` apart are linked whatever the rounding of their positions
    (on ``grid(10).positions`` with radius 0.1, all 180 lattice links). Consecutive samples
    with the same links (and weights) are one interval with one
    :class:`~torchfield.networks.Network`, so the schedule has an interval only where the links
    change; a link set that recurs later reuses the Network of its first
    occurrence (its propagator is built once). Samples where no two robots are in range give a
    network without edges: nothing moves then.

    Parameters
    ----------
    trajectories : Trajectories or (S, N, 2) tensor
        The tracks, or raw positions (area units) with ``times``.
    radius : float
        Communication radius in area units (finite, > 0).
    times : (S,) tensor, optional
        Sample times in seconds (``times[0] == 0``, strictly increasing); only with raw
        positions.
    weights : str
        ``"unit"`` (default): every link weighs 1. ``"smooth"``: a link weighs
        ``(1 - (d/r)^2)^2``, 1 for robots together and falling continuously (with a zero slope)
        to 0 at the radius, so links fade in and out; robots at ``d = r`` (within the same
        tolerance) are not linked. Every change of any weight starts a new interval: with
        moving robots, nearly every sample (one propagator per sample when observed).

    Returns
    -------
    Schedule
        ``networks[i]`` acts on ``[times[i], times[i+1])``; ``schedule.positions`` are the
        robots' positions at t = 0 (where the field is sampled). Each network keeps the
        positions of the sample that first produced it; the last one acts on past the last
        sample, to the end of a longer observation.

    Raises
    ------
    TypeError, ValueError
        On positions of a shape other than (S, N, 2), NaN or inf positions, times that do not
        start at 0 or do not strictly increase, ``times`` missing with raw positions (or given
        with Trajectories), a radius that is not finite and > 0, or an unknown ``weights``.
    MemoryLimitError
        If the links of one sample would not fit in memory.

    Notes
    -----
    Swarms of up to :data:`BRUTE_FORCE_MAX` robots test every pair at every sample; larger
    ones find the candidate pairs with ``scipy.spatial.cKDTree`` and apply the same test,
    ``sqrt(dx^2 + dy^2) <= radius (1 + RADIUS_RTOL)``, so both routes give the same links.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> from torchfield.motion import proximity_schedule
    >>> pos = torch.tensor([[[0.0, 0.0], [0.1, 0.0], [0.9, 0.0]],   # robot 2 far away
    ...                     [[0.0, 0.0], [0.1, 0.0], [0.9, 0.0]],
    ...                     [[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]])  # robot 2 arrives
    >>> sched = proximity_schedule(pos, radius=0.15, times=torch.tensor([0.0, 1.0, 2.0]))
    >>> sched.times, [net.edges.tolist() for net in sched.networks], sched.switches
    ((0.0, 2.0), [[[0, 1]], [[0, 1], [1, 2]]], 1)
    >>> obs = tf.Observer(sched, [0], T=5.0, rate=10.0)
    >>> bool(tf.unobservable_robots(obs).any())  # robot 2 is heard through robot 1, later
    False
    """
    radius = check_number(radius, "radius", unit="area units")
    smooth = check_choice(weights, ("unit", "smooth"), "weights") == "smooth"
    if isinstance(trajectories, Trajectories):
        if times is not None:
            raise ValueError("pass times only with a raw positions tensor: Trajectories carry "
                             "their own")
        tr = trajectories
    else:
        if times is None:
            raise ValueError("times (S,) are needed with a raw positions tensor (S, N, 2), or "
                             "pass Trajectories")
        tr = Trajectories(trajectories, times)
    pos, t = tr.positions.numpy(), tr.times.tolist()
    n = tr.n
    nets: list[Network] = []
    starts: list[float] = []
    seen: dict = {}
    last = None
    pairs = (np.stack(np.triu_indices(n, 1), axis=1).astype(np.int64) if n <= BRUTE_FORCE_MAX
             else None)
    for s in range(len(t)):
        e, w = _links(pos[s], radius, smooth, pairs)
        key = (e.tobytes(), w.tobytes())
        if key == last:
            continue
        net = seen.get(key)
        if net is None:
            net = seen[key] = _network(e, w, n, pos[s],
                                       f"proximity(r={radius:g}, t={t[s]:g} s)")
        nets.append(net)
        starts.append(t[s])
        last = key
    return switching(nets, starts)


# --------------------------------------------------------------------------- figures
def _accessible(accessible, n: int) -> np.ndarray:
    if accessible is None:
        return np.zeros(0, dtype=np.int64)
    a = accessible.detach().cpu().numpy() if isinstance(accessible, torch.Tensor) else accessible
    idx = np.asarray(a).reshape(-1)
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise ValueError(f"a boolean accessible mask must have shape ({n},), got {idx.shape}")
        return np.flatnonzero(idx)
    if idx.size and (idx.dtype.kind not in "iuf" or not np.all(idx == np.round(idx))):
        raise ValueError("accessible robots must be integer indices")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"accessible indices must lie in 0..{n - 1}")
    return np.unique(idx)


def tracks_figure(trajectories: Trajectories, schedule: Schedule | None = None, accessible=None,
                  *, title: str | None = None):
    """The figure of :func:`plot_tracks`, not written anywhere (SPEC §9).

    Left: each robot's track (a line per robot; start ``o``, end ``s``; accessible robots'
    tracks thicker and their starts circled in red; the area's frame dashed). Right, with a
    ``schedule``: the number of links over time (a step line) and a dotted red mark at each
    switch. Built with matplotlib's object API (no pyplot figure is registered: nothing to
    close, nothing leaks).

    Parameters
    ----------
    trajectories : Trajectories
        The tracks.
    schedule : Schedule, optional
        E.g. :func:`proximity_schedule` of the same tracks (same N).
    accessible : indices or (N,) bool mask, optional
        The accessible robots to highlight.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        One axes (tracks) or two (tracks, links over time).

    Raises
    ------
    TypeError, ValueError
        If ``trajectories`` is not Trajectories, the schedule has another N, or ``accessible``
        holds indices outside ``0..N-1``.

    Examples
    --------
    >>> from torchfield.motion import random_waypoint, proximity_schedule, tracks_figure
    >>> tr = random_waypoint(4, speed=0.3, T=2.0, seed=0)
    >>> fig = tracks_figure(tr, proximity_schedule(tr, radius=0.4), accessible=[0])
    >>> len(fig.axes), len(fig.axes[0].lines)  # 4 tracks, starts, ends, the accessible ring
    (2, 7)
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import MaxNLocator

    if not isinstance(trajectories, Trajectories):
        raise TypeError(f"trajectories must be Trajectories, got {type(trajectories).__name__}")
    n = trajectories.n
    if schedule is not None:
        if not isinstance(schedule, Schedule):
            raise TypeError(f"schedule must be a Schedule, got {type(schedule).__name__}")
        if schedule.n != n:
            raise ValueError(f"the schedule has N = {schedule.n} robots, the tracks N = {n}")
    acc = _accessible(accessible, n)
    pos = trajectories.positions.numpy()
    fig = Figure(figsize=(9.6, 4.4) if schedule is not None else (5.0, 4.6), layout="constrained")
    axes = fig.subplots(1, 2 if schedule is not None else 1, squeeze=False,
                        width_ratios=[1.0, 1.15] if schedule is not None else None)[0]
    ax = axes[0]
    is_acc = np.zeros(n, dtype=bool)
    is_acc[acc] = True
    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], color=f"C{i % 10}", lw=2.0 if is_acc[i] else 0.9,
                alpha=1.0 if is_acc[i] else 0.75, zorder=3 if is_acc[i] else 2)
    ax.plot(pos[0, :, 0], pos[0, :, 1], "o", color="0.15", ms=4.0, mew=0, zorder=4)
    ax.plot(pos[-1, :, 0], pos[-1, :, 1], "s", mfc="w", mec="0.15", ms=4.0, mew=1.0, zorder=4)
    handles = [Line2D([], [], color="0.4", lw=0.9, label="track"),
               Line2D([], [], marker="o", ls="none", color="0.15", ms=4.0, mew=0,
                      label="start (t = 0)"),
               Line2D([], [], marker="s", ls="none", mfc="w", mec="0.15", ms=4.0,
                      label=f"end (t = {trajectories.duration:g} s)")]
    if len(acc):
        ring = {"marker": "o", "ls": "none", "mfc": "none", "mec": "C3", "mew": 1.4, "ms": 10.0}
        ax.plot(pos[0, acc, 0], pos[0, acc, 1], clip_on=False, zorder=5, **ring)
        handles.append(Line2D([], [], label=f"accessible robots (k = {len(acc)})", **ring))
    if trajectories.area is not None:
        W, H = trajectories.area
        ax.add_patch(Rectangle((0.0, 0.0), W, H, fc="none", ec="0.55", lw=0.8, ls="--", zorder=1))
        pad = 0.03 * max(W, H)
        ax.set_xlim(-pad, W + pad)
        ax.set_ylim(-pad, H + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"tracks of {n} robot{'s' if n != 1 else ''}")
    if schedule is not None:
        bx = axes[1]
        end = max(trajectories.duration, schedule.times[-1])
        counts = [net.num_edges for net in schedule.networks]
        bx.step([*schedule.times, end], [*counts, counts[-1]], where="post", color="C0", lw=1.2)
        switches = [tau for tau, a, b in zip(schedule.times[1:], schedule.networks,
                                             schedule.networks[1:]) if a is not b]
        bx.vlines(switches, 0.0, 1.0, transform=bx.get_xaxis_transform(), colors="C3", lw=0.7,
                  ls=":", alpha=0.7)
        bx.set_xlim(0.0, end if end > 0 else 1.0)
        bx.set_ylim(0.0, max(counts) * 1.1 + 1.0)
        bx.yaxis.set_major_locator(MaxNLocator(integer=True))
        bx.set_xlabel("time t (s)")
        bx.set_ylabel("number of links")
        bx.set_title(f"links over time ({len(switches)} switch{'es' if len(switches) != 1 else ''})")
        handles += [Line2D([], [], color="C0", lw=1.2, label="links"),
                    Line2D([], [], color="C3", lw=0.7, ls=":", label="switch")]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4),
               frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def plot_tracks(trajectories: Trajectories, path, schedule: Schedule | None = None,
                accessible=None, *, title: str | None = None) -> Path:
    """Robot tracks (and, with a schedule, the links over time) written as a PNG (SPEC §9).

    Parameters
    ----------
    trajectories, schedule, accessible, title
        As :func:`tracks_figure`.
    path : str or Path
        Where the image goes (parent folders are created; written atomically; the format
        follows the suffix, PNG without one).

    Returns
    -------
    Path
        ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from torchfield.motion import lawnmower, plot_tracks
    >>> out = plot_tracks(lawnmower(3, 0.5, 4.0), pathlib.Path(tempfile.mkdtemp()) / "t.png")
    >>> out.read_bytes()[:4]
    b'\\x89PNG'
    """
    fig = tracks_figure(trajectories, schedule, accessible, title=title)
    path = Path(path)
    return atomic_write(path, lambda f: fig.savefig(f, dpi=110,
                                                    format=path.suffix.lstrip(".") or "png"))
