"""Job identity and job folders: which run wrote a folder, one run per folder at a time.

Every job of the app carries an identity, written into its ``run.json`` (at the start),
``metrics.json`` and ``error.json``:

- ``run_id``: unique per run (time, process id and 8 random hex digits);
- ``overrides``: the job's command-line overrides as Hydra records them in
  ``.hydra/overrides.yaml`` (sorted, without ``resume=...``, which does not change a result);
- ``config_hash``: a hash of the job's composed config (without ``hydra`` and ``resume``).

``torchfield-collect`` checks them against the folder's ``.hydra/overrides.yaml`` and
``.hydra/config.yaml`` (Hydra rewrites both whenever a run starts in the folder), so a
result left over from an earlier run is reported as stale instead of being taken for the
current one. Before it validates its config, a job moves the outputs of an earlier run into
``previous/<run>/`` and holds an exclusive lock on the folder (``.torchfield.lock``) until it
ends; a second run that starts in the same folder meanwhile refuses and touches nothing.

:func:`folder_status` is the one place that decides what a job folder holds: a resume
(``resume=true``) and ``torchfield-collect`` both ask it, so they cannot disagree. It returns a
:class:`Status`: the status, the reason in words, and what a resume does with the folder
(``skip`` it, ``run`` the job again, or ``keep`` it untouched). Every file it reads is read only
when it is a regular file of bounded size (:func:`torchfield.io.read_text`): a FIFO or a device
in place of a record is named, never opened.

When a job has written its last file, ``run.json`` records the SHA-256 of every file of the
result (``metrics.json``, ``result.npz``, ``estimate.nc``, the figures: :func:`record_hashes`);
:func:`folder_status` checks them, so a file altered since (bytes flipped on a disk, a file
rewritten by hand, even one that still reads) makes the job *damaged*, and a resume runs it
again.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import secrets
import socket
import stat
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from torchfield.io import read_text, regular_file, write_json

__all__ = [
    "ACTIONS",
    "IDENTITY_IGNORED",
    "LOCK_NAME",
    "OUTPUT_NAMES",
    "STATUSES",
    "SWEEP_RECORD",
    "FolderBusy",
    "HASHES",
    "JobIdentity",
    "Status",
    "blocked_job_folders",
    "clean_stray_temporaries",
    "config_hash",
    "config_hash_of_file",
    "folder_lock",
    "file_sha256",
    "folder_status",
    "job_status",
    "move_aside",
    "new_run_id",
    "normalise_overrides",
    "read_json_object",
    "read_yaml",
    "record_hashes",
    "resume_decision",
    "same_overrides",
    "semantic_overrides",
    "what_is",
]

#: Override keys that do not change a job's result, left out of its identity.
IDENTITY_IGNORED = ("resume",)
#: The lock file a running job holds in its folder.
LOCK_NAME = ".torchfield.lock"
#: Files a job writes; an earlier run's copies are moved aside before a new run starts.
OUTPUT_NAMES = ("metrics.json", "error.json", "result.npz", "estimate.nc", "field.png", "run.json")
#: Where earlier runs' outputs go, inside the job folder.
PREVIOUS = "previous"
#: What a sweep launch expects of each job (overrides, config hash), in the sweep folder.
SWEEP_RECORD = "torchfield_sweep.json"
#: The statuses of a job folder (see :func:`folder_status`).
STATUSES = ("finished", "failed", "unfinished", "stale", "mixed", "corrupt", "damaged", "missing")
#: run.json's record of a finished run's files: ``{file name: SHA-256 hex digest}``.
HASHES = "sha256"
#: metrics.json's mark that its run records the hashes in run.json when it ends (a
#: metrics.json without it was written by a version that recorded none).
HASHED = ("content_hashes", "run.json")
#: What ``resume=true`` does with a folder: skip it, run the job (again), keep it untouched.
ACTIONS = ("skip", "run", "keep")


class FolderBusy(RuntimeError):
    """Another run holds the folder's lock."""


def new_run_id() -> str:
    """Unique across processes and machines: local time to the microsecond, pid, 8 random hex."""
    now = time.time()
    stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(now)) + f".{int(now % 1 * 1e6):06d}"
    return f"{stamp}-{os.getpid()}-{secrets.token_hex(4)}"


def _override_key(item: str) -> str:
    return str(item).partition("=")[0].strip().lstrip("+~")


def normalise_overrides(lines) -> list[str]:
    """The overrides that define a job, comparable between runs: stripped, sorted, without the
    keys of :data:`IDENTITY_IGNORED`. Raises ``TypeError`` for anything but a list of strings."""
    if lines is None:
        return []
    if not isinstance(lines, (list, tuple)) or not all(isinstance(x, str) for x in lines):
        raise TypeError(f"expected a list of 'key=value' strings, got {type(lines).__name__}: "
                        f"{str(lines)[:80]}")
    return sorted(x.strip() for x in lines if _override_key(x) not in IDENTITY_IGNORED)


def semantic_overrides(overrides: list[str]):
    """Overrides as sorted (key, parsed value) pairs: ``plot=false`` equals ``plot=False``
    (Hydra's sweeper writes the one, a command line the other)."""
    try:
        from hydra.core.override_parser.overrides_parser import OverridesParser

        parsed = OverridesParser.create().parse_overrides(list(overrides))
        return sorted((o.get_key_element(), repr(o.value())) for o in parsed)
    except Exception:  # noqa: BLE001 -- not parseable: compare the text
        return sorted(overrides)


def same_overrides(a: list[str], b: list[str]) -> bool:
    return a == b or semantic_overrides(a) == semantic_overrides(b)


def _canonical(container) -> str:
    if isinstance(container, dict):
        container = {k: v for k, v in container.items() if k not in ("hydra", *IDENTITY_IGNORED)}
    return json.dumps(container, sort_keys=True, default=str, separators=(",", ":"))


def config_hash(container: dict) -> str:
    """16 hex digits of SHA-256 over the job config (a plain dict, enums as names)."""
    return hashlib.sha256(_canonical(container).encode()).hexdigest()[:16]


def config_hash_of_file(path) -> str | None:
    """:func:`config_hash` of a saved ``.hydra/config.yaml`` (None if it cannot be read)."""
    try:
        from omegaconf import OmegaConf

        cfg = OmegaConf.create(read_text(path, Path(path).name))
        return config_hash(OmegaConf.to_container(cfg, resolve=True))
    except Exception:  # noqa: BLE001 -- unreadable or foreign: the caller reports "cannot check"
        return None


def _what(path: Path) -> str:
    """``metrics.json`` or ``.hydra/overrides.yaml``: a file's name as the messages give it."""
    return f"{path.parent.name}/{path.name}" if path.parent.name.startswith(".") else path.name


def _unreadable(path: Path, e: BaseException) -> str:
    """What is wrong with a file that was not read: torchfield.io's reason (a FIFO, a device,
    a link loop, too large, not text), or the error of the read itself."""
    if isinstance(e, ValueError):
        return str(e).replace(f" {path}", "") + " (not read)"
    return f"{_what(path)} cannot be read ({type(e).__name__}: {e.strerror or e})"


def read_yaml(path) -> tuple[object, str]:
    """``(object, "")`` or ``(None, what is wrong)`` for a YAML file (regular files only)."""
    import yaml

    path = Path(path)
    try:
        text = read_text(path, _what(path))
    except FileNotFoundError:
        return None, f"{_what(path)} is missing"
    except (OSError, ValueError) as e:
        return None, _unreadable(path, e)
    try:
        return yaml.safe_load(text), ""
    except yaml.YAMLError as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        return None, f"{_what(path)} is not valid YAML ({msg})"


@dataclass
class JobIdentity:
    run_id: str
    overrides: list
    config_hash: str
    job_num: int | None = None
    sweep_token: str | None = None
    raw_overrides: list = field(default_factory=list)  # as Hydra wrote them, for a restore

    def record(self) -> dict:
        """The identity fields of metrics.json / error.json."""
        d = asdict(self)
        d.pop("raw_overrides")
        return d

    @classmethod
    def create(cls, job_cfg_container: dict, raw_overrides=(), job_num=None) -> JobIdentity:
        raw = [str(x) for x in raw_overrides]
        return cls(new_run_id(), normalise_overrides(raw), config_hash(job_cfg_container),
                   job_num, os.environ.get("TORCHFIELD_SWEEP_TOKEN") or None, raw)


def read_json_object(path: Path) -> tuple[dict | None, str]:
    """``(object, "")`` or ``(None, what is wrong)`` for a JSON file that should hold an object."""
    path = Path(path)
    try:
        text = read_text(path, path.name)
    except FileNotFoundError:
        return None, f"{path.name} is missing"
    except (OSError, ValueError) as e:  # a FIFO, a device, a link loop, too large, not text
        return None, _unreadable(path, e)
    try:
        obj = json.loads(text)
    except ValueError as e:
        return None, (f"{Path(path).name} is not valid JSON ({e}; {len(text)} bytes: truncated or "
                      "overwritten?)")
    if not isinstance(obj, dict):
        return None, f"{Path(path).name} holds a JSON {type(obj).__name__}, not an object"
    return obj, ""


# ---------------------------------------------------------------------------------- locking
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


# ------------------------------------------------------------- what a path is, its hash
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


# ----------------------------------------------------------------------- earlier outputs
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


# --------------------------------------------------------------------- a folder's status
@dataclass
class Status:
    """What a job folder holds: ``status`` (one of :data:`STATUSES`), ``reason`` (in words),
    ``action`` (what ``resume=true`` does: one of :data:`ACTIONS`), the finished run's
    ``metrics``, a failed run's ``error``, and the raw ``overrides`` the folder's
    ``.hydra/overrides.yaml`` holds (None where it cannot be read)."""

    status: str
    reason: str = ""
    action: str = "run"
    metrics: dict | None = None
    error: str = ""
    overrides: list | None = None
    note: str = ""  # what is odd about a folder whose result is nevertheless sound


def _not_running(folder: Path, check_running: bool, run: dict | None) -> Status:
    """``unfinished``: running now (another process holds the lock), or not running."""
    holder = _lock_holder(folder) if check_running else None
    if holder:
        return Status("unfinished", f"running now: {holder}", "keep")
    started = (f"started {run.get('started')} (pid {run.get('pid')} on {run.get('host')})"
               if run is not None else "")
    if run is not None and run.get("host") not in (None, socket.gethostname()):
        return Status("unfinished", f"{started}, no metrics.json or error.json: still running on "
                      f"{run.get('host')}, or killed there (this machine cannot tell); a resume "
                      "runs it again unless its process still holds the folder's lock")
    if run is None:
        return Status("unfinished", "no run.json, metrics.json or error.json: the job never began "
                      "(not started yet, refused, or stopped before its first write: a full disk "
                      "or a read-only folder?)")
    why = (f"{started}, no metrics.json or error.json, and no process holds its lock: it was "
           "killed, or it stopped without writing error.json (a full disk?)")
    with contextlib.suppress(OSError):
        import shutil

        free = shutil.disk_usage(folder).free
        if free < 1 << 20:
            why += f"; the disk is full now ({free} bytes free)"
    return Status("unfinished", why)


def _identity(rec: dict, name: str, want: list | None, want_hash: str | None,
              expected_hash: str | None, finished: bool, source: str) -> Status | None:
    """A Status when ``rec`` is not a record of the job asked about, else None."""
    if not isinstance(rec.get("run_id"), str):
        return Status("stale", f"{name} carries no run identity (written by another version or by "
                      "hand): cannot tell which run wrote it; a resume runs the job again (the "
                      "file goes into previous/)", "run")
    try:
        got = normalise_overrides(rec.get("overrides"))
    except TypeError as e:
        return Status("corrupt", f"{name}: overrides are malformed ({e})")
    # A finished result of another job is kept; a failed one holds nothing worth keeping.
    other = "keep" if finished else "run"
    if want is not None and not same_overrides(got, want):
        return Status("stale", f"{name} is from a run with overrides [{' '.join(got)}], but "
                      f"{source} says [{' '.join(want)}]", other)
    h = rec.get("config_hash")
    if want_hash is not None and h != want_hash:
        where = "this job's" if source == "this job" else ".hydra/config.yaml's"
        return Status("stale", f"{name} is from a run of another config (hash {h}) than {where} "
                      f"(hash {want_hash}): the config files changed since", other)
    if expected_hash is not None and h != expected_hash:
        return Status("stale", f"{name} is from a run of another config (hash {h}) than the latest "
                      f"launch of this sweep asks for (hash {expected_hash}): the config files "
                      "changed between the launches (conf/ edited, or another "
                      "TORCHFIELD_CONFIG_DIR)", other)
    return None


def _npz_run_id(path: Path) -> tuple[str | None, str]:
    """``(run id, "")`` from a result.npz, or ``(None, what is wrong)``; reads only that member."""
    import zipfile

    import numpy as np

    try:
        regular_file(path, path.name)
        with zipfile.ZipFile(path) as z:
            if "run_id.npy" not in z.namelist():
                return None, f"{path.name} has no run_id"
            with z.open("run_id.npy") as f:
                return str(np.lib.format.read_array(f, allow_pickle=False)), ""
    except (OSError, zipfile.BadZipFile, ValueError, EOFError) as e:
        return None, (f"{path.name} cannot be read ({type(e).__name__}: {e}): truncated or "
                      "overwritten?")


def _files_status(folder: Path, m: dict, run: dict | None, want, want_hash, expected_hash,
                  check_running: bool, source: str, run_problem: str = "") -> Status:
    """The status of a folder holding a readable metrics.json ``m``."""
    bad = _identity(m, "metrics.json", want, want_hash, expected_hash, True, source)
    if bad is not None:
        bad.metrics = m
        return bad
    err, _ = read_json_object(folder / "error.json") if os.path.lexists(folder / "error.json") \
        else (None, "")
    for other, rec in (("run.json", run), ("error.json", err)):
        if rec is not None and rec.get("run_id") != m["run_id"]:
            return Status("mixed", f"metrics.json is from run {m['run_id']}, {other} from run "
                          f"{rec.get('run_id')}: two runs wrote this folder", "run", m)
    files = m.get("files") if isinstance(m.get("files"), list) else []
    for name in files:
        if not isinstance(name, str) or "/" in name:
            continue
        path = folder / name
        if not os.path.lexists(path):
            return Status("corrupt", f"{name} is missing (metrics.json lists it)", "run", m)
        try:
            regular_file(path, name)
        except (OSError, ValueError) as e:
            return Status("corrupt", _unreadable(path, e), "run", m)
        if name.endswith(".npz"):
            rid, problem = _npz_run_id(path)
            if rid is None:
                return Status("corrupt", problem, "run", m)
            if rid != m["run_id"]:
                return Status("mixed", f"{name} is from run {rid}, metrics.json from run "
                              f"{m['run_id']}", "run", m)
    if m.get("plot") is True and m.get("figure") is None and m.get("plot_error") is None:
        st = _not_running(folder, check_running, run)
        if st.action == "keep":
            return Status("unfinished", f"{st.reason}, drawing field.png", "keep", m)
        return Status("unfinished", "metrics.json was written but field.png was never drawn (the "
                      "job was stopped while drawing it)", "run", m)
    bad, note = _check_hashes(folder, m, run, run_problem, files, check_running)
    if bad is not None:
        bad.metrics = m
        return bad
    return Status("finished", f"finished before (run {m['run_id']})", "skip", m, note=note)


def _check_hashes(folder: Path, m: dict, run: dict | None, run_problem: str, files: list,
                  check_running: bool) -> tuple[Status | None, str]:
    """``(Status, "")`` when the files are not what the job wrote (damaged) or their hashes were
    never recorded; ``(None, note)`` when they are (note "") or cannot be checked because an
    older version recorded no hashes (the note says so)."""
    hashes = run.get(HASHES) if run is not None else None
    marked = m.get(HASHED[0]) == HASHED[1]
    if hashes is None:
        if not marked:  # written before run.json held hashes: sound as far as can be told
            return None, ("unverified: run.json holds no SHA-256 of the job's files (written by "
                          "an older torchfield), so an alteration of them cannot be detected")
        if run is None:
            return Status("damaged", f"{run_problem}: it holds the SHA-256 of the job's files, "
                          "which cannot be checked without it"), ""
        st = _not_running(folder, check_running, run)
        if st.action == "keep":
            return Status("unfinished", f"{st.reason}, recording its files' hashes", "keep"), ""
        return Status("unfinished", "metrics.json was written but the SHA-256 of the files were "
                      "never recorded in run.json (the job was stopped right after its last "
                      "write)"), ""
    if not isinstance(hashes, dict) or not all(isinstance(v, str) for v in hashes.values()):
        return Status("damaged", f"run.json's {HASHES} is not a mapping of file names to SHA-256 "
                      "digests (overwritten?)"), ""
    names = [n for n in dict.fromkeys([*files, "metrics.json", *hashes])
             if isinstance(n, str) and "/" not in n]
    damaged = []
    for name in names:
        want = hashes.get(name)
        if want is None:
            damaged.append(f"run.json records no SHA-256 of {name}")
            continue
        path = folder / name
        if not os.path.lexists(path):
            return Status("corrupt", f"{name} is missing (run.json records its SHA-256)"), ""
        try:
            got = file_sha256(path)
        except FileNotFoundError:
            return Status("corrupt", f"{name} is missing (run.json records its SHA-256)"), ""
        except (OSError, ValueError) as e:
            return Status("corrupt", _unreadable(path, e)), ""
        if got != want:
            damaged.append(f"{name} is damaged: its SHA-256 is {got[:16]}..., not the "
                           f"{want[:16]}... recorded in run.json when the job finished (the file "
                           "was altered or corrupted since)")
    if damaged:
        return Status("damaged", "; ".join(damaged)), ""
    return None, ""


def job_status(folder, overrides: list | None, config_hash: str | None = None, *,
               expected_hash: str | None = None, check_running: bool = True,
               source: str = "this job") -> Status:
    """The status of the outputs in ``folder`` for the job of ``overrides`` (normalised) and
    ``config_hash`` (None: not compared); ``expected_hash`` is what the sweep's latest launch
    asked of this job (None: unknown). The folder itself is known to be a real folder."""
    folder = Path(folder)
    run, run_problem = read_json_object(folder / "run.json") \
        if os.path.lexists(folder / "run.json") else (None, "run.json is missing")
    if os.path.lexists(folder / "metrics.json"):
        m, problem = read_json_object(folder / "metrics.json")
        if m is None:
            return Status("corrupt", problem)
        return _files_status(folder, m, run, overrides, config_hash, expected_hash, check_running,
                             source, run_problem)
    if os.path.lexists(folder / "error.json"):
        err, problem = read_json_object(folder / "error.json")
        if err is None:
            return Status("corrupt", problem)
        message = f"{err.get('type')}: {err.get('message')}"
        bad = _identity(err, "error.json", overrides, config_hash, expected_hash, False, source)
        if bad is not None:
            bad.error = message
            return bad
        return Status("failed", message, "run", error=message)
    return _not_running(folder, check_running, run)


def _hydra_wants(folder: Path) -> tuple[list | None, str | None, str]:
    """The raw overrides and the config hash that the folder's ``.hydra/`` records, or
    ``(None, None, what is wrong)``."""
    hyd = folder / ".hydra"
    if not os.path.lexists(hyd):
        return None, None, ("no .hydra/: Hydra did not record the job's config (a full disk or a "
                            "read-only folder?), or it was deleted")
    raw, problem = read_yaml(hyd / "overrides.yaml")
    if problem.endswith("is missing"):
        done = "config.yaml" if os.path.lexists(hyd / "config.yaml") else "nothing"
        return None, None, (f".hydra/overrides.yaml is missing: Hydra's write of .hydra/ stopped "
                            f"after {done} (a full disk?), or it was deleted")
    if problem:
        return None, None, problem
    try:
        normalise_overrides(raw)
    except TypeError as e:
        return None, None, f".hydra/overrides.yaml is not a list of overrides ({e})"
    cfg = hyd / "config.yaml"
    return list(raw or []), config_hash_of_file(cfg) if os.path.lexists(cfg) else None, ""


def folder_status(folder, ident: JobIdentity | None = None, *, expected: list | None = None,
                  expected_hash: str | None = None) -> Status:
    """What ``folder`` holds, and what ``resume=true`` does with it: the one decision that a
    resume and ``torchfield-collect`` share.

    A resume passes its job's ``ident`` (Hydra has just rewritten ``.hydra/``; the resume holds
    the folder's lock). ``torchfield-collect`` passes none: the job is the one the folder's
    ``.hydra/`` records, or, where that cannot be read, ``expected`` (the overrides
    ``multirun.yaml`` asks for under this job number); ``expected_hash`` is the config hash
    the sweep's latest launch asked of it (:data:`SWEEP_RECORD`)."""
    folder = Path(folder)
    if not os.path.lexists(folder):
        return Status("missing", "no folder yet (queued, or never launched)", "run")
    if folder.is_symlink():
        target = os.readlink(folder)
        return Status("corrupt", f"the job folder is a symbolic link (to {target}), not a folder "
                      "the sweep made: a resume leaves it alone (replace it by a folder, or remove "
                      "it)", "keep")
    if not folder.is_dir():
        return Status("corrupt", f"the job folder is {what_is(folder)}, not a folder: the sweep "
                      "cannot run the job there, and a launch into this sweep folder refuses to "
                      "start until it is moved away or removed", "keep")
    if ident is not None:
        st = job_status(folder, ident.overrides, ident.config_hash, check_running=False)
        return st
    raw, h, problem = _hydra_wants(folder)
    if raw is None:
        if expected is None:
            st = job_status(folder, None, None, expected_hash=expected_hash)
            return Status("corrupt", f"{problem}; {st.status}: {st.reason}", "run", st.metrics,
                          st.error)
        # multirun.yaml names the job: judge the files as a resume would
        st = job_status(folder, normalise_overrides(expected), None, expected_hash=expected_hash,
                        source="multirun.yaml")
        if st.status == "finished":
            st.note = "; ".join(x for x in (f"{problem} (the job is identified by multirun.yaml)",
                                            st.note) if x)
        else:
            st.reason = f"{problem}; {st.reason}" if st.reason else problem
        return st
    st = job_status(folder, normalise_overrides(raw), h, expected_hash=expected_hash,
                    source=".hydra/overrides.yaml")
    st.overrides = raw
    return st


def resume_decision(folder, ident: JobIdentity) -> tuple[str, dict | None, str]:
    """:func:`folder_status` for a resume, as ``("skip" | "refuse" | "run", metrics, why)``."""
    st = folder_status(folder, ident)
    decision = {"skip": "skip", "keep": "refuse", "run": "run"}[st.action]
    return decision, st.metrics, f"{st.status}: {st.reason}" if decision != "skip" else st.reason
