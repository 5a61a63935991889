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
"""

from __future__ import annotations

import math
import os
import re

import torch

__all__ = [
    "DEFAULT_FRACTION",
    "ENV_VAR",
    "MemoryLimitError",
    "available_bytes",
    "check_memory",
    "estimate_bytes",
    "format_bytes",
    "memory_limit",
]

#: Environment variable that sets the limit (see the module docstring for its forms).
ENV_VAR = "TORCHFIELD_MEMORY_LIMIT"
#: Share of the currently available memory one allocation may claim by default.
DEFAULT_FRACTION = 0.8

_UNITS = {"": 1, "B": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4, "P": 1024**5}


class MemoryLimitError(MemoryError):
    """An estimated allocation exceeds the memory limit; the message gives both and what to change.

    Attributes: ``nbytes`` (the estimate), ``limit`` (bytes), ``what``.
    """

    def __init__(self, message: str, nbytes: int = 0, limit: int = 0, what: str = ""):
        super().__init__(message)
        self.nbytes, self.limit, self.what = nbytes, limit, what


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
