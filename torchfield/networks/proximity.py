"""The proximity rule (SPEC §9): robots within a radius of each other are linked, up to the
tolerance :data:`RADIUS_RTOL`; and the random geometric graph it draws on the unit square.
"""

from __future__ import annotations

import torch

from ..memory import check_memory, estimate_bytes
from .network import Network, _positive_int

_F64 = torch.float64


#: The proximity rule's tolerance: robots whose distance is within ``RADIUS_RTOL * radius`` of
#: the radius are *at* the radius (SPEC §9). Positions computed in floating point put robots
#: that are meant to be exactly ``r`` apart a few ulps off it (on ``grid(10)`` the spacing
#: ``0.1`` comes out as ``0.10000000000000003`` for some pairs); 1e-9 is far above that
#: rounding and far below any distance that matters physically.
RADIUS_RTOL = 1e-9


def within_radius(d, radius: float, strict: bool = False):
    """The proximity rule on distances ``d`` (array or tensor, area units): which pairs link.

    ``strict=False`` (unit-disk links): ``d <= radius (1 + RADIUS_RTOL)``, robots at the
    radius are linked. ``strict=True`` (a weight that falls to 0 at the radius):
    ``d < radius (1 - RADIUS_RTOL)``, robots at the radius are not. Used by
    :func:`random_geometric` and :func:`~torchfield.motion.proximity_schedule` alike.
    """
    if strict:
        return d < radius * (1.0 - RADIUS_RTOL)
    return d <= radius * (1.0 + RADIUS_RTOL)


def _proximity_edges(pos: torch.Tensor, radius: float) -> torch.Tensor:
    """Edges (E, 2), ``i < j`` in lexicographic order, of the robots ``pos`` (n, 2) that the
    proximity rule links; distances ``sqrt(dx^2 + dy^2)`` computed pair by pair (cdist's
    matrix-product shortcut rounds a distance by far more than the rule's tolerance)."""
    n = len(pos)
    d = torch.cdist(pos, pos, compute_mode="donot_use_mm_for_euclid_dist")
    i, j = torch.triu_indices(n, n, offset=1)
    keep = within_radius(d[i, j], radius)
    return torch.stack([i[keep], j[keep]], 1)


def random_geometric(n: int, radius: float, seed: int = 0, connected: bool = True,
                     max_tries: int = 100) -> Network:
    """A random geometric graph: ``n`` robots uniform on the unit square, edges within ``radius``.

    Robots at most ``radius`` apart are linked (:func:`within_radius`: a distance within
    ``RADIUS_RTOL * radius`` of the radius counts as the radius).

    With ``connected=True`` positions are redrawn (same seed stream) until the graph is
    connected, up to ``max_tries``; an observable reconstruction needs a connected swarm.

    Parameters
    ----------
    n : int
        Number of robots (>= 2).
    radius : float
        Communication radius on the unit square (> 0).
    seed : int
        Seed of the positions' generator (default 0).
    connected : bool
        Redraw until the graph is connected (default True).
    max_tries : int
        Most draws before giving up (default 100).

    Returns
    -------
    Network
        Kind ``"general"``, with unit weights and the drawn positions.

    Raises
    ------
    ValueError
        If ``n`` or ``radius`` is invalid, or no connected graph was drawn in ``max_tries``.
    MemoryLimitError
        If the ``n x n`` pairwise distances would not fit in memory.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.random_geometric(10, radius=0.5, seed=0)
    >>> net.n, net.kind, net.is_connected, net.positions.shape
    (10, 'general', True, torch.Size([10, 2]))
    """
    n = _positive_int(n, "number of robots n", 2)
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    # cdist's n x n distances, triu_indices' 2 x n(n-1)/2 indices and their mask
    check_memory(estimate_bytes(n, n, copies=2.2), f"random_geometric(n={n})'s pairwise distances",
                 hint="fewer robots")
    g = torch.Generator().manual_seed(int(seed))
    for _ in range(max_tries):
        pos = torch.rand(n, 2, generator=g, dtype=_F64)
        e = _proximity_edges(pos, radius)
        net = Network(n, e, torch.ones(len(e), dtype=_F64), pos,
                      f"rgg(n={n},r={radius:g},seed={seed})", "general", ())
        if not connected or (len(e) and net.is_connected):
            return net
    raise ValueError(
        f"no connected random geometric graph with n={n}, radius={radius} in {max_tries} draws; "
        "increase the radius or pass connected=False"
    )
