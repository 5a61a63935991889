"""``torchfield-collect MULTIRUN_DIR``: one table from a sweep's jobs, with intervals over seeds.

Hydra has no aggregation of its own, so this reads the sweep folder directly. Each job
folder (one with ``.hydra/overrides.yaml``, or any entry named by a job number of the
sweep) gets its status from :func:`torchfield.app.jobs.folder_status`, the function a
resume (``resume=true``) asks too, together with what a resume does with it (skip, run,
keep):

- *finished*: ``metrics.json`` of the run the folder's ``.hydra/`` describes (same
  overrides, same config hash, the hash the sweep's latest launch asked for), with the files
  it lists (``result.npz``, the figure) present and from the same run;
- *failed*: ``error.json`` of that run (the job's exception);
- *unfinished*: neither (running now, killed, stopped without a record, stopped while
  drawing its figure);
- *stale*: the result belongs to other overrides or another config, or carries no run
  identity;
- *mixed*: files of two runs in one folder, or a job folder that is not the job the sweep's
  ``multirun.yaml`` asks for under that number (two sweeps into one folder);
- *corrupt*: a file that cannot be read or is not what it should be, or a job folder that
  is not a folder (what is wrong is said);
- *damaged*: a file of the result whose content is not what the job wrote: its SHA-256
  differs from the one ``run.json`` recorded when the job finished (the file is named);
- *missing*: asked for by ``multirun.yaml`` but without a folder (queued, or never launched).

Only finished jobs enter the statistics, and of those only jobs whose solver converged
(``--include-unconverged`` to include the others; they are listed either way). Per group and
metric, ``<metric>_n`` counts the finite values that enter the mean; ``<metric>_nonfinite``
those that were NaN or infinite (written as null).

Writes into the sweep folder (or ``--out``), whatever it finds:

- ``jobs.csv`` -- one row per job: its overrides, status, what is wrong, every scalar metric,
  the error; ``jobs.parquet`` too when pyarrow is installed;
- ``groups.csv`` -- finished jobs grouped by every override except ``seed`` (``--over``):
  counts, mean, standard deviation and a Student-t confidence interval of each metric;
- ``error_vs_ratio.png`` -- relative error vs sensor ratio, one line per topology and N
  (and per value of any other swept key), with the intervals as error bars.

Exit status 1 when any job is not finished (``--allow-incomplete``: 0 whenever the tables
were written), or when a table could not be written (a full disk, a read-only folder: one
line each, after the summary).
"""

from __future__ import annotations

import argparse
import csv
import io
import logging
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torchfield.io import write_text

from .jobs import (
    IDENTITY_IGNORED,
    PREVIOUS,
    STATUSES,
    SWEEP_RECORD,
    Status,
    _npz_run_id,  # noqa: F401 -- kept importable here
    folder_status,
    normalise_overrides,
    read_json_object,
    read_yaml,
    same_overrides,
    what_is,
)

__all__ = ["STATUSES", "Job", "classify", "collect", "expected_job_list", "expected_jobs", "find_jobs",
           "group_stats", "main", "report"]

log = logging.getLogger("torchfield.collect")

METRICS = ("rel_error", "rmse", "max_abs_error", "dist_to_exact", "iterations", "seconds", "lam_used",
           "posterior_std_mean", "posterior_coverage_95")


@dataclass
class Job:
    path: Path
    overrides: dict
    status: str  # one of STATUSES
    metrics: dict = field(default_factory=dict)
    error: str = ""
    problem: str = ""  # what is wrong (stale, mixed, corrupt, unfinished)
    action: str = "run"  # what resume=true does with it: skip, run, keep (jobs.folder_status)

    def row(self, root: Path) -> dict:
        scalars = {k: v for k, v in self.metrics.items()
                   if isinstance(v, (int, float, str, bool)) or v is None}
        for k in ("status", "run_id", "config_hash", "sweep_token", "job_num"):
            scalars.pop(k, None)
        return {"job": _rel(self.path, root), "status": self.status, **self.overrides,
                **scalars, "problem": self.problem, "error": self.error, "resume": self.action}

    @property
    def converged(self) -> bool:
        return self.metrics.get("converged") is not False


def _rel(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


def _parse_overrides(lines) -> dict:
    out = {}
    for item in lines or []:
        key, _, value = str(item).partition("=")
        key = key.strip().lstrip("+~")
        if key not in IDENTITY_IGNORED:
            out[key] = value
    return out


def _job(folder: Path, st: Status, overrides=None) -> Job:
    raw = st.overrides if st.overrides is not None else overrides
    return Job(folder, _parse_overrides(raw), st.status, st.metrics or {}, error=st.error,
               problem=st.note if st.status in ("finished", "failed") else st.reason,
               action=st.action)


def classify(folder, expected: list | None = None, expected_hash: str | None = None) -> Job:
    """The status of one job folder (never raises for what is inside the folder), decided by
    :func:`torchfield.app.jobs.folder_status`, the function a resume asks too."""
    folder = Path(folder)
    try:
        return _job(folder, folder_status(folder, expected=expected, expected_hash=expected_hash),
                    expected)
    except Exception as e:  # noqa: BLE001 -- no file may crash the aggregation
        return Job(folder, _parse_overrides(expected), "corrupt",
                   problem=f"cannot be read: {type(e).__name__}: {e}")


def _multirun_spec(root: Path) -> dict | None:
    cfg, _ = read_yaml(root / "multirun.yaml")
    return cfg if isinstance(cfg, dict) else None


def expected_hashes(root) -> list | None:
    """The config hash of each job (by number) that the sweep's latest launch asked for
    (``torchfield_sweep.json``, written by ``python -m torchfield -m``), or None."""
    rec, _ = read_json_object(Path(root) / SWEEP_RECORD)
    hashes = (rec or {}).get("config_hashes")
    return hashes if isinstance(hashes, list) else None


def expected_job_list(root) -> list[list[str]] | None:
    """The override lists of the jobs ``root/multirun.yaml`` expands to, in Hydra's job order
    (None if unknown: no multirun.yaml, another sweeper, or a file this cannot read)."""
    cfg = _multirun_spec(Path(root))
    if cfg is None:
        return None
    try:
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
        from hydra.core.override_parser.overrides_parser import OverridesParser

        hydra_cfg = cfg.get("hydra") or {}
        sweeper = hydra_cfg.get("sweeper") or {}
        if not str(sweeper.get("_target_", "BasicSweeper")).endswith("BasicSweeper"):
            return None
        args = list((hydra_cfg.get("overrides") or {}).get("task") or [])
        params = sweeper.get("params") or {}
        given = {str(a).split("=", 1)[0] for a in args}
        params_conf = [f"{k}={v}" for k, v in params.items() if k not in given]  # the command line wins
        parsed = OverridesParser.create().parse_overrides(params_conf + [str(a) for a in args])
        return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]
    except Exception:  # noqa: BLE001 -- a hand-edited or foreign multirun.yaml: no expectations
        return None


def expected_jobs(root) -> int | None:
    """The number of jobs ``root/multirun.yaml`` expands to (None if unknown)."""
    jobs = expected_job_list(root)
    return None if jobs is None else len(jobs)


def _numbered_subdirs(root: Path) -> bool:
    cfg = _multirun_spec(root) or {}
    sub = ((cfg.get("hydra") or {}).get("sweep") or {}).get("subdir")
    return sub in (None, "${hydra.job.num}")


def find_jobs(root) -> list[Job]:
    """Every job folder under ``root`` (any depth), classified, plus the jobs ``multirun.yaml``
    asks for that have no folder (status ``missing``); sorted by job number where numeric.

    A job folder is one holding ``.hydra/overrides.yaml`` or, in a sweep with numbered job
    folders, any entry named by a job number (a folder whose ``.hydra/`` is missing or
    unreadable, a symbolic link, a file): each is named as it is, never "no folder yet"."""
    root = Path(root)
    expected = expected_job_list(root)
    numbered = _numbered_subdirs(root)
    hashes = expected_hashes(root) if expected is not None and numbered else None
    found: dict[Path, None] = {}
    for ov in root.rglob(".hydra/overrides.yaml"):
        path = ov.parent.parent
        if PREVIOUS in path.relative_to(root).parts:
            continue  # an earlier run's outputs, moved aside by the job
        found[path] = None
    if numbered:
        with os.scandir(root) as entries:
            for entry in entries:
                if entry.name.isdigit() and (expected is not None or entry.is_dir()
                                             or entry.is_symlink()):
                    found[root / entry.name] = None
    jobs = []
    for path in found:
        rel = path.relative_to(root).parts
        num = int(rel[0]) if numbered and len(rel) == 1 and rel[0].isdigit() else None
        want = expected[num] if expected is not None and num is not None and num < len(expected) \
            else None
        h = hashes[num] if hashes is not None and num is not None and num < len(hashes) else None
        jobs.append(classify(path, want, h if isinstance(h, str) else None))
    if expected is not None and numbered:
        seen = set()
        for j in jobs:
            rel = j.path.relative_to(root).parts
            if len(rel) != 1 or not rel[0].isdigit():
                continue
            num = int(rel[0])
            seen.add(num)
            if j.status not in ("finished", "failed", "unfinished") or not j.overrides:
                continue  # already known not to be this sweep's result
            if num >= len(expected):
                j.status, j.action, j.problem = "mixed", "keep", (
                    f"not a job of this sweep: multirun.yaml asks for {len(expected)} jobs (left "
                    "from another sweep in this folder)")
                continue
            want = normalise_overrides(expected[num])
            have = normalise_overrides([f"{k}={v}" for k, v in j.overrides.items()])
            if not same_overrides(have, want):
                # a resume of this sweep judges the files by its own job's overrides: a finished
                # result of other overrides it keeps, anything else it runs again
                j.action = "keep" if j.status == "finished" else "run"
                j.status, j.problem = "mixed", (
                    f"its overrides [{' '.join(have)}] are not job {num} of multirun.yaml "
                    f"[{' '.join(want)}] (another sweep wrote into this folder)")
        for num, ovs in enumerate(expected):
            if num not in seen:
                jobs.append(Job(root / str(num), _parse_overrides(ovs), "missing",
                                problem="no folder yet (queued, or never launched)"))

    def order(job):
        rel = Path(_rel(job.path, root)).parts
        return [(0, int(p)) if p.isdigit() else (1, p) for p in rel]

    return sorted(jobs, key=order)


def _t_quantile(q: float, dof: int) -> float:
    from scipy.stats import t

    return float(t.ppf(q, dof))


def _value(v):
    """A metric value as a float (NaN for null/non-numbers), or None when it is no number at all."""
    if v is None:
        return math.nan
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)):
        return float(v)
    return None


def group_stats(jobs: list[Job], over=("seed",), metrics=METRICS, confidence: float = 0.95,
                include_unconverged: bool = False) -> list[dict]:
    """Counts, mean, std and a Student-t interval of each metric, grouping finished jobs by the
    overrides other than ``over``.

    Columns per group: ``jobs`` (finished jobs in the group), ``unconverged`` (of those, whose
    solver did not converge; left out of the statistics unless ``include_unconverged``),
    ``used`` (jobs entering the statistics), and per metric ``<m>_n`` (finite values),
    ``<m>_nonfinite`` (NaN, inf or null), ``<m>_mean``, ``<m>_std``, ``<m>_ci_low``,
    ``<m>_ci_high``. Fewer than two finite values give no interval (NaN)."""
    finished = [j for j in jobs if j.status == "finished"]
    keys = sorted({k for j in jobs for k in j.overrides if k not in over})
    groups: dict[tuple, list[Job]] = {}
    for j in finished:
        groups.setdefault(tuple(j.overrides.get(k, "") for k in keys), []).append(j)
    out = []
    for gkey, members in groups.items():
        used = [j for j in members if include_unconverged or j.converged]
        row = dict(zip(keys, gkey))
        row.update(jobs=len(members), unconverged=sum(not j.converged for j in members), used=len(used))
        for m in metrics:
            raw = [_value(j.metrics.get(m)) for j in used if m in j.metrics]
            raw = [v for v in raw if v is not None]
            if not raw:
                continue
            vals = np.array([v for v in raw if math.isfinite(v)], dtype=float)
            row[f"{m}_n"] = len(vals)
            row[f"{m}_nonfinite"] = len(raw) - len(vals)
            mean = float(vals.mean()) if len(vals) else math.nan
            std = float(vals.std(ddof=1)) if len(vals) > 1 else math.nan
            half = (_t_quantile(0.5 + confidence / 2, len(vals) - 1) * std / math.sqrt(len(vals))
                    if len(vals) > 1 else math.nan)
            row.update({f"{m}_mean": mean, f"{m}_std": std, f"{m}_ci_low": mean - half,
                        f"{m}_ci_high": mean + half})
        # The plot's x and the line's identity, from the first member (equal within a group).
        for k in ("ratio", "N", "network"):
            row.setdefault(f"_{k}", members[0].metrics.get(k))
        out.append(row)
    return out


def _cell(v):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return v


def _write_csv(path: Path, rows: list[dict], first=()):
    cols = list(first) + sorted({k for r in rows for k in r if k not in first and not k.startswith("_")})
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(v) for k, v in r.items() if k in cols})
    return write_text(path, buf.getvalue())


def _write_parquet(path: Path, rows: list[dict]):
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = sorted({k for r in rows for k in r})
    # One type per column: numbers stay numbers only where every value is one.
    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        numeric = all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in vals)
        data[c] = [None if v is None else (float(v) if numeric else str(v)) for v in vals]
    pq.write_table(pa.table(data), path)
    return path


_COUNTS = ("jobs", "unconverged", "used")


def plot_error_vs_ratio(groups: list[dict], path: Path, metric: str = "rel_error"):
    """One line per (topology, N, other swept keys): mean error vs sensor ratio, CI bars."""
    from torchfield.plots import plot_sweep

    # Only the overrides name a line: drop the counts and every other metric's columns.
    stats = tuple(f"{m}_" for m in METRICS)
    rows = [{k: v for k, v in g.items() if k.startswith(("_", f"{metric}_")) or k not in _COUNTS and not k.startswith(stats)} for g in groups]
    rows = [{k: v for k, v in r.items() if not k.endswith(("_n", "_nonfinite"))} for r in rows]
    return plot_sweep(rows, path, metric=metric)


def _write_outputs(jobs, groups, out: Path, over, plot, root):
    """Write jobs.csv, jobs.parquet, groups.csv and the figure; ``(files, warnings, errors)``:
    a file that cannot be written (a full disk, a read-only folder) is one entry of
    ``errors`` and never stops the others or the report."""
    files, warnings, errors = {}, [], []

    def attempt(name, fn):
        try:
            return fn()
        except OSError as e:
            errors.append(f"{name} not written: {e.strerror or e} ({type(e).__name__}, errno "
                          f"{e.errno})" if e.errno else f"{name} not written: {e}")
            return None

    attempt(f"{out}/", lambda: out.mkdir(parents=True, exist_ok=True))
    if not out.is_dir():
        return files, warnings, errors
    rows = [j.row(root) for j in jobs]
    override_keys = sorted({k for j in jobs for k in j.overrides})
    p = attempt("jobs.csv", lambda: _write_csv(out / "jobs.csv", rows,
                                               ["job", "status", *override_keys, "problem"]))
    if p:
        files["jobs"] = p
    try:
        pq = _write_parquet(out / "jobs.parquet", rows)
        if pq:
            files["parquet"] = pq
    except Exception as e:  # noqa: BLE001 -- the CSV is the table; parquet is a convenience
        warnings.append(f"jobs.parquet not written: {type(e).__name__}: {e}")
    p = attempt("groups.csv", lambda: _write_csv(out / "groups.csv", groups,
                                                 [k for k in override_keys if k not in over] + list(_COUNTS)))
    if p:
        files["groups"] = p
    if plot and any(g.get("_ratio") is not None and not math.isnan(g.get("rel_error_mean", math.nan))
                    for g in groups):
        try:
            files["plot"] = plot_error_vs_ratio(
                [g for g in groups if not math.isnan(g.get("rel_error_mean", math.nan))],
                out / "error_vs_ratio.png")
        except Exception as e:  # noqa: BLE001 -- a figure never costs the tables
            warnings.append(f"error_vs_ratio.png not written: {type(e).__name__}: {e}")
    return files, warnings, errors


def collect(root, out=None, over=("seed",), confidence: float = 0.95, plot: bool = True,
            include_unconverged: bool = False) -> dict:
    """Classify every job of the sweep folder ``root`` and write the tables into ``out``
    (default ``root``). Raises only when ``root`` is no sweep folder; files that cannot be
    written are listed in ``res["write_errors"]``."""
    root = Path(root)
    if not root.is_dir():
        if not os.path.lexists(root):
            raise FileNotFoundError(f"no such sweep folder: {root}")
        raise NotADirectoryError(f"{root} is {what_is(root)}, not a sweep folder")
    out = Path(out) if out else root
    jobs = find_jobs(root)
    if not jobs:
        raise FileNotFoundError(f"no Hydra job folders (.hydra/overrides.yaml) under {root}")
    override_keys = sorted({k for j in jobs for k in j.overrides})
    groups = group_stats(jobs, over=over, confidence=confidence, include_unconverged=include_unconverged)
    files, warnings, errors = _write_outputs(jobs, groups, out, over, plot, root)
    counts = {s: sum(j.status == s for j in jobs) for s in STATUSES}
    expected = expected_jobs(root)
    return {"jobs": jobs, "groups": groups, "counts": counts, "expected": expected, "files": files,
            "over": over, "override_keys": override_keys, "warnings": warnings,
            "write_errors": errors, "include_unconverged": include_unconverged}


def _fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.4g}"


def _ov(j: Job) -> str:
    return " ".join(f"{k}={v}" for k, v in j.overrides.items())


REPORT_MAX_LISTED = 50


def report(res: dict, root: Path, confidence: float) -> str:
    c, jobs = res["counts"], res["jobs"]
    folders = sum(j.status != "missing" for j in jobs)
    lines = [f"{folders} job folders in {root}: " + ", ".join(f"{c[s]} {s}" for s in STATUSES
                                                              if s != "missing" and (c[s] or s in ("finished", "failed", "unfinished")))]
    if c["missing"]:
        lines.append(f"the sweep asked for {res['expected']} jobs: {c['missing']} have no folder yet "
                     "(queued or never launched)")
    # Jobs of an older version that recorded no hashes: one line for all, not one each.
    unverified = [j for j in jobs if j.status == "finished" and j.problem.startswith("unverified")]
    if unverified:
        lines.append(f"{len(unverified)} finished job(s) are unverified: their run.json holds no "
                     "SHA-256 of their files (written by an older torchfield), so an alteration "
                     "cannot be detected; a resume keeps them")
    quiet = {id(j) for j in unverified}
    listed = [j for j in jobs if (j.status != "finished" or j.problem) and id(j) not in quiet]
    for j in listed[:REPORT_MAX_LISTED]:
        detail = j.error if j.status == "failed" else j.problem
        lines.append(f"  {j.status:10s} {_rel(j.path, root)}  [{_ov(j)}]  {detail}")
    if len(listed) > REPORT_MAX_LISTED:
        lines.append(f"  ... and {len(listed) - REPORT_MAX_LISTED} more (jobs.csv lists every job)")
    unconv = [j for j in jobs if j.status == "finished" and not j.converged]
    if unconv:
        how = ("included in the means (--include-unconverged)" if res.get("include_unconverged")
               else "left out of the means; --include-unconverged to include them")
        lines.append(f"{len(unconv)} finished job(s) did not converge, {how}:")
        lines += [f"  unconverged {_rel(j.path, root)}  [{_ov(j)}]" for j in unconv]
    # What a resume does is what folder_status says, the decision the resume itself takes.
    rerun = [j for j in jobs if j.action == "run"]
    if rerun:
        nums = ", ".join(_rel(j.path, root) for j in rerun)
        lines.append(f"a resume (the same command with resume=true) would rerun {len(rerun)} job(s): {nums}")
    kept = [j for j in jobs if j.action == "keep"]
    if kept:
        nums = ", ".join(_rel(j.path, root) for j in kept)
        lines.append(f"a resume leaves {len(kept)} folder(s) as they are ({nums}): running now, or holding "
                     "what is not this sweep's result; move them away, or sweep into a new folder")
    # Keys with one value across the sweep (experiment=..., threads=1) say nothing per group.
    keys = [k for k in res["override_keys"] if k not in res["over"]
            and len({j.overrides.get(k) for j in jobs}) > 1]
    if res["groups"]:
        lines.append(f"rel_error by {', '.join(keys) or '(no overrides)'}: mean "
                     f"[{100 * confidence:g} % CI over {', '.join(res['over'])}]")
        for g in res["groups"]:
            label = " ".join(f"{k}={g.get(k, '')}" for k in keys)
            extra = ""
            if g.get("rel_error_nonfinite"):
                extra += f"  ({g['rel_error_nonfinite']} non-finite)"
            if g.get("unconverged"):
                extra += f"  ({g['unconverged']} unconverged)"
            lines.append(f"  {label:50s} n={g.get('rel_error_n', 0)}  {_fmt(g.get('rel_error_mean'))}  "
                         f"[{_fmt(g.get('rel_error_ci_low'))}, {_fmt(g.get('rel_error_ci_high'))}]{extra}")
    lines += [f"warning: {w}" for w in res.get("warnings", [])]
    lines += [f"error: {e}" for e in res.get("write_errors", [])]
    lines += [f"wrote {p}" for p in res["files"].values()]
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(prog="torchfield-collect", description=__doc__.split("\n\n")[0])
    p.add_argument("sweep", type=Path, help="a Hydra multirun folder, e.g. multirun/2026-01-01/12-00-00")
    p.add_argument("--out", type=Path, default=None, help="where the tables go (default: the sweep folder)")
    p.add_argument("--over", nargs="*", default=["seed"],
                   help="overrides to average over (default: seed); the others define the groups")
    p.add_argument("--confidence", type=float, default=0.95, help="confidence level (default 0.95)")
    p.add_argument("--no-plot", action="store_true", help="skip error_vs_ratio.png")
    p.add_argument("--include-unconverged", action="store_true",
                   help="include jobs whose solver did not converge in the means (default: listed, left out)")
    p.add_argument("--allow-incomplete", action="store_true",
                   help="exit 0 even when some jobs are not finished (default: exit 1)")
    # exit 1 on an incomplete sweep: the default behaviour, accepted as a flag too
    p.add_argument("--strict", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if not 0 < a.confidence < 1:
        p.error(f"--confidence={a.confidence}: must lie in (0, 1)")
    try:
        res = collect(a.sweep, a.out, over=tuple(a.over), confidence=a.confidence, plot=not a.no_plot,
                      include_unconverged=a.include_unconverged)
    except OSError as e:
        sys.exit(f"torchfield-collect: {e}")
    incomplete = sum(n for s, n in res["counts"].items() if s != "finished")
    status = 1 if res["write_errors"] or (incomplete and not a.allow_incomplete) else 0
    try:
        print(report(res, a.sweep, a.confidence), flush=True)
    except BrokenPipeError:  # `torchfield-collect ... | head`: the reader has what it wanted
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), sys.stdout.fileno())
    return status


if __name__ == "__main__":
    sys.exit(main())
