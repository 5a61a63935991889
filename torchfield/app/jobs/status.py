"""What a job folder holds, and what ``resume=true`` does with it: :func:`folder_status`, the one
decision that a resume and ``torchfield-collect`` share."""

from __future__ import annotations

import contextlib
import os
import socket
from dataclasses import dataclass
from pathlib import Path

from torchfield.io import regular_file

from .files import HASHED, HASHES, file_sha256, what_is
from .identity import JobIdentity, config_hash_of_file, normalise_overrides, same_overrides
from .lock import _lock_holder
from .records import _unreadable, read_json_object, read_yaml

__all__ = ["ACTIONS", "STATUSES", "Status", "folder_status", "job_status", "resume_decision"]

#: The statuses of a job folder (see :func:`folder_status`).
STATUSES = ("finished", "failed", "unfinished", "stale", "mixed", "corrupt", "damaged", "missing")
#: What ``resume=true`` does with a folder: skip it, run the job (again), keep it untouched.
ACTIONS = ("skip", "run", "keep")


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
