"""Which propagator runs (SPEC §2, §4): the registry of names (:data:`PROPAGATORS`), what
``auto`` and ``spectral`` resolve to for a batch of networks, their capabilities, and the
refusal of polynomial work that an exact propagator would do in milliseconds
(:func:`check_work`). The names are described in :mod:`torchfield.propagators`.
"""

from __future__ import annotations

import math

import torch

from ..networks import Network
from .base import Propagator
from .eigh import EighPropagator
from .expm import ExpmPropagator
from .lattice import LatticePropagator
from .stepping import ChebyshevPropagator, RK4Propagator

__all__ = ["EIGH_GENERAL_MAX_N", "EIGH_MAX_N", "PROPAGATORS", "SLOW_SECONDS", "build_propagator",
           "capabilities", "check_solve_work", "check_work", "make_propagator",
           "resolve_propagator", "solve_sweeps", "warn_spectral_fallback"]

#: ``auto`` uses the dense eigendecomposition up to this many robots (measured crossover,
#: scripts/bench_core.py): above it, the O(N^2) memory of V and O(N k) reads lose to
#: O(N log N) transforms on lattices.
EIGH_MAX_N = 1024

#: For graphs without a fast transform (general graphs, mixed topology batches) ``auto``
#: still prefers ``eigh`` up to this many robots.
EIGH_GENERAL_MAX_N = 4096

#: Work of a polynomial propagator estimated above this many seconds is refused where an exact
#: propagator fits (N <= EIGH_GENERAL_MAX_N), unless asked for with ``allow_slow=True``.
SLOW_SECONDS = 10.0


def solve_sweeps(n: int, max_iter: int | None = None) -> int:
    """Sweeps a matrix-free solve of ``(G + lam I) x = b`` on ``n`` robots is estimated to take:
    two (a forward and an adjoint sweep) per conjugate-gradient iteration, one iteration per
    unknown (CG's bound in exact arithmetic; at least 10, at most 200 or ``max_iter``), and 5
    for the right-hand side, the certificate and the objective. Ill-conditioned problems take
    more (measured: 1.7 to 3.7 sweeps per robot on 25 and 30 robots); large ones often fewer."""
    iters = min(max(int(n), 10), 200)
    if max_iter is not None:
        iters = min(iters, int(max_iter))
    return 2 * iters + 5


def check_solve_work(P: Propagator, what: str, max_iter: int | None = None,
                     sweeps: int | None = None) -> None:
    """:func:`check_work` for a matrix-free solve (``sweeps``, default :func:`solve_sweeps`
    sweeps of one field); where forming G instead (the dense form probes it with two sweeps of
    N fields, in chunks of 256) is estimated under :data:`SLOW_SECONDS`, the refusal names that
    way too."""
    n = P.n
    probe = 2 * math.ceil(n / 256) * P.sweep_seconds(min(n, 256))
    hint = "; or method='direct', which forms G from two sweeps of N fields" if probe <= SLOW_SECONDS else ""
    check_work(P, solve_sweeps(n, max_iter) if sweeps is None else sweeps, what, hint=hint)


def check_work(P: Propagator, sweeps: int, what: str, B: int = 1, hint: str = "") -> None:
    """Refuse ``sweeps`` sweeps of ``B`` fields through ``P`` when they are estimated at more than
    :data:`SLOW_SECONDS` and an exact propagator would do the same in milliseconds.

    The estimate (:meth:`Propagator.sweep_seconds`) is a floor: operations at
    :data:`OP_SECONDS`, multiply-adds at :data:`MULADD_SECONDS`. Where the propagator was built
    with ``allow_slow=True``, or N is beyond the exact propagators' reach
    (:data:`EIGH_GENERAL_MAX_N`), the work runs: its estimate is logged once and the sweeps
    show a progress bar (on a terminal or with ``$TORCHFIELD_PROGRESS=1``).

    Raises
    ------
    ValueError
        Naming the estimate (sub-steps or degree per sample, sparse products per sweep, sweeps)
        and the exact propagators that fit (and ``hint``, another way out, where given).
    """
    per_sweep = P.sweep_seconds(B)
    seconds = sweeps * per_sweep
    name = getattr(P, "requested", None) or P.name
    if not seconds > SLOW_SECONDS:
        return
    work = P.work_description()
    cost = (f"{what} with propagator={name!r} is estimated at {seconds:.3g} s or more on a CPU "
            f"({work}; {sweeps} sweep{'s' if sweeps != 1 else ''} of {per_sweep:.2g} s or more)")
    if P.allow_slow or P.n > EIGH_GENERAL_MAX_N:
        import logging

        logged = P.__dict__.setdefault("_logged", set())
        if what not in logged:
            logged.add(what)
            logging.getLogger("torchfield").warning("%s: running it%s", cost,
                                                    " (allow_slow=True)" if P.allow_slow else "")
        P._watched = True
        return
    lattice = all(net.is_lattice and not net.is_weighted for net in P.networks)
    exact = ["'eigh' (or 'auto')", *(["'spectral'"] if lattice else []), "'expm'"]
    raise ValueError(
        f"{cost}. The exact propagators do this in milliseconds on N = {P.n} robots: "
        f"propagator={', '.join(exact[:-1])} or {exact[-1]}{hint}. To run {name!r} anyway, with a "
        f"progress bar, pass allow_slow=True (Observer(..., propagator={name!r}, allow_slow=True))")


PROPAGATORS = {
    "expm": ExpmPropagator,
    "rk4": RK4Propagator,
    "chebyshev": ChebyshevPropagator,
    "eigh": EighPropagator,
    "spectral": None,  # resolved per network by resolve_propagator
}


def resolve_propagator(name: str, networks: list[Network]) -> str:
    """The concrete registry entry that ``name`` means for these networks."""
    if name not in (*PROPAGATORS, "auto"):
        raise ValueError(f"unknown propagator {name!r}; choose from {sorted([*PROPAGATORS, 'auto'])}")
    first = networks[0]
    same_lattice = (first.is_lattice and not first.is_weighted
                    and all(n.kind == first.kind and n.shape == first.shape for n in networks))
    if name == "spectral":
        return "lattice" if same_lattice else "eigh"
    if name == "auto":
        if first.n <= EIGH_MAX_N:
            return "eigh"
        if same_lattice:
            return "lattice"
        # A dense eigh of a few thousand robots takes seconds and makes every later product
        # exact and cheap; beyond it, a Chebyshev step is ~10-30 sparse products (RK4: ~500).
        return "eigh" if first.n <= EIGH_GENERAL_MAX_N else "chebyshev"
    return name


def reported_name(entry: str) -> str:
    """The name a propagator is reported by (``Observer.propagator_name``, metrics): the one a
    user asks for. ``lattice`` is the registry's entry for what ``spectral`` runs on a lattice,
    so it is reported as ``spectral``; a schedule's ``switching/<entry>`` keeps its prefix."""
    head, sep, tail = entry.rpartition("/")
    return head + sep + ("spectral" if tail == "lattice" else tail)


def capabilities(name: str) -> dict:
    """What the concrete registry entry ``name`` (:func:`resolve_propagator`'s answer) can do,
    without building it: ``{"exact": bool, "modal": bool}`` (the class attributes of the same
    names; :mod:`torchfield.plan` decides routes from them)."""
    classes = {"lattice": LatticePropagator, **{k: v for k, v in PROPAGATORS.items() if v is not None}}
    if name not in classes:
        raise ValueError(f"unknown propagator {name!r}; choose from {sorted(classes)}")
    cls = classes[name]
    return {"exact": bool(cls.exact), "modal": bool(cls.modal)}


def make_propagator(name: str, networks: list[Network], acc: torch.Tensor, h: float,
                    dtype=torch.float64, device=None, **options) -> Propagator:
    """Build the propagator ``name`` (:mod:`torchfield.propagators`) for ``networks`` and ``acc`` (G, k).

    Parameters
    ----------
    name : str
        ``"auto"``, ``"spectral"``, ``"eigh"``, ``"expm"``, ``"chebyshev"`` or ``"rk4"``.
    networks : list of Network
        The topologies, all with the same number of robots N.
    acc : LongTensor (G, k)
        The accessible robots of each topology.
    h : float
        The sample step ``1 / rate`` in seconds.
    dtype, device
        float64 on CPU by default.
    options
        Extra options of ``rk4`` and ``chebyshev`` (``tol``, ``T``, ``allow_slow``); the others
        take none.

    Returns
    -------
    Propagator
        The propagator that ``name`` resolves to for these networks (``P.name``; the name asked
        for is ``P.requested``).

    Raises
    ------
    ValueError
        If ``name`` is not a known propagator, or one sweep of rk4 or chebyshev is estimated at
        more than :data:`SLOW_SECONDS` where an exact propagator fits (:func:`check_work`;
        ``allow_slow=True`` runs it).

    Warns
    -----
    UserWarning
        ``"spectral"`` for networks that are not one unweighted lattice (``eigh`` runs).
    TypeError
        If options are given to a propagator that takes none.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> from torchfield.propagators import make_propagator
    >>> net = tf.grid(4)
    >>> P = make_propagator("auto", [net], net.first(4)[None], h=0.1)
    >>> x = torch.ones(1, 1, 16, dtype=torch.float64)  # consensus is a fixed point
    >>> P.name, P.exact, torch.allclose(P.decode(P.step(P.encode(x))), x)
    ('eigh', True, True)
    """
    P = build_propagator(name, networks, acc, h, dtype, device, **options)
    if name == "spectral" and P.name != "spectral":
        warn_spectral_fallback(networks[0].name if len(networks) == 1 else
                               f"a batch of {len(networks)} topologies that are not one lattice")
    check_work(P, 1, "one sweep (observe, or one product with G)")
    return P


def build_propagator(name: str, networks: list[Network], acc: torch.Tensor, h: float,
                     dtype=torch.float64, device=None, **options) -> Propagator:
    """:func:`make_propagator` without its checks (the cost of a sweep, the fallback of
    ``spectral``), for callers that make those for a whole of their own (a schedule)."""
    concrete = resolve_propagator(name, networks)
    cls = LatticePropagator if concrete == "lattice" else PROPAGATORS[concrete]
    if concrete not in ("rk4", "chebyshev") and options:
        raise TypeError(f"propagator {concrete!r} takes no options, got {sorted(options)}")
    P = cls(networks, acc, h, dtype, device, **options)
    P.requested = name
    return P


def warn_spectral_fallback(what: str, stacklevel: int = 4) -> None:
    """The warning of ``propagator='spectral'`` where no topology is an unweighted lattice."""
    import warnings

    warnings.warn(f"propagator='spectral' has a fast transform for unweighted chains, rings, grids "
                  f"and tori only (every topology of a batch the same lattice); {what} is not one: "
                  "running 'eigh' (exact; O(N^2) memory and an O(N^3) eigendecomposition). Ask for "
                  "propagator='eigh' (or 'auto') to choose it without this warning",
                  UserWarning, stacklevel=stacklevel)
