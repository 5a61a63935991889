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
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "json_safe", "write_json", "write_npz", "write_text"]


def json_safe(v):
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


def write_json(path, obj) -> Path:
    text = json.dumps(json_safe(obj), indent=2, sort_keys=False, allow_nan=False) + "\n"
    return write_text(path, text)


def write_npz(path, **arrays) -> Path:
    # A file object, not a name: np.savez would append ".npz" to the temporary name.
    return atomic_write(path, lambda f: np.savez(f, **arrays))


def write_text(path, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text.encode()))
