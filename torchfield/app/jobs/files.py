"""A job folder's files: what a path is, the SHA-256 record of a finished run's files, the
outputs of an earlier run moved aside, and the temporaries a killed writer left behind."""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import stat
import time
from pathlib import Path

from torchfield.io import regular_file, write_json

from .identity import _override_key
from .lock import LOCK_NAME
from .records import read_json_object

__all__ = ["HASHES", "OUTPUT_NAMES", "blocked_job_folders", "clean_stray_temporaries",
           "file_sha256", "move_aside", "record_hashes", "what_is"]

#: Files a job writes; an earlier run's copies are moved aside before a new run starts.
OUTPUT_NAMES = ("metrics.json", "error.json", "result.npz", "estimate.nc", "field.png", "run.json")
#: Where earlier runs' outputs go, inside the job folder.
PREVIOUS = "previous"
#: run.json's record of a finished run's files: ``{file name: SHA-256 hex digest}``.
HASHES = "sha256"
#: metrics.json's mark that its run records the hashes in run.json when it ends (a
#: metrics.json without it was written by a version that recorded none).
HASHED = ("content_hashes", "run.json")


def what_is(path) -> str:
    """What ``path`` is, in words, without opening it: ``a folder``, ``a regular file``, ``a FIFO
    (named pipe)``, ``a socket``, ``a device``, ``a dangling symbolic link``, ``nothing``..."""
    path = Path(path)
    try:
        st = path.lstat()
    except FileNotFoundError:
        return "nothing (no such file or folder)"
    except OSError as e:
        return f"not examinable ({e.strerror or e})"
    if stat.S_ISLNK(st.st_mode):
        try:
            target = path.stat()
        except OSError:
            return f"a dangling symbolic link (to {os.readlink(path)})"
        return f"a symbolic link to {_kind(target.st_mode)}"
    return _kind(st.st_mode)


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISREG(mode):
        return "a regular file"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "neither a file nor a folder"


def file_sha256(path) -> str:
    """The SHA-256 hex digest of a regular file's content (read in 1 MiB pieces; a FIFO or a
    device is refused unopened, see :func:`torchfield.io.regular_file`)."""
    path = Path(path)
    regular_file(path, path.name)
    h = hashlib.sha256()
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    with os.fdopen(fd, "rb") as f:
        for piece in iter(lambda: f.read(1 << 20), b""):
            h.update(piece)
    return h.hexdigest()


def record_hashes(folder, files, extra: dict | None = None) -> dict:
    """After a job's last write: add to its ``run.json`` the SHA-256 of ``files`` and of
    ``metrics.json`` (:data:`HASHES`), the file list, the end time and ``extra``. Returns
    the hashes. :func:`folder_status` checks them whenever it judges the folder."""
    folder = Path(folder)
    names = list(dict.fromkeys([*(str(f) for f in files), "metrics.json"]))
    hashes = {name: file_sha256(folder / name) for name in names}
    run, _ = read_json_object(folder / "run.json")
    write_json(folder / "run.json", {**(run or {}), **(extra or {}), "files": names,
                                     "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
                                     HASHES: hashes})
    return hashes


def blocked_job_folders(sweep_dir, jobs) -> list[str]:
    """One line for each job of a sweep (``jobs``: the override lists, job ``i`` in folder
    ``sweep_dir/i``) whose folder's place holds something that is not a folder (a regular
    file, a FIFO, a dangling link): Hydra cannot make the job's folder there."""
    out = []
    for num, overrides in enumerate(jobs or []):
        path = Path(sweep_dir) / str(num)
        if os.path.lexists(path) and not path.is_dir():
            job = " ".join(o for o in overrides
                           if not _override_key(o).startswith(("hydra.", "hydra/")))
            out.append(f"{path} is {what_is(path)}, not a folder: job {num} [{job}] "
                       "cannot be written there (move it away or remove it)")
    return out


def _earlier_files(folder: Path) -> list[Path]:
    names = set(OUTPUT_NAMES)
    for rec in ("metrics.json", "run.json"):
        obj, _ = read_json_object(folder / rec)
        if obj and isinstance(obj.get("files"), list):
            names.update(str(f) for f in obj["files"] if isinstance(f, str) and "/" not in f
                         and f not in ("", ".", "..", PREVIOUS, ".hydra", LOCK_NAME))
    # lexists: a link, a FIFO or a device in place of an output goes aside too (renaming
    # opens nothing), so the new run writes real files.
    return sorted(folder / n for n in names if os.path.lexists(folder / n))


def move_aside(folder) -> Path | None:
    """Move an earlier run's outputs (:data:`OUTPUT_NAMES` and the files its records list) from
    ``folder`` into ``folder/previous/<its run id>/``; returns that folder, or None when there
    was nothing to move. Hydra's ``.hydra/`` and the log stay."""
    folder = Path(folder)
    files = _earlier_files(folder)
    if not files:
        return None
    run_id = None
    for rec in ("metrics.json", "error.json", "run.json"):
        obj, _ = read_json_object(folder / rec)
        if obj and isinstance(obj.get("run_id"), str):
            run_id = obj["run_id"]
            break
    name = "".join(c if c.isalnum() or c in "-_." else "_" for c in (run_id or ""))
    name = name or time.strftime("unknown-%Y%m%dT%H%M%S")
    dest = folder / PREVIOUS / name
    n = 1
    while dest.exists():
        n += 1
        dest = folder / PREVIOUS / f"{name}-{n}"
    dest.mkdir(parents=True)
    # metrics.json first: the instant it is gone the folder no longer looks finished.
    for f in sorted(files, key=lambda p: p.name != "metrics.json"):
        os.replace(f, dest / f.name)
    return dest


#: A temporary file of :func:`torchfield.io.atomic_write`: ``.<name>.<12 hex digits>.tmp``.
_TMP = re.compile(r"^\..+\.[0-9a-f]{12}\.tmp$")


def clean_stray_temporaries(folder) -> list[str]:
    """Remove the temporary files that a writer killed mid-write left in ``folder`` (only the
    names :func:`torchfield.io.atomic_write` makes); returns their names. Call it holding the
    folder's lock: then no writer of this folder is alive."""
    removed = []
    with contextlib.suppress(OSError):
        for entry in os.scandir(folder):
            if _TMP.match(entry.name) and not entry.is_dir(follow_symlinks=False):
                with contextlib.suppress(OSError):
                    os.unlink(entry.path)
                    removed.append(entry.name)
    return sorted(removed)
