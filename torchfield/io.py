"""Atomic file writes for the library and the app: a reader (or ``torchfield-collect``)
never sees a half-written file.

Each writer fills a hidden temporary file in the destination folder and ``os.replace``-s
it onto the final name, which is atomic on POSIX and Windows within one file system.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import stat
from pathlib import Path

import numpy as np

__all__ = [
    "atomic_write",
    "json_safe",
    "read_bytes",
    "read_text",
    "regular_file",
    "write_json",
    "write_npz",
    "write_text",
]

#: The largest metadata file (JSON/YAML) the app reads; anything larger is not ours.
MAX_METADATA_BYTES = 16 * 2**20


def json_safe(v: object) -> object:
    """Tensors/arrays to lists, numpy scalars to Python, non-finite floats to None, paths to str."""
    if hasattr(v, "detach"):
        v = v.detach().cpu().numpy()
    if isinstance(v, np.ndarray):
        return json_safe(v.tolist())
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, Path):
        return str(v)
    return v


def _fsync_dir(folder: Path):
    """Make a rename in ``folder`` durable (POSIX); a no-op where folders cannot be opened."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a folder; the rename itself is still atomic
    finally:
        os.close(fd)


def atomic_write(path, write) -> Path:
    """Call ``write(f)`` on a binary temporary file, then move it onto ``path`` atomically.

    The temporary file is created with mode 0666 less the process umask (the permissions a
    plain ``open`` gives; the umask is not touched), flushed and fsynced before the rename,
    and the folder is fsynced after it, so a crash leaves the old file or the new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
            break
        except FileExistsError:  # pragma: no cover -- 48 random bits
            continue
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        # Leave nothing behind, not even the temporary file, on any failure (incl. Ctrl-C).
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def write_json(path: str | os.PathLike[str], obj: object) -> Path:
    text = json.dumps(json_safe(obj), indent=2, sort_keys=False, allow_nan=False) + "\n"
    return write_text(path, text)


def write_npz(path: str | os.PathLike[str], **arrays) -> Path:
    # A file object, not a name: np.savez would append ".npz" to the temporary name.
    return atomic_write(path, lambda f: np.savez(f, **arrays))


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text.encode()))


def regular_file(path: str | os.PathLike[str], what: str = "file", max_bytes: int | None = None) -> os.stat_result:
    """Check that ``path`` is a regular file (not a FIFO, device, folder or link loop) no
    larger than ``max_bytes``, *without opening it* (opening a FIFO blocks forever).

    Returns its ``os.stat_result``. Raises ``FileNotFoundError`` where nothing is there and
    ``ValueError`` naming ``what`` and the problem otherwise (``OSError`` from ``stat`` itself,
    e.g. a symlink loop, is turned into a ``ValueError`` too)."""
    path = Path(path)
    try:
        st = path.stat()  # follows links: a link to a regular file is fine
    except FileNotFoundError:
        if path.is_symlink():
            raise ValueError(f"{what} {path} is a dangling symbolic link") from None
        raise
    except OSError as e:  # ELOOP, EACCES on a parent, ...
        raise ValueError(f"{what} {path} cannot be examined: {e.strerror or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{what} {path} is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device or socket"
        raise ValueError(f"{what} {path} is {kind}, not a regular file")
    if max_bytes is not None and st.st_size > max_bytes:
        raise ValueError(
            f"{what} {path} is {st.st_size} bytes, more than the {max_bytes} bytes such a file can be"
        )
    return st


def read_bytes(path: str | os.PathLike[str], what: str = "file", max_bytes: int = MAX_METADATA_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (see ``regular_file``); reads at
    most ``max_bytes + 1`` bytes even if the file grows meanwhile."""
    regular_file(path, what, max_bytes)
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    with os.fdopen(fd, "rb") as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ValueError(f"{what} {path} grew beyond {max_bytes} bytes while being read")
    return data


def read_text(path: str | os.PathLike[str], what: str = "file", max_bytes: int = MAX_METADATA_BYTES) -> str:
    """``read_bytes`` decoded as UTF-8; a file that is not text raises ``ValueError``."""
    data = read_bytes(path, what, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{what} {path} is not UTF-8 text") from None
