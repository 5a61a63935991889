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

This module holds the proximity schedules; the tracks and mobility models are in
:mod:`torchfield.motion.tracks`, the figures in :mod:`torchfield.motion.figures`.
"""

from __future__ import annotations

import numpy as np
import torch

from ..layout import check_choice, check_number
from ..memory import check_memory, estimate_bytes
from ..networks import RADIUS_RTOL, Network, from_edges, within_radius
from ..schedule import Schedule, switching
from .figures import _accessible, plot_tracks, tracks_figure  # noqa: F401
from .tracks import (  # noqa: F401
    Trajectories,
    _area,
    _as_float64,
    _check_tracks,
    _count,
    _rng,
    _sample_count,
    _sample_times,
    lawnmower,
    random_waypoint,
)

__all__ = ["Trajectories", "lawnmower", "plot_tracks", "proximity_schedule", "random_waypoint",
           "tracks_figure"]

_F64 = torch.float64
#: Swarms up to this many robots test every pair at each sample; larger ones use a KD-tree.
BRUTE_FORCE_MAX = 256
#: Robot pairs up to this many are linked without a memory check of the worst case (all linked).
_PAIRS_UNCHECKED = 2_000_000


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


# doctest looks for examples only in what a module defines itself: listed here, the public
# names defined in the submodules have their examples run with this module's.
__test__ = {name: globals()[name] for name in __all__}
