"""``torchfield-collect MULTIRUN_DIR``: one table from a sweep's jobs, with intervals over seeds.

Hydra has no aggregation of its own, so this reads the sweep folder directly. Each job
folder (one with ``.hydra/overrides.yaml``) is

- *finished* when it holds ``metrics.json`` (written last, atomically, by the job),
- *failed* when it holds ``error.json`` (the job's exception), and
- *unfinished* otherwise (still running, killed, or its node died).

Jobs the sweep asked for but that never got a folder (still queued on a cluster) are counted
against the sweep's size, which is recomputed from ``multirun.yaml``.

Writes into the sweep folder (or ``--out``):

- ``jobs.csv`` -- one row per job: its overrides, status, every scalar metric, the error;
  ``jobs.parquet`` too when pyarrow is installed;
- ``groups.csv`` -- finished jobs grouped by every override except ``seed`` (``--over``):
  count, mean, standard deviation and a Student-t confidence interval of each metric;
- ``error_vs_ratio.png`` -- relative error vs sensor ratio, one line per topology and N
  (and per value of any other swept key), with the intervals as error bars.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from torchfield.io import write_text

__all__ = ["Job", "collect", "expected_jobs", "find_jobs", "group_stats", "main"]

METRICS = ("rel_error", "rmse", "max_abs_error", "dist_to_exact", "iterations", "seconds")


@dataclass
class Job:
    path: Path
    overrides: dict
    status: str  # finished | failed | unfinished
    metrics: dict = field(default_factory=dict)
    error: str = ""

    def row(self, root: Path) -> dict:
        scalars = {k: v for k, v in self.metrics.items()
                   if isinstance(v, (int, float, str, bool)) or v is None}
        scalars.pop("status", None)
        return {"job": str(self.path.relative_to(root)), "status": self.status, **self.overrides,
                **scalars, "error": self.error}


def _parse_overrides(lines) -> dict:
    out = {}
    for item in lines or []:
        key, _, value = str(item).partition("=")
        out[key.lstrip("+~")] = value
    return out


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # atomic writes make this rare: a foreign or truncated file


def find_jobs(root) -> list[Job]:
    """Every job folder under ``root`` (any depth), sorted by Hydra's job number where numeric."""
    root = Path(root)
    jobs = []
    for ov in root.rglob(".hydra/overrides.yaml"):
        path = ov.parent.parent
        overrides = _parse_overrides(yaml.safe_load(ov.read_text()))
        metrics = _read_json(path / "metrics.json") if (path / "metrics.json").exists() else None
        if metrics is not None:
            jobs.append(Job(path, overrides, "finished", metrics))
            continue
        err = _read_json(path / "error.json") if (path / "error.json").exists() else None
        if err is not None:
            jobs.append(Job(path, overrides, "failed", error=f"{err.get('type')}: {err.get('message')}"))
        else:
            jobs.append(Job(path, overrides, "unfinished"))

    def order(job):
        rel = job.path.relative_to(root).parts
        return [(0, int(p)) if p.isdigit() else (1, p) for p in rel]

    return sorted(jobs, key=order)


def expected_jobs(root) -> int | None:
    """The number of jobs the sweep in ``root/multirun.yaml`` expands to (None if unknown)."""
    spec = root / "multirun.yaml"
    if not spec.exists():
        return None
    try:
        from hydra.core.override_parser.overrides_parser import OverridesParser

        cfg = yaml.safe_load(spec.read_text())
        hydra_cfg = cfg.get("hydra", {})
        args = list(hydra_cfg.get("overrides", {}).get("task", []) or [])
        params = (hydra_cfg.get("sweeper", {}) or {}).get("params") or {}
        given = {a.split("=", 1)[0] for a in args}
        args += [f"{k}={v}" for k, v in params.items() if k not in given]  # the command line wins
        total = 1
        for o in OverridesParser.create().parse_overrides(args):
            total *= len(list(o.sweep_string_iterator())) if o.is_sweep_override() else 1
        return total
    except Exception:  # noqa: BLE001 -- a hand-edited or foreign multirun.yaml: just don't report a total
        return None


def _t_quantile(q: float, dof: int) -> float:
    from scipy.stats import t

    return float(t.ppf(q, dof))


def group_stats(jobs: list[Job], over=("seed",), metrics=METRICS, confidence: float = 0.95) -> list[dict]:
    """Mean, std and a Student-t interval of each metric, grouping finished jobs by the overrides
    other than ``over``. A group of one has no interval (NaN)."""
    finished = [j for j in jobs if j.status == "finished"]
    keys = sorted({k for j in jobs for k in j.overrides if k not in over})
    groups: dict[tuple, list[Job]] = {}
    for j in finished:
        groups.setdefault(tuple(j.overrides.get(k, "") for k in keys), []).append(j)
    out = []
    for gkey, members in groups.items():
        row = dict(zip(keys, gkey))
        row["n"] = len(members)
        for m in metrics:
            vals = np.array([j.metrics[m] for j in members if isinstance(j.metrics.get(m), (int, float))],
                            dtype=float)
            if len(vals) == 0:
                continue
            mean = float(vals.mean())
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


def _write_csv(path: Path, rows: list[dict], first=()):
    cols = list(first) + sorted({k for r in rows for k in r if k not in first and not k.startswith("_")})
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                    for k, v in r.items() if k in cols})
    return write_text(path, buf.getvalue())


def _write_parquet(path: Path, rows: list[dict]):
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = sorted({k for r in rows for k in r})
    table = pa.table({c: [None if r.get(c) is None else str(r.get(c)) if isinstance(r.get(c), str)
                          else r.get(c) for r in rows] for c in cols})
    pq.write_table(table, path)
    return path


def plot_error_vs_ratio(groups: list[dict], path: Path, metric: str = "rel_error"):
    """One line per (topology, N, other swept keys): mean error vs sensor ratio, CI bars."""
    from torchfield.plots import plot_sweep

    return plot_sweep(groups, path, metric=metric)


def collect(root, out=None, over=("seed",), confidence: float = 0.95, plot: bool = True) -> dict:
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"no such sweep folder: {root}")
    out = Path(out) if out else root
    out.mkdir(parents=True, exist_ok=True)
    jobs = find_jobs(root)
    if not jobs:
        raise FileNotFoundError(f"no Hydra job folders (.hydra/overrides.yaml) under {root}")
    rows = [j.row(root) for j in jobs]
    override_keys = sorted({k for j in jobs for k in j.overrides})
    files = {"jobs": _write_csv(out / "jobs.csv", rows, ["job", "status", *override_keys])}
    pq = _write_parquet(out / "jobs.parquet", rows)
    if pq:
        files["parquet"] = pq
    groups = group_stats(jobs, over=over, confidence=confidence)
    files["groups"] = _write_csv(out / "groups.csv", groups,
                                 [k for k in override_keys if k not in over] + ["n"])
    if plot and any(g.get("_ratio") is not None and "rel_error_mean" in g for g in groups):
        files["plot"] = plot_error_vs_ratio(groups, out / "error_vs_ratio.png")
    counts = {s: sum(j.status == s for j in jobs) for s in ("finished", "failed", "unfinished")}
    expected = expected_jobs(root)
    return {"jobs": jobs, "groups": groups, "counts": counts, "expected": expected, "files": files,
            "over": over, "override_keys": override_keys}


def _fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.4g}"


def report(res: dict, root: Path, confidence: float) -> str:
    c, jobs = res["counts"], res["jobs"]
    lines = [(f"{len(jobs)} job folders in {root}: {c['finished']} finished, {c['failed']} failed, "
              f"{c['unfinished']} unfinished")]
    if res["expected"] is not None and res["expected"] != len(jobs):
        lines.append(f"the sweep asked for {res['expected']} jobs: {res['expected'] - len(jobs)} "
                     "have no folder yet (queued or never launched)")
    for j in jobs:
        if j.status != "finished":
            ov = " ".join(f"{k}={v}" for k, v in j.overrides.items())
            lines.append(f"  {j.status:10s} {j.path.relative_to(root)}  [{ov}]  {j.error}")
    # Keys with one value across the sweep (experiment=..., threads=1) say nothing per group.
    keys = [k for k in res["override_keys"] if k not in res["over"]
            and len({j.overrides.get(k) for j in jobs}) > 1]
    if res["groups"]:
        lines.append(f"rel_error by {', '.join(keys) or '(no overrides)'}: mean "
                     f"[{100 * confidence:g} % CI over {', '.join(res['over'])}]")
        for g in res["groups"]:
            label = " ".join(f"{k}={g.get(k, '')}" for k in keys)
            lines.append(f"  {label:50s} n={g['n']}  {_fmt(g.get('rel_error_mean'))}  "
                         f"[{_fmt(g.get('rel_error_ci_low'))}, {_fmt(g.get('rel_error_ci_high'))}]")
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
    p.add_argument("--strict", action="store_true", help="exit 1 when a job failed or did not finish")
    a = p.parse_args(argv)
    if not 0 < a.confidence < 1:
        p.error(f"--confidence={a.confidence}: must lie in (0, 1)")
    try:
        res = collect(a.sweep, a.out, over=tuple(a.over), confidence=a.confidence, plot=not a.no_plot)
    except FileNotFoundError as e:
        sys.exit(f"torchfield-collect: {e}")
    print(report(res, a.sweep, a.confidence))
    incomplete = res["counts"]["failed"] + res["counts"]["unfinished"]
    if res["expected"] is not None:
        incomplete += max(0, res["expected"] - len(res["jobs"]))
    return 1 if a.strict and incomplete else 0


if __name__ == "__main__":
    sys.exit(main())
