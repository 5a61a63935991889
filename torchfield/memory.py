"""Memory estimates made before a large allocation, so that a job too big for the machine
fails at once with a message instead of running for minutes and dying inside torch.

The one entry point the rest of the library needs is :func:`check_memory`::

    from torchfield.memory import check_memory, estimate_bytes

    check_memory(estimate_bytes(n, n), "a dense N x N Gramian", hint="use operator='sweep'")

It raises :class:`MemoryLimitError` (a :class:`MemoryError`) when the estimate exceeds the
limit. The limit is, in this order of precedence:

1. the ``limit`` argument (bytes);
2. the environment variable ``TORCHFIELD_MEMORY_LIMIT``: bytes (``"8000000000"``), with a
   unit (``"8G"``, ``"512M"``, ``"1.5T"``; powers of 1024), a percentage of the memory
   available now (``"50%"``), or ``"off"`` to disable the check;
3. :data:`DEFAULT_FRACTION` (80 %) of the memory available now: ``MemAvailable`` of
   ``/proc/meminfo`` on Linux, else the free physical pages ``os.sysconf`` reports, else
   the physical memory. Where none of these is known, nothing is refused.

Estimates are lower bounds on the peak (the arrays a step must hold at once), so a job that
passes may still run short; one that is refused would certainly have.

The library's large entry points estimate their own allocations from their arguments before
building anything: :class:`~torchfield.observer.Observer` (:func:`check_observer_memory`),
:func:`~torchfield.observability.laplacian_energy`, :func:`~torchfield.observability.gramian_trace`
and :func:`~torchfield.placement.place_sensors` (the ``check_*`` functions at the end).
"""

from __future__ import annotations

import math
import os
import re

import torch

from .errors import MemoryLimitError

__all__ = [
    "DEFAULT_FRACTION",
    "ENV_VAR",
    "MemoryLimitError",
    "available_bytes",
    "check_gramian_trace_memory",
    "check_laplacian_energy_memory",
    "check_memory",
    "check_observer_memory",
    "check_placement_memory",
    "estimate_bytes",
    "format_bytes",
    "gramian_diagonal_memory",
    "laplacian_energy_memory",
    "memory_limit",
    "observer_memory",
    "placement_memory",
]

#: Environment variable that sets the limit (see the module docstring for its forms).
ENV_VAR = "TORCHFIELD_MEMORY_LIMIT"
#: Share of the currently available memory one allocation may claim by default.
DEFAULT_FRACTION = 0.8

_UNITS = {"": 1, "B": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4, "P": 1024**5}


def format_bytes(n: float) -> str:
    """``12800000000`` -> ``"11.9 GiB"`` (binary units, three significant figures)."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError  # unreachable


def estimate_bytes(*shape: int, itemsize: int = 8, copies: float = 1) -> int:
    """Bytes of ``copies`` arrays of ``shape`` with ``itemsize`` bytes per element (8: float64
    or int64). Exact integer arithmetic: ``estimate_bytes(10**7, 10**7)`` does not overflow."""
    total = 1
    for s in shape:
        s = int(s)
        if s < 0:
            raise ValueError(f"estimate_bytes: negative dimension {s} in shape {shape}")
        total *= s
    return math.ceil(total * int(itemsize) * copies)


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    return None


def available_bytes() -> int | None:
    """Memory available for new allocations now, in bytes (None where it cannot be told)."""
    avail = _meminfo_available()
    if avail is not None:
        return avail
    for pages in ("SC_AVPHYS_PAGES", "SC_PHYS_PAGES"):
        try:
            return int(os.sysconf(pages)) * int(os.sysconf("SC_PAGE_SIZE"))
        except (AttributeError, ValueError, OSError):
            continue
    return None


def _parse_limit(text: str) -> tuple[int | None, str]:
    """``(bytes or None for "off", description)`` from the environment variable's value."""
    s = text.strip()
    if s.lower() in ("off", "none", "no", "false", "0", "unlimited"):
        return None, f"{ENV_VAR}={text} (check disabled)"
    m = re.fullmatch(r"(\d+(?:\.\d*)?|\.\d+)\s*%", s)
    if m:
        frac = float(m.group(1)) / 100
        avail = available_bytes()
        if avail is None:
            return None, f"{ENV_VAR}={text}, but the available memory is unknown (check disabled)"
        return int(frac * avail), f"{ENV_VAR}={text} of {format_bytes(avail)} available"
    m = re.fullmatch(r"(\d+(?:\.\d*)?(?:[eE][+-]?\d+)?|\.\d+)\s*([KMGTP]?)(?:i?B)?", s, flags=re.IGNORECASE)
    if not m:
        raise ValueError(f"{ENV_VAR}={text!r}: expected bytes (8000000000), a size with a unit "
                         "(8G, 512M), a percentage of the available memory (50%) or 'off'")
    return int(float(m.group(1)) * _UNITS[m.group(2).upper()]), f"{ENV_VAR}={text}"


def memory_limit(limit: int | None = None) -> tuple[int | None, str]:
    """The limit in bytes (None: no check) and where it comes from, as :func:`check_memory`
    applies it (argument, then ``$TORCHFIELD_MEMORY_LIMIT``, then 80 % of the available memory)."""
    if limit is not None:
        if int(limit) <= 0:
            raise ValueError(f"memory limit must be a positive number of bytes, got {limit!r}")
        return int(limit), "the limit passed in"
    env = os.environ.get(ENV_VAR)
    if env:
        return _parse_limit(env)
    avail = available_bytes()
    if avail is None:
        return None, "unknown available memory (check disabled)"
    return int(DEFAULT_FRACTION * avail), (f"{DEFAULT_FRACTION:.0%} of the {format_bytes(avail)} "
                                           "available now")


def check_memory(nbytes: int, what: str, hint: str = "", limit: int | None = None,
                 device=None) -> None:
    """Raise :class:`MemoryLimitError` if an allocation of about ``nbytes`` exceeds the limit.

    Parameters
    ----------
    nbytes : the estimate in bytes (e.g. from :func:`estimate_bytes`).
    what : what would be allocated, as the user should read it ("the observations
        (M+1) x k = 501 x 3000000").
    hint : what to change to make it fit ("fewer sensors, or a shorter T").
    limit : bytes; ``None`` takes ``$TORCHFIELD_MEMORY_LIMIT`` or 80 % of the available memory.
    device : where the allocation lives; on a CUDA device (without an explicit ``limit``) the
        limit is 80 % of that device's free memory (``torch.cuda.mem_get_info``).

    Cheap (one read of ``/proc/meminfo``) and allocates nothing.
    """
    nbytes = int(nbytes)
    lim, source = memory_limit(limit)
    if limit is None and device is not None and torch.device(device).type == "cuda" and lim is not None:
        free, _ = torch.cuda.mem_get_info(torch.device(device))
        lim, source = int(0.8 * free), f"80 % of the free memory of {device}"
    if lim is None or nbytes <= lim:
        return
    msg = (f"{what} would need about {format_bytes(nbytes)}, more than the memory limit of "
           f"{format_bytes(lim)} ({source})")
    if hint:
        msg += f"; {hint}"
    msg += f". To change the limit set {ENV_VAR} (e.g. {ENV_VAR}=64G, or 'off')."
    raise MemoryLimitError(msg, nbytes=nbytes, limit=lim, what=what)


# --------------------------------------------------------------- the library's large routes
# What the public entry points below would allocate, from their arguments alone (nothing is
# built): each returns ``[(what, bytes, what to change), ...]``, lower bounds on the peak, and
# a ``check_*`` that refuses the largest item over the limit at once, with its byte estimate.

def _itemsize(dtype) -> int:
    return 4 if dtype == torch.float32 else 8


def _check_all(items, limit=None) -> None:
    for what, nbytes, hint in sorted(items, key=lambda t: -t[1]):
        check_memory(nbytes, what, hint=hint, limit=limit)


def _edge_count(net) -> int:
    return int(net.num_edges)  # lattices count their edges without building them


def observer_memory(networks, k: int, M: int, propagator: str | None, dtype=torch.float64) -> list:
    """What ``Observer(networks, accessible, T, rate, propagator, dtype)`` allocates for G
    topologies of N robots, k of them read, M + 1 samples: the sample times and trapezoid
    weights with one observed series ``(M+1) x k`` (any use of the observer holds them), and
    the propagator's tables (spectral: eigenvalues and decay factors, O(N); eigh / expm: dense
    N x N matrices; rk4 / chebyshev: the sparse Laplacian). ``propagator`` is the concrete
    name (:func:`torchfield.propagators.resolve_propagator`; None: only the series is counted)."""
    nets = list(networks)
    G, n, s = len(nets), int(nets[0].n), _itemsize(dtype)
    out = [((f"the sample times, trapezoid weights and one observed series ((M+1) x (2 + k) = "
             f"{M + 1} x {2 + G * k} values)"), estimate_bytes(M + 1, 2 + G * k, itemsize=s),
            "a shorter T or a lower rate (M + 1 = round(T * rate) + 1 samples), or fewer read robots")]
    name = propagator
    if name is None:  # an unknown name: the propagator's constructor says so in its own words
        return out
    if name == "lattice":
        # eigenvalues (N), and exp(-h lam) formed over the (G, N) batch with its temporary
        out.append((f"the spectral propagator's eigenvalues and decay factors (N={n}, G={G})",
                    estimate_bytes(n, itemsize=s, copies=1 + 2 * G),
                    ("fewer robots (its spectral analysis needs only the shape: see "
                     "torchfield.observability)")))
    elif name in ("eigh", "expm"):
        copies = 3 if name == "eigh" else 4  # the Laplacians, V (or exp(-L h)) and workspace
        out.append((f"propagator={name}'s dense N x N matrices (N={n}, G={G})",
                    estimate_bytes(G, n, n, itemsize=s, copies=copies),
                    "propagator='auto' or 'spectral' (no dense matrix), or fewer robots"))
    else:  # rk4, chebyshev: COO indices (int64) and values of 2E + N entries, and their coalesced copy
        nnz = sum(2 * _edge_count(net) + n for net in nets)
        out.append((f"propagator={name}'s sparse Laplacian ({nnz} entries, N={n}, G={G})",
                    estimate_bytes(nnz, itemsize=16 + s, copies=2), "fewer robots"))
    return out


def check_observer_memory(networks, k: int, M: int, propagator: str | None, dtype=torch.float64,
                          limit: int | None = None) -> None:
    """Refuse (:class:`MemoryLimitError`) an :class:`~torchfield.observer.Observer` whose
    tables (see :func:`observer_memory`) cannot fit, before anything is allocated."""
    _check_all(observer_memory(networks, k, M, propagator, dtype), limit)


def gramian_diagonal_memory(net) -> list:
    """What ``gramian_diagonal`` / ``gramian_trace`` allocate: chains c (N float64) with, above a
    million robots, the complex FFT input and output (40 B/robot); grids c (8 B/robot, the
    transforms run blockwise); rings and tori the spectrum and its weights (24 B/robot);
    other graphs the dense Laplacian's eigenvectors and their squares (2 N^2 float64)."""
    n = int(net.n)
    if net.kind == "chain":
        nbytes = estimate_bytes(n, itemsize=40 if n > 1 << 20 else 8)
    elif net.kind == "grid":
        nbytes = estimate_bytes(n)
    elif net.kind in ("ring", "torus"):
        nbytes = estimate_bytes(n, copies=3)
    else:
        nbytes = estimate_bytes(n, n, copies=2)
    return [(f"the Gramian diagonal of {net.name} (N={n})", nbytes, "fewer robots")]


def check_gramian_trace_memory(net, limit: int | None = None) -> None:
    """Refuse a :func:`~torchfield.observability.gramian_trace` that cannot fit."""
    _check_all(gramian_diagonal_memory(net), limit)


def laplacian_energy_memory(net) -> list:
    """What ``laplacian_energy`` allocates: nothing for chains and rings (closed forms); the
    analytic spectrum and its reciprocals for grids and tori (2 N float64); the dense
    Laplacian and eigvalsh's copy of it for other graphs (2 N^2 float64)."""
    n = int(net.n)
    if net.kind in ("chain", "ring"):
        return []
    if net.kind in ("grid", "torus"):
        return [(f"the Laplacian spectrum of {net.name} and its reciprocals (N={n})",
                 estimate_bytes(n, copies=2), "fewer robots")]
    return [(f"the dense {n} x {n} Laplacian of {net.name} and its eigenvalue solve",
             estimate_bytes(n, n, copies=2), "fewer robots")]


def check_laplacian_energy_memory(net, limit: int | None = None) -> None:
    """Refuse a :func:`~torchfield.observability.laplacian_energy` that cannot fit."""
    _check_all(laplacian_energy_memory(net), limit)


def placement_memory(networks, criterion: str, candidates=None, samples: int | None = None) -> list:
    """What ``place_sensors`` allocates: the Python list of candidate robots and its sorted copy
    (44 B/robot: two 8-byte pointers and an int object each) where ``candidates`` is not
    given; ``trace``: the Gramian diagonal; the other criteria the modal model, the basis V
    and the sampled time kernel K (G x N x N each) with a temporary of the kernel's size, and
    the eigenvectors of K (N x N), all float64."""
    nets = list(networks)
    G, n = len(nets), int(nets[0].n)
    out = []
    if candidates is None:
        out.append((f"the list of all {n} candidate robots", estimate_bytes(n, itemsize=44),
                    "fewer robots, or candidates= a short list"))
    if criterion == "trace":
        out.extend(gramian_diagonal_memory(nets[0]))
    elif samples is not None:
        # a schedule or a reception mask: every robot's own Gramian, factored (N x N x r,
        # r <= min(N, M+1)) and a chunk of exact ones with their eigenvectors
        out.append(((f"sensor placement by {criterion} on a schedule or a reception mask: every "
                     f"robot's Gramian factor, N x N x r with r <= min(N, M+1) (N={n}, "
                     f"M+1={samples})"),
                    estimate_bytes(n, n, min(n, samples)) + estimate_bytes(1 << 22, copies=4),
                    "fewer robots (N up to a few hundred), or loss= without a mask"))
    else:
        out.append(((f"sensor placement by {criterion}: the modal basis V and the sampled time kernel K, "
                     f"G x N x N each, with a temporary and K's eigenvectors (N={n}, G={G})"),
                    estimate_bytes(n, n, copies=3 * G + 1),
                    "criterion='trace' (O(N) memory), or fewer robots"))
    return out


def check_placement_memory(networks, criterion: str, candidates=None, limit: int | None = None,
                           samples: int | None = None) -> None:
    """Refuse a :func:`~torchfield.placement.place_sensors` call that cannot fit."""
    _check_all(placement_memory(networks, criterion, candidates, samples), limit)
