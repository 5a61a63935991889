"""Progress bars for long loops, on stderr, only where someone is watching.

:func:`progress_bar` returns a bar for a loop of a known maximum length: tqdm's when tqdm is
installed (the ``progress`` extra), a one-line counter otherwise. It is shown when
``$TORCHFIELD_PROGRESS`` says so (``1``/``on`` or ``0``/``off``), else only when stderr is a
terminal: non-interactive runs (CI, batch jobs, a sweep's log files) stay clean, and their
logs get one line per ``log_every`` iterations from the solvers instead.
"""

from __future__ import annotations

import os
import sys
import time

__all__ = ["ENV_VAR", "progress_bar", "progress_enabled"]

ENV_VAR = "TORCHFIELD_PROGRESS"


def progress_enabled(enabled: bool | None = None) -> bool:
    """Whether to draw: ``enabled`` if given, else ``$TORCHFIELD_PROGRESS``, else a TTY stderr."""
    if enabled is not None:
        return bool(enabled)
    env = os.environ.get(ENV_VAR, "").strip().lower()
    if env in ("1", "on", "true", "yes"):
        return True
    if env in ("0", "off", "false", "no"):
        return False
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


class _Null:
    def update(self, n: int = 1):
        pass

    def set_postfix_str(self, s: str):
        pass

    def close(self):
        pass


class _Line:
    """A one-line counter on stderr, redrawn at most twice a second."""

    def __init__(self, total: int, desc: str):
        self.total, self.desc, self.n, self.post, self._t = total, desc, 0, "", 0.0

    def _draw(self, end=""):
        sys.stderr.write(f"\r{self.desc}: {self.n}/{self.total} {self.post}{end}")
        sys.stderr.flush()

    def update(self, n: int = 1):
        self.n += n
        if time.monotonic() - self._t > 0.5:
            self._t = time.monotonic()
            self._draw()

    def set_postfix_str(self, s: str):
        self.post = s

    def close(self):
        self._draw("\n")


def progress_bar(total: int, desc: str, enabled: bool | None = None):
    """A bar with ``update(n)``, ``set_postfix_str(s)`` and ``close()`` (a no-op when hidden)."""
    if not progress_enabled(enabled):
        return _Null()
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return _Line(total, desc)
    return tqdm(total=total, desc=desc, file=sys.stderr, leave=False, dynamic_ncols=True)
