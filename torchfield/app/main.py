"""``torchfield`` / ``python -m torchfield``: one configured job, or a sweep with ``-m``.

    python -m torchfield                                   # the default: paper's grid case
    python -m torchfield network=chain sensors.ratio=0.5
    python -m torchfield -m network=chain,grid sensors.ratio=0.1,0.2,0.3,0.5 network.n=100,400,2500
    python -m torchfield experiment=paper_chain
    python -m torchfield mode=observability observability.n=10000

Where the configs come from: ``$TORCHFIELD_CONFIG_DIR`` if set, else the repository's
``conf/`` (a clone or an editable install), else the copy of it that a wheel ships inside the
package (``torchfield/conf/``). Add your own groups with Hydra's ``--config-dir``.

Before Hydra creates any folder, the command line is composed and checked here: a bad
override, an unknown key (``+lamda=1``) or, for a single run, a value out of range or a job
too large for the memory is reported in one line and nothing is written. A job then locks
its folder, moves an earlier run's outputs aside, validates, runs, and writes its files
(:mod:`.run`); in a sweep each failure is one log line and the sweep ends with a summary and
exit status 1 if any job failed. What stops a whole run or sweep from outside a job (a full
disk or a read-only folder while Hydra writes its files, a sweep folder that cannot be
locked, a launcher's worker process that died, SIGTERM) is one ``torchfield:`` line too,
after the summary of what finished, never a traceback.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import secrets
import signal
import sys
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from torchfield.io import write_json
from torchfield.memory import MemoryLimitError

from .config import ConfigError, _check_keys, job_config, register, to_config
from .jobs import (
    SWEEP_RECORD,
    FolderBusy,
    JobIdentity,
    blocked_job_folders,
    config_hash,
    folder_lock,
    read_json_object,
    resume_decision,
    what_is,
)
from .run import Interrupted, config_container, run_job, start_job, write_failure

__all__ = ["SweepSummary", "config_dir", "main"]

log = logging.getLogger("torchfield.app")

#: Exceptions whose message says what is wrong: one line, no traceback (that is in error.json).
REPORTED = (ValueError, RuntimeError, FloatingPointError, OSError, KeyError, MemoryError, ImportError)


def config_dir() -> Path:
    """The folder holding ``config.yaml`` (see the module docstring for the search order)."""
    env = os.environ.get("TORCHFIELD_CONFIG_DIR")
    if env:
        return Path(env).expanduser().resolve()
    here = Path(__file__).resolve()
    repo = here.parents[2]
    if (repo / "pyproject.toml").is_file() and (repo / "conf" / "config.yaml").is_file():
        return repo / "conf"  # a clone, or an editable install of one
    return here.parents[1] / "conf"  # the copy a wheel ships (setup.py copies conf/ there)


register()  # the schema (and the tf_uid resolver) must be registered before Hydra composes

# One process's sweep: filled by SweepSummary (Hydra callbacks run in the launching process).
_SWEEP: dict = {}


def _message(e: BaseException) -> str:
    if isinstance(e, KeyError) and e.args:
        return str(e.args[0])
    return str(e) or type(e).__name__


def _to_log_files(level: int, msg: str):
    """Write ``msg`` to the job's log file(s) only; the console gets the ``torchfield:`` line."""
    rec = log.makeRecord(log.name, level, __file__, 0, msg, None, None)
    for h in logging.getLogger().handlers:
        if isinstance(h, logging.FileHandler):
            h.handle(rec)


def _restore_hydra_files(outdir: Path, previous: dict):
    """Put back the ``.hydra/overrides.yaml`` and ``config.yaml`` of the run a resume refused
    to overwrite (Hydra rewrote them before the job could look)."""
    run, _ = read_json_object(outdir / "run.json")
    if not run or not previous or run.get("run_id") != previous.get("run_id"):
        return
    hyd = outdir / ".hydra"
    with contextlib.suppress(OSError, ValueError, TypeError):
        if isinstance(run.get("raw_overrides"), list):
            OmegaConf.save(OmegaConf.create(run["raw_overrides"]), hyd / "overrides.yaml")
        if isinstance(run.get("config"), dict):
            OmegaConf.save(OmegaConf.create(run["config"]), hyd / "config.yaml")


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="config")
def _app(cfg: DictConfig):
    hc = HydraConfig.get()
    outdir = Path(hc.runtime.output_dir)
    single = hc.mode == RunMode.RUN
    num = hc.job.get("num") if not single else None
    raw = list(hc.overrides.task)
    label = "" if single else f"job {num} [{' '.join(raw)}]: "
    try:
        container = config_container(cfg)
    except Exception as e:  # noqa: BLE001 -- an interpolation that does not resolve
        container, bad = {}, e
    else:
        bad = None
    ident = JobIdentity.create(container, raw, num)
    resume = str(container.get("resume", False)).lower() == "true"
    try:
        with folder_lock(outdir, ident, what="job folder"):
            if resume:
                decision, previous, why = resume_decision(outdir, ident)
                if decision == "skip":
                    log.info("%s%s: skipped (resume=true)", label, why)
                    _SWEEP.setdefault("skipped", []).append(num)
                    return previous
                if decision == "refuse":
                    _restore_hydra_files(outdir, previous)
                    raise FolderBusy(f"{outdir}: not overwritten: {why}; resume=true only reruns "
                                     "jobs of the same sweep (use a new hydra.sweep.dir)")
            start_job(outdir, ident, container)
            try:
                if bad is not None:
                    raise ConfigError(f"the config does not resolve: {bad}")
                conf = to_config(cfg)
            except Exception as e:
                write_failure(outdir, e, ident)
                raise
            return run_job(conf, outdir, ident, prepared=True)
    except FolderBusy as e:
        # Hydra rewrote .hydra/ before this job could look: give the running job its own back.
        run, _ = read_json_object(outdir / "run.json")
        if run and "not overwritten" not in str(e):
            _restore_hydra_files(outdir, run)
        return _report(e, single, label, num)
    except Exception as e:  # noqa: BLE001 -- every failure of a job is reported in one line
        return _report(e, single, label, num)


def _report(e: BaseException, single: bool, label: str, num):
    """One line for a failed job: ``torchfield: ...`` and exit 1 for a single run, a log line
    for a sweep's job (the sweep goes on); a bug in a single run keeps its traceback."""
    known = isinstance(e, REPORTED)
    if single and not known:
        raise e  # a bug: Hydra shows the (trimmed) traceback; error.json has it in full
    msg = _message(e) if known else f"{type(e).__name__}: {_message(e)}"
    if single:
        _to_log_files(logging.ERROR, msg)
        raise SystemExit(f"torchfield: {msg}") from None
    log.error("%sfailed: %s", label, msg)
    _SWEEP.setdefault("failed", []).append(num)
    # the sweep goes on; SweepSummary reports the failures at the end


def sweep_summary(root, token: str | None = None) -> tuple[str, int]:
    """``(line, failed)``: what this launch of the sweep in ``root`` finished, skipped and
    failed, counted from the job folders (so jobs run by joblib or submitit in other processes
    count too; ``token``: this launch's ``TORCHFIELD_SWEEP_TOKEN``)."""
    root = Path(root)
    counts = {"finished": 0, "failed": 0, "skipped": len(set(_SWEEP.get("skipped", [])))}
    with contextlib.suppress(OSError):
        for ov in sorted(root.rglob(".hydra/overrides.yaml")):
            job = ov.parent.parent
            for name, status in (("metrics.json", "finished"), ("error.json", "failed")):
                rec, _ = read_json_object(job / name)
                if rec and token and rec.get("sweep_token") == token:
                    counts[status] += 1
    failed = max(counts["failed"], len(set(_SWEEP.get("failed", []))))
    parts = [f"{counts['finished']} finished"]
    if counts["skipped"]:
        parts.append(f"{counts['skipped']} skipped (finished before)")
    parts.append(f"{failed} failed")
    return f"sweep {root}: {', '.join(parts)}; `torchfield-collect {root}` for the table", failed


def _write_sweep_record(root: Path):
    """What this launch asks of each job (``torchfield_sweep.json``): ``torchfield-collect``
    compares every job's config hash with it, so a job left from a launch with other config
    files is not taken for this one's."""
    jobs, hashes = _SWEEP.get("jobs"), _SWEEP.get("hashes")  # None: unknown (another sweeper)
    if not _SWEEP.get("multirun"):
        return  # a sweep not started by main() (Hydra's API): nothing planned to record
    try:
        write_json(root / SWEEP_RECORD, {
            "sweep_token": _SWEEP.get("token"), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "config_dir": str(config_dir()), "jobs": jobs, "config_hashes": hashes})
    except OSError as e:
        log.warning("%s not written (%s): torchfield-collect cannot check the jobs' configs "
                    "against this launch", root / SWEEP_RECORD, e.strerror or e)


class SweepSummary(Callback):
    """Registered in ``conf/hydra/default.yaml``: records what the launch asks of each job
    (``torchfield_sweep.json``) and ends a sweep with one line per outcome, from the job
    folders (so jobs run by joblib or submitit in other processes count too)."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        planned = {k: _SWEEP[k] for k in ("jobs", "hashes", "multirun") if k in _SWEEP}
        _SWEEP.clear()
        _SWEEP.update(planned)
        _SWEEP["dir"] = str(config.hydra.sweep.dir)
        _SWEEP["token"] = os.environ.get("TORCHFIELD_SWEEP_TOKEN")
        _write_sweep_record(Path(_SWEEP["dir"]))

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        root = Path(_SWEEP.get("dir") or str(config.hydra.sweep.dir))
        line, failed = sweep_summary(root, _SWEEP.get("token"))
        _SWEEP["n_failed"] = failed
        _SWEEP["summarised"] = True
        log.info("%s", line)


# ---------------------------------------------------------------- checks before Hydra runs
def _short(e: BaseException, overrides) -> str:
    """One line for a composition error (Hydra prints the search path and a hint after it)."""
    from hydra.errors import MissingConfigException

    if isinstance(e, MissingConfigException) and getattr(e, "options", None):
        missing = str(getattr(e, "missing_cfg_file", "") or "")
        group, _, name = missing.rpartition("/")
        given = next((o for o in overrides if o.lstrip("+~").startswith(f"{group}=")), f"{group}={name}")
        return (f"{given}: no option {name!r} in config group {group!r}; choose one of: "
                f"{', '.join(sorted(e.options))}")
    text = str(e).strip()
    cause = e.__cause__
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    first = lines[0] if lines else type(e).__name__
    if cause is not None and str(cause).strip():
        detail = str(cause).strip().splitlines()[0].strip()
        key = next((ln.split(":", 1)[1].strip() for ln in str(cause).splitlines()
                    if ln.strip().startswith("full_key:")), "")
        first = f"{key}: {detail}" if key else f"{first}: {detail}"
        if key and "not in" in detail:  # a misspelt key without '+': name the closest one
            from .config import AppConfig

            parent, _, leaf = key.rpartition(".")
            close = _closest_key(parent, leaf, AppConfig)
            if close:
                first += f" (did you mean {close}?)"
    return first.replace("\t", " ")


def _closest_key(parent: str, leaf: str, schema) -> str | None:
    """The declared key nearest to ``leaf`` under the dotted ``parent`` of the schema."""
    import dataclasses
    import difflib

    cls = schema
    for part in [p for p in parent.split(".") if p]:
        fields = {f.name: f for f in dataclasses.fields(cls)}
        if part not in fields or not callable(fields[part].default_factory):
            return None
        cls = type(fields[part].default_factory())
        if not dataclasses.is_dataclass(cls):
            return None
    names = [f.name for f in dataclasses.fields(cls)]
    close = difflib.get_close_matches(leaf, names, n=1, cutoff=0.6)
    return (f"{parent}.{close[0]}" if parent else close[0]) if close else None


def _make_hydra(args):
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.config_search_path import SearchPathQuery

    sp = create_config_search_path(str(config_dir()))
    if args.config_dir is not None:
        d = os.path.abspath(args.config_dir)
        if not os.path.isdir(d):
            raise SystemExit(f"torchfield: --config-dir {d}: no such folder")
        sp.prepend(provider="command-line", path=f"file://{d}", anchor=SearchPathQuery(provider="schema"))
    return Hydra.create_main_hydra2(task_name="torchfield", config_search_path=sp)


def _sweep_jobs(h, config_name, overrides) -> tuple[list[list[str]] | None, DictConfig]:
    """The job override lists of a ``-m`` sweep as the basic sweeper expands them (None for
    another sweeper), and the sweep's composed config."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    cfg = h.compose_config(config_name, list(overrides), run_mode=RunMode.MULTIRUN,
                           with_log_configuration=False)
    if not str(cfg.hydra.sweeper.get("_target_", "")).endswith("BasicSweeper"):
        return None, cfg
    params = cfg.hydra.sweeper.get("params") or {}
    args = [f"{k}={v}" for k, v in params.items()] + list(overrides)
    parsed = OverridesParser.create(config_loader=h.config_loader).parse_overrides(args)
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch], cfg


PRECHECK_MAX_JOBS = 256


def precheck(argv) -> dict:
    """Compose what the command line asks for and refuse it in one line (SystemExit) before
    Hydra creates a folder. Returns ``{"multirun", "jobs", "sweep_dir", "hashes"}`` for the
    caller (``hashes``: the config hash each job of a sweep will carry, None where unknown)."""
    from hydra._internal.utils import get_args_parser
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from .build import check_job_memory

    args = get_args_parser().parse_args(argv)
    info = {"multirun": bool(args.multirun), "jobs": None, "sweep_dir": None, "hashes": None}
    if (args.help or args.hydra_help or args.cfg or args.info or args.shell_completion
            or getattr(args, "experimental_rerun", None) or args.config_path):
        return info
    overrides = list(args.overrides)
    config_name = args.config_name or "config"
    job = overrides
    try:
        h = _make_hydra(args)
        try:
            if args.multirun:
                jobs, sweep_cfg = _sweep_jobs(h, config_name, overrides)
                info["jobs"] = jobs
                raw_sweep = OmegaConf.to_container(sweep_cfg.hydra.sweep, resolve=False)
                raw_dir = raw_sweep.get("dir")
                if isinstance(raw_dir, str) and "${" not in raw_dir:
                    info["sweep_dir"] = raw_dir
                    if raw_sweep.get("subdir") == "${hydra.job.num}":
                        # what is not a folder where a job's goes: Hydra's mkdir would stop the sweep
                        blocked = blocked_job_folders(raw_dir, jobs)
                        if blocked:
                            raise SystemExit(f"torchfield: {'; '.join(blocked)}; nothing was run")
                hashes = []
                for job in (jobs or [])[:PRECHECK_MAX_JOBS]:
                    cfg = h.compose_config(config_name, job, run_mode=RunMode.RUN,
                                           with_log_configuration=False)
                    _check_keys(job_config(cfg))  # range errors: the job's own error.json
                    try:  # the identity each job will carry (jobs.JobIdentity.config_hash)
                        hashes.append(config_hash(config_container(cfg)))
                    except Exception:  # noqa: BLE001 -- an interpolation that does not resolve
                        hashes.append(None)
                if jobs is not None:
                    info["hashes"] = hashes + [None] * (len(jobs) - len(hashes))
            else:
                cfg = h.compose_config(config_name, overrides, run_mode=RunMode.RUN,
                                       with_log_configuration=False)
                conf = to_config(cfg)
                if conf.mode.name == "reconstruct":
                    check_job_memory(conf)
        finally:
            GlobalHydra.instance().clear()
    except (ConfigError, MemoryLimitError) as e:
        where = "" if not args.multirun else f"[{' '.join(job)}] "
        raise SystemExit(f"torchfield: {where}{e}") from None
    except (HydraException, OmegaConfBaseException) as e:
        raise SystemExit(f"torchfield: {_short(e, job)}") from None
    return info


def _interrupted(signum, frame):
    """SIGTERM: one "interrupted" line in the log (and on the console), joblib's worker
    processes stopped too, then exit 128 + signum; a job being run writes its error.json."""
    name = signal.Signals(signum).name
    log.error("interrupted by %s (pid %d)", name, os.getpid())
    if _SWEEP.get("multirun"):
        with contextlib.suppress(Exception):
            from joblib.externals.loky import get_reusable_executor

            get_reusable_executor().shutdown(wait=False, kill_workers=True)
    raise Interrupted(128 + signum, f"interrupted by {name}")


def _stopped(e: BaseException) -> str | None:
    """One line for what stops a run or sweep outside a job's own handling, or None (a bug:
    its traceback is shown)."""
    if isinstance(e, FileExistsError) and e.filename and not os.path.isdir(e.filename):
        return (f"{e.filename} is {what_is(e.filename)}, not a folder: nothing can be written "
                f"there (FileExistsError: {e.strerror or e})")
    if isinstance(e, OSError):
        what = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is exceeded",
                errno.EROFS: "the file system is read-only",
                errno.EACCES: "permission denied", errno.EPERM: "permission denied"}.get(e.errno)
        where = f": {e.filename}" if getattr(e, "filename", None) else ""
        detail = e.strerror or str(e)
        return f"{what or detail}{where} ({type(e).__name__}: {detail})" if what else \
            f"{type(e).__name__}: {detail}{where}"
    names = {c.__name__ for c in type(e).__mro__}
    if names & {"TerminatedWorkerError", "BrokenProcessPool", "BrokenExecutor"}:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return (f"a worker process of the launcher died ({type(e).__name__}: {first}); the same "
                "command with resume=true (and the same hydra.sweep.dir) runs the jobs it stopped")
    return None


def _finish(info: dict, why: str | None = None, code: int = 1):
    """End a run or sweep that was stopped: the sweep's summary, then the reason in one line."""
    if info["multirun"] and not _SWEEP.get("summarised"):
        root = _SWEEP.get("dir") or info.get("sweep_dir")
        if root:
            line, _ = sweep_summary(root, os.environ.get("TORCHFIELD_SWEEP_TOKEN"))
            print(f"torchfield: {line}", file=sys.stderr)
    if why is None:
        raise SystemExit(code)
    raise SystemExit(f"torchfield: {why}")


def main():
    """Console-script entry point (``torchfield``)."""
    conf = config_dir()
    if not (conf / "config.yaml").is_file():
        sys.exit(f"torchfield: no config.yaml in {conf}; set TORCHFIELD_CONFIG_DIR to the conf/ folder "
                 "of a torchfield checkout")
    info = precheck(sys.argv[1:])
    _SWEEP.clear()
    _SWEEP["multirun"] = info["multirun"]
    if info["multirun"]:
        os.environ.setdefault("TORCHFIELD_SWEEP_TOKEN", secrets.token_hex(8))
        if info.get("jobs") is not None:
            _SWEEP["jobs"], _SWEEP["hashes"] = info["jobs"], info.get("hashes")
    with contextlib.suppress(ValueError):  # not the main thread
        signal.signal(signal.SIGTERM, _interrupted)
    # Errors outside a job (Hydra writing .hydra/, a launcher) reach this function instead of
    # Hydra's traceback printer: they are reported in one line below.
    os.environ.setdefault("HYDRA_FULL_ERROR", "1")
    lock = contextlib.nullcontext()
    if info["multirun"] and info["sweep_dir"]:
        lock = folder_lock(Path(info["sweep_dir"]), what="sweep folder")
    try:
        with lock:
            _app()
    except FolderBusy as e:
        sys.exit(f"torchfield: {e}; wait for that sweep to end, or choose another hydra.sweep.dir")
    except Interrupted as e:
        _finish(info, None, e.code)
    except (HydraException, OmegaConfBaseException) as e:  # what Hydra itself refuses (--cfg ...)
        sys.exit(f"torchfield: {_short(e, sys.argv[1:])}")
    except Exception as e:  # classified by _stopped; a bug is re-raised
        why = _stopped(e)
        if why is None:
            raise
        if info["multirun"] and info["sweep_dir"] and not _SWEEP.get("dir") and isinstance(e, OSError):
            why = f"the sweep folder {info['sweep_dir']} cannot be used: {why}"
        _finish(info, why)
    if info["multirun"] and _SWEEP.get("n_failed"):
        sys.exit(f"torchfield: {_SWEEP['n_failed']} job(s) of the sweep failed (each logged above); "
                 f"`torchfield-collect {_SWEEP.get('dir')}` gives every job's status")


if __name__ == "__main__":
    main()
