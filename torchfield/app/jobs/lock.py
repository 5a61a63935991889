"""One run per job folder at a time: an exclusive lock on ``.torchfield.lock``, and who holds it."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from pathlib import Path

from torchfield.errors import FolderBusy
from torchfield.io import read_text

from .identity import JobIdentity

__all__ = ["LOCK_NAME", "FolderBusy", "folder_lock"]

#: The lock file a running job holds in its folder.
LOCK_NAME = ".torchfield.lock"


def _lock_info(ident: JobIdentity | None) -> str:
    return json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                       "run_id": ident.run_id if ident else None,
                       "started": time.strftime("%Y-%m-%d %H:%M:%S")})


def _holder(path: Path) -> str:
    try:
        info = json.loads(read_text(path, LOCK_NAME, 64 * 1024) or "{}")
        return (f"pid {info.get('pid')} on {info.get('host')}, started {info.get('started')}"
                + (f", run {info['run_id']}" if info.get("run_id") else ""))
    except (OSError, ValueError, AttributeError):
        return "another process"


def _lock_holder(folder: Path) -> str | None:
    """Who holds ``folder``'s lock, as far as this machine can tell without taking it: a line
    naming the live process that wrote the lock file, or None (no lock file, or its process is
    gone: a killed job leaves the file behind, a job that ends removes it)."""
    path = folder / LOCK_NAME
    try:
        info = json.loads(read_text(path, LOCK_NAME, 64 * 1024) or "{}")
        pid, host = int(info.get("pid")), info.get("host")
    except (OSError, ValueError, TypeError, AttributeError):
        return None
    if host != socket.gethostname():
        return None  # another machine's process: this one cannot tell (see _not_running)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass  # alive, another user's
    except OSError:
        return None
    return f"pid {pid} on this machine holds its lock (started {info.get('started')})"


@contextlib.contextmanager
def folder_lock(folder, ident: JobIdentity | None = None, what: str = "folder"):
    """Hold an exclusive lock on ``folder/.torchfield.lock`` (raises :class:`FolderBusy` at once
    when another process holds it). The lock dies with the process: a killed job leaves no
    stale lock behind (``fcntl.flock``; where that is missing, an exclusively created file)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    try:
        import fcntl
    except ImportError:  # pragma: no cover -- Windows
        fcntl = None
    if fcntl is None:  # pragma: no cover
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            raise FolderBusy(f"{what} {folder} is in use by {_holder(path)} (remove {path} if no "
                             "run is active)") from None
        try:
            os.write(fd, _lock_info(ident).encode())
            yield path
        finally:
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(path)
        return
    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise FolderBusy(f"{what} {folder} is in use by {_holder(path)}") from None
        os.ftruncate(fd, 0)
        os.write(fd, _lock_info(ident).encode())
        try:
            yield path
        finally:
            with contextlib.suppress(OSError):
                os.unlink(path)  # while still holding it: a waiting run finds no stale file
    finally:
        os.close(fd)
