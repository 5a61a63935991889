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
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import socket
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = [
    "IDENTITY_IGNORED",
    "LOCK_NAME",
    "OUTPUT_NAMES",
    "FolderBusy",
    "JobIdentity",
    "config_hash",
    "config_hash_of_file",
    "folder_lock",
    "move_aside",
    "new_run_id",
    "normalise_overrides",
    "read_json_object",
    "resume_decision",
]

#: Override keys that do not change a job's result, left out of its identity.
IDENTITY_IGNORED = ("resume",)
#: The lock file a running job holds in its folder.
LOCK_NAME = ".torchfield.lock"
#: Files a job writes; an earlier run's copies are moved aside before a new run starts.
OUTPUT_NAMES = ("metrics.json", "error.json", "result.npz", "field.png", "run.json")
#: Where earlier runs' outputs go, inside the job folder.
PREVIOUS = "previous"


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

        cfg = OmegaConf.load(path)
        return config_hash(OmegaConf.to_container(cfg, resolve=True))
    except Exception:  # noqa: BLE001 -- unreadable or foreign: the caller reports "cannot check"
        return None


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
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return None, f"{Path(path).name} is missing"
    except (OSError, UnicodeDecodeError) as e:
        return None, f"{Path(path).name} cannot be read ({type(e).__name__}: {e})"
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
        info = json.loads(path.read_text() or "{}")
        return (f"pid {info.get('pid')} on {info.get('host')}, started {info.get('started')}"
                + (f", run {info['run_id']}" if info.get("run_id") else ""))
    except (OSError, ValueError, AttributeError):
        return "another process"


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


# ----------------------------------------------------------------------- earlier outputs
def _earlier_files(folder: Path) -> list[Path]:
    names = set(OUTPUT_NAMES)
    for rec in ("metrics.json", "run.json"):
        obj, _ = read_json_object(folder / rec)
        if obj and isinstance(obj.get("files"), list):
            names.update(str(f) for f in obj["files"] if isinstance(f, str) and "/" not in f
                         and f not in ("", ".", "..", PREVIOUS, ".hydra", LOCK_NAME))
    return sorted(folder / n for n in names if (folder / n).is_file())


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


# ------------------------------------------------------------------------------ resuming
def resume_decision(folder, ident: JobIdentity) -> tuple[str, dict | None, str]:
    """``("skip", metrics, why)`` when ``folder`` holds a complete run of the same job;
    ``("refuse", metrics, why)`` when it holds a finished run of another job (other overrides
    or another config); ``("run", None, why)`` otherwise (nothing, failed, killed, damaged)."""
    folder = Path(folder)
    m, problem = read_json_object(folder / "metrics.json")
    if m is None:
        return "run", None, problem
    if not isinstance(m.get("run_id"), str):
        return "run", None, "metrics.json carries no run identity"
    try:
        old = normalise_overrides(m.get("overrides"))
    except TypeError:
        return "run", None, "metrics.json has malformed overrides"
    if old != ident.overrides:
        return "refuse", m, (f"it holds a finished run of other overrides [{' '.join(old)}], not "
                             f"[{' '.join(ident.overrides)}]")
    if m.get("config_hash") != ident.config_hash:
        return "refuse", m, ("it holds a finished run of the same overrides but another config "
                             f"(hash {m.get('config_hash')}, now {ident.config_hash}): the config "
                             "files changed since")
    for name in m.get("files") or []:
        if isinstance(name, str) and not (folder / name).is_file():
            return "run", None, f"{name} of the finished run is missing"
    return "skip", m, f"finished before (run {m['run_id']})"
