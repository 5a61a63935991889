"""The lattice families (SPEC §1, §4): :func:`chain`, :func:`ring`, :func:`grid` and
:func:`torus`, with an analytic spectrum and a DCT/FFT propagator; their edges and positions
are built on first use.
"""

from __future__ import annotations

from .network import Network, _positive_int


def grid(l1: int, l2: int | None = None) -> Network:
    """The l1 x l2 grid (4-neighbour lattice), robot ``i = r*l1 + c`` at ``((c+1/2)/l1, (r+1/2)/l2)``.

    Its Laplacian has the paper's block form [Lap_grid] with ``l2`` diagonal blocks of size ``l1``.

    Parameters
    ----------
    l1 : int
        Robots per row, along x (>= 1).
    l2 : int, optional
        Number of rows, along y (>= 1); default ``l1`` (a square grid).

    Returns
    -------
    Network
        Kind ``"grid"``, shape ``(l1, l2)``; its edges and positions are built on first use.

    Raises
    ------
    ValueError
        If a side is not a positive integer, or the grid has fewer than 2 robots.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.grid(3, 2)
    >>> net.n, net.shape, net.num_edges
    (6, (3, 2), 7)
    >>> [round(v, 4) for v in net.positions[1].tolist()]
    [0.5, 0.25]
    """
    l1 = _positive_int(l1, "grid side l1")
    l2 = l1 if l2 is None else _positive_int(l2, "grid side l2")
    if l1 * l2 < 2:
        raise ValueError("a grid needs at least 2 robots")
    return Network(l1 * l2, None, None, None, f"grid({l1}x{l2})", "grid", (l1, l2))


def torus(l1: int, l2: int | None = None) -> Network:
    """The l1 x l2 periodic grid (needs ``l1, l2 >= 3`` so that wrap edges are simple).

    Parameters
    ----------
    l1 : int
        Robots per row, along x (>= 3).
    l2 : int, optional
        Number of rows, along y (>= 3); default ``l1``.

    Returns
    -------
    Network
        Kind ``"torus"``, shape ``(l1, l2)``; every robot has 4 neighbours.

    Raises
    ------
    ValueError
        If a side is not an integer >= 3.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.torus(3)
    >>> net, net.degrees.unique().tolist()
    (Network(torus(3x3), n=9, edges=18), [4.0])
    """
    l1 = _positive_int(l1, "torus side l1", 3)
    l2 = l1 if l2 is None else _positive_int(l2, "torus side l2", 3)
    return Network(l1 * l2, None, None, None, f"torus({l1}x{l2})", "torus", (l1, l2))


def chain(n: int) -> Network:
    """The path graph ``0 - 1 - ... - (n-1)`` [Lap_chain], laid on the serpentine lattice (SPEC §1).

    Parameters
    ----------
    n : int
        Number of robots (>= 2).

    Returns
    -------
    Network
        Kind ``"chain"``, shape ``(n,)``.

    Raises
    ------
    ValueError
        If ``n`` is not an integer >= 2.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.chain(5)
    >>> net, net.degrees.tolist()
    (Network(chain(5), n=5, edges=4), [1.0, 2.0, 2.0, 2.0, 1.0])
    """
    n = _positive_int(n, "chain length n", 2)
    return Network(n, None, None, None, f"chain({n})", "chain", (n,))


def ring(n: int) -> Network:
    """The cycle graph on ``n >= 3`` robots, laid like a chain (serpentine lattice or a line).

    Parameters
    ----------
    n : int
        Number of robots (>= 3).

    Returns
    -------
    Network
        Kind ``"ring"``, shape ``(n,)``.

    Raises
    ------
    ValueError
        If ``n`` is not an integer >= 3.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.ring(6)
    >>> net.num_edges, net.eigenvalues().round(decimals=6).tolist()
    (6, [0.0, 1.0, 1.0, 3.0, 3.0, 4.0])
    """
    n = _positive_int(n, "ring length n", 3)
    return Network(n, None, None, None, f"ring({n})", "ring", (n,))
