"""The Hydra application: configured runs, bad overrides, sweeps, launchers, aggregation.

In-process tests compose the configs with Hydra's compose API and call the job function
(fast); the command-line behaviour (exit codes, run folders, launchers) is checked in
subprocesses, the multi-job ones marked slow.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException

import torchfield as tf
from torchfield.app import collect as collect_mod
from torchfield.app.config import ConfigError, NetworkConf, NetworkKind, register, to_config
from torchfield.app.main import config_dir
from torchfield.app.run import run_job
from torchfield.io import write_json

REPO = Path(__file__).resolve().parents[1]
CONF = config_dir()
register()

HAVE_ANALYSIS = importlib.util.find_spec("torchfield.analysis") is not None
HAVE_OCEAN = importlib.util.find_spec("torchfield.ocean") is not None


def _compose(overrides=()):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3", job_name="test"):
        return compose(config_name="config", overrides=list(overrides))


def _conf(overrides=()):
    return to_config(_compose(overrides))


def _cli(args, cwd, timeout=300, env_extra=None):
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1", **(env_extra or {})}
    return subprocess.run([sys.executable, "-m", "torchfield", *args], check=False, cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _csv(path: Path) -> list[dict]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _finished_looking(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name in ("metrics.json", "result.npz", "field.png")]


# --------------------------------------------------------------- recompute from result.npz
def recompute(npz_path: Path, metrics: dict) -> dict:
    """Every number of metrics.json that follows from the data, recomputed independently:
    the network rebuilt from its edges, the series re-simulated, x* re-solved."""
    d = np.load(npz_path)
    x_true, x_hat = d["x_true"], d["x_hat"]
    n = len(x_true)
    net = tf.from_edges(d["edges"], n, weights=d["weights"], positions=d["positions"])
    obs = tf.Observer(net, torch.as_tensor(d["accessible"]), T=float(d["T"]), rate=float(d["rate"]),
                      propagator="eigh" if n <= 1024 else "auto")
    assert np.allclose(d["t"], np.arange(obs.M + 1) / float(d["rate"]))
    if float(d["sigma"]) == 0:
        y = obs.observe(torch.as_tensor(x_true)).numpy()
        np.testing.assert_allclose(d["y_obs"], y, atol=1e-10)
    x_exact = tf.reconstruct(obs, torch.as_tensor(d["y_obs"]), lam=float(d["lam"]), method="direct",
                             prior=metrics["prior"]).x0.numpy()
    e = x_hat - x_true
    return {
        "N": n, "k": len(d["accessible"]), "ratio": len(d["accessible"]) / n,
        "T": float(d["T"]), "rate": float(d["rate"]), "lam": float(d["lam"]), "M": obs.M,
        "rel_error": np.linalg.norm(e) / np.linalg.norm(x_true),
        "rel_anomaly_error": np.linalg.norm(e) / np.linalg.norm(x_true - x_true.mean()),
        "rmse": math.sqrt(float(np.mean(e**2))),
        "max_abs_error": float(np.abs(e).max()),
        "dist_to_exact": np.linalg.norm(x_hat - x_exact) / np.linalg.norm(x_exact),
    }


def check_metrics(folder: Path, dist_atol=1e-6):
    for name in ("metrics.json", "result.npz", "field.png"):
        assert (folder / name).is_file(), f"{name} missing in {folder}"
    assert (folder / "field.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = json.loads((folder / "metrics.json").read_text())
    for key in ("network", "N", "k", "ratio", "T", "rate", "lam", "method", "propagator", "rel_error",
                "rmse", "max_abs_error", "dist_to_exact", "iterations", "seconds", "device", "dtype",
                "torch", "seed"):
        assert key in m, key
    r = recompute(folder / "result.npz", m)
    for key in ("N", "k", "M"):
        assert m[key] == r[key], key
    for key in ("ratio", "T", "rate", "lam", "rel_error", "rel_anomaly_error", "rmse", "max_abs_error"):
        assert m[key] == pytest.approx(r[key], rel=1e-9), key
    # x* re-solved independently agrees with the job's to the Cholesky's rounding.
    assert m["dist_to_exact"] == pytest.approx(r["dist_to_exact"], abs=dist_atol)
    return m


# ------------------------------------------------------------------------- single runs
def test_default_config_is_the_papers_grid_case():
    c = _conf()
    assert (c.network.kind, c.network.size(), c.sensors.ratio, c.T, c.rate, c.lam) == \
        (NetworkKind.grid, 100, 0.3, 50.0, 10.0, 1e-6)
    assert c.solver.method.name == "cg"


def test_run_writes_three_files_and_metrics_recompute(tmp_path):
    m = check_metrics(_write(tmp_path, ["solver=cg"]), dist_atol=1e-6)
    assert (m["network"], m["N"], m["k"], m["method"]) == ("grid", 100, 30, "cg")
    assert m["converged"] and m["dist_to_exact"] < 1e-6
    assert m["rel_error"] == pytest.approx(0.0241, abs=5e-4)  # the core's sanity number


def _write(tmp_path, overrides):
    out = tmp_path / "run"
    run_job(_conf(overrides), out)
    return out


@pytest.mark.parametrize("overrides, expect", [
    (["network=chain", "sensors=count", "sensors.count=30", "solver=direct"], {"network": "chain", "k": 30}),
    (["network=grid", "network.n=200", "network.l1=20", "sensors.ratio=0.1", "solver=direct",
      "noise=gaussian", "seed=3", "prior=consensus"], {"N": 200, "k": 20}),
    (["network=random_geometric", "network.n=60", "network.radius=0.3", "sensors=random",
      "solver=direct", "T=10", "rate=5"], {"N": 60, "k": 18, "M": 50}),
    (["network=random_geometric", "network.n=60", "network.radius=0.3", "propagator=chebyshev",
      "solver=cg", "solver.operator=sweep", "T=10", "rate=5"],
     {"propagator": "chebyshev", "method": "cg"}),
])
def test_run_variants_recompute(tmp_path, overrides, expect):
    cg = "solver=cg" in overrides
    m = check_metrics(_write(tmp_path, overrides), dist_atol=1e-6 if cg else 1e-12)
    for k, v in expect.items():
        assert m[k] == v, k


def test_noise_is_seeded(tmp_path):
    a = _write(tmp_path / "a", ["noise=gaussian", "seed=1", "solver=direct", "plot=false"])
    b = _write(tmp_path / "b", ["noise=gaussian", "seed=1", "solver=direct", "plot=false"])
    c = _write(tmp_path / "c", ["noise=gaussian", "seed=2", "solver=direct", "plot=false"])
    ya, yb, yc = (np.load(p / "result.npz")["y_obs"] for p in (a, b, c))
    np.testing.assert_array_equal(ya, yb)
    assert not np.allclose(ya, yc)
    d = np.load(a / "result.npz")
    clean = tf.Observer(tf.grid(10), tf.grid(10).first(30)).observe(torch.as_tensor(d["x_true"])).numpy()
    assert np.std(ya - clean) == pytest.approx(0.01, rel=0.05)


def test_failed_job_writes_error_json_not_metrics(tmp_path, monkeypatch):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text('{"status": "finished"}')  # a stale one from an older run

    def boom(*a, **k):
        raise tf.DivergenceError("synthetic failure")

    monkeypatch.setattr(tf, "reconstruct", boom)
    with pytest.raises(tf.DivergenceError):
        run_job(_conf(), out)
    assert not (out / "metrics.json").exists()
    err = json.loads((out / "error.json").read_text())
    assert (err["status"], err["type"], err["message"]) == ("failed", "DivergenceError", "synthetic failure")


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    class Unserialisable:
        pass

    with pytest.raises(TypeError):
        write_json(tmp_path / "metrics.json", {"x": Unserialisable()})
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------- bad overrides
@pytest.mark.parametrize("override, words", [
    ("sensors.ratio=1.5", ["sensors.ratio=1.5", "0 < ratio <= 1"]),
    ("T=-1", ["T=-1", "> 0"]),
    ("network.n=10", ["network.n=10", "perfect square", "network.l1"]),
    ("sensors.count=30", ["sensors.ratio", "sensors.count", "exactly one"]),
    ("network.n=30 network.l1=7", ["network.n=30", "multiple", "network.l1=7"]),
    ("network=chain network.l2=4", ["network.l2=4", "grid and torus"]),
    ("propagator.tol=1e-9", ["propagator.tol", "rk4"]),
])
def test_bad_values_name_the_key(override, words):
    with pytest.raises(ConfigError) as e:
        _conf(override.split())
    for w in words:
        assert w in str(e.value)


@pytest.mark.parametrize("override, words", [
    ("solver.method=newton", ["solver.method", "cg, direct, lbfgs, adam"]),
    ("network.kind=star", ["network.kind", "chain, grid, ring, torus, random_geometric"]),
    ("network.size=4", ["size", "NetworkConf"]),
    ("T=long", ["T", "Float"]),
])
def test_bad_types_fail_at_composition(override, words):
    with pytest.raises(Exception) as e:
        _compose([override])
    text = f"{e.value} {e.value.__cause__}"
    for w in words:
        assert w in text, text


def test_unknown_group_option_lists_the_choices():
    with pytest.raises(MissingConfigException) as e:
        _compose(["network=nosuch"])
    assert "network/nosuch" in str(e.value)
    assert set(e.value.options) >= {"chain", "grid", "ring", "torus", "random_geometric"}


@pytest.mark.parametrize("args, words", [
    (["network=nosuch"], ["network/nosuch", "chain", "grid"]),
    (["sensors.ratio=1.5"], ["sensors.ratio=1.5"]),
    (["T=-1"], ["T=-1"]),
    (["network.n=10"], ["network.n=10", "perfect square"]),
])
def test_cli_bad_overrides_fail_fast_without_finished_output(tmp_path, args, words):
    run = tmp_path / "run"
    t0 = time.perf_counter()
    p = _cli([*args, f"hydra.run.dir={run}"], cwd=tmp_path, timeout=120)
    assert p.returncode != 0
    for w in words:
        assert w in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    assert _finished_looking(tmp_path) == []
    assert time.perf_counter() - t0 < 60  # fails at start-up: no simulation ran


def test_cli_default_run_finishes_in_seconds(tmp_path):
    t0 = time.perf_counter()
    p = _cli(["hydra.run.dir=run"], cwd=tmp_path, timeout=120)
    elapsed = time.perf_counter() - t0
    assert p.returncode == 0, p.stderr
    assert "rel_error 2.4" in p.stdout + p.stderr
    m = check_metrics(tmp_path / "run")
    assert (m["network"], m["N"], m["k"], m["method"]) == ("grid", 100, 30, "cg")
    assert (tmp_path / "run" / "torchfield.log").is_file()
    assert elapsed < 60, elapsed  # seconds on an idle machine; generous for a shared one


# ------------------------------------------------------------------------ network shapes
@pytest.mark.parametrize("kw, shape", [
    ({"n": 100}, (10, 10)), ({"n": 200, "l1": 20}, (20, 10)), ({"n": 200, "l2": 20}, (10, 20)),
    ({"n": None, "l1": 3, "l2": 5}, (3, 5)), ({"n": 15, "l1": 3, "l2": 5}, (3, 5)),
])
def test_grid_shapes(kw, shape):
    assert NetworkConf(kind=NetworkKind.grid, **kw).shape() == shape


def test_grid_conflicting_sides():
    with pytest.raises(ConfigError, match="conflicts"):
        NetworkConf(kind=NetworkKind.grid, n=16, l1=3, l2=5)


# ----------------------------------------------------------------------------- collect
def _fake_job(root: Path, num: int, overrides: list[str], metrics: dict | None = None, error=None):
    job = root / str(num)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    if metrics is not None:
        write_json(job / "metrics.json", {"status": "finished", **metrics})
    if error is not None:
        write_json(job / "error.json", {"status": "failed", "type": "ValueError", "message": error})
    return job


def test_collect_groups_over_seeds_with_t_intervals(tmp_path):
    rng = np.random.default_rng(0)
    errs = {}
    num = 0
    for net in ("chain", "grid"):
        for ratio in (0.1, 0.3):
            errs[net, ratio] = rng.uniform(0.01, 0.9, size=5)
            for seed in range(5):
                _fake_job(tmp_path, num, [f"network={net}", f"sensors.ratio={ratio}", f"seed={seed}"],
                          {"network": net, "N": 100, "ratio": ratio, "rel_error": float(errs[net, ratio][seed]),
                               "rmse": 0.1, "seconds": 1.0})
                num += 1
    _fake_job(tmp_path, num, ["network=grid", "sensors.ratio=0.5", "seed=0"], error="bad things")
    _fake_job(tmp_path, num + 1, ["network=grid", "sensors.ratio=0.5", "seed=1"])  # killed mid-run
    (tmp_path / "multirun.yaml").write_text(
        "hydra:\n  overrides:\n    task:\n    - network=chain,grid\n    - sensors.ratio=0.1,0.3,0.5\n"
        "    - seed=range(5)\n")

    res = collect_mod.collect(tmp_path)
    assert res["counts"] == {"finished": 20, "failed": 1, "unfinished": 1}
    assert res["expected"] == 30
    rows = _csv(tmp_path / "jobs.csv")
    assert len(rows) == 22  # one row per job folder
    assert {r["status"] for r in rows} == {"finished", "failed", "unfinished"}
    assert [r["error"] for r in rows if r["status"] == "failed"] == ["ValueError: bad things"]
    groups = {(g["network"], g["sensors.ratio"]): g for g in _csv(tmp_path / "groups.csv")}
    assert len(groups) == 4
    from scipy import stats

    for (net, ratio), e in errs.items():
        g = groups[net, str(ratio)]
        assert int(g["n"]) == 5
        assert float(g["rel_error_mean"]) == pytest.approx(e.mean())
        lo, hi = stats.t.interval(0.95, 4, loc=e.mean(), scale=stats.sem(e))
        assert (float(g["rel_error_ci_low"]), float(g["rel_error_ci_high"])) == (pytest.approx(lo), pytest.approx(hi))
    assert (tmp_path / "error_vs_ratio.png").is_file()

    text = collect_mod.report(res, tmp_path, 0.95)
    assert "20 finished, 1 failed, 1 unfinished" in text
    assert "the sweep asked for 30 jobs: 8 have no folder yet" in text
    assert collect_mod.main([str(tmp_path), "--strict", "--no-plot"]) == 1


def test_collect_empty_folder_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(SystemExit, match="no Hydra job folders"):
        collect_mod.main([str(tmp_path)])


# --------------------------------------------------------------- sweeps and launchers
@pytest.mark.slow
def test_joblib_multirun_and_collect(tmp_path):
    sweep = tmp_path / "sweep"
    p = _cli(["-m", "network=chain,grid", "sensors.ratio=0.1,0.3", "solver=direct", "plot=false",
              "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}"],
             cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = collect_mod.collect(sweep)
    assert res["counts"] == {"finished": 4, "failed": 0, "unfinished": 0} and res["expected"] == 4
    rows = _csv(sweep / "jobs.csv")
    assert len(rows) == 4
    got = {(r["network"], r["sensors.ratio"]): float(r["rel_error"]) for r in rows}
    assert got["grid", "0.3"] == pytest.approx(0.0241, abs=5e-4)
    assert got["chain", "0.3"] == pytest.approx(0.682, abs=5e-3)
    for job in sweep.iterdir():
        if job.name.isdigit():
            m = json.loads((job / "metrics.json").read_text())
            r = recompute(job / "result.npz", m)
            assert m["rel_error"] == pytest.approx(r["rel_error"], rel=1e-9)


@pytest.mark.slow
def test_submitit_local_job(tmp_path):
    sweep = tmp_path / "sweep"
    p = _cli(["-m", "network=chain", "solver=direct", "hydra/launcher=submitit_local",
              "hydra.launcher.timeout_min=10", f"hydra.sweep.dir={sweep}"], cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    m = check_metrics(sweep / "0", dist_atol=1e-12)
    assert (m["network"], m["N"], m["k"]) == ("chain", 100, 30)
    assert (sweep / ".submitit").is_dir()
    assert collect_mod.collect(sweep)["counts"]["finished"] == 1


@pytest.mark.slow
def test_sweep_with_a_failing_job_is_reported(tmp_path):
    sweep = tmp_path / "sweep"
    p = _cli(["-m", "network=grid", "network.n=16,10", "solver=direct", "plot=false",
              f"hydra.sweep.dir={sweep}"], cwd=tmp_path, timeout=300)
    assert p.returncode != 0  # Hydra fails the sweep after running every job
    res = collect_mod.collect(sweep)
    assert res["counts"] == {"finished": 1, "failed": 1, "unfinished": 0}
    failed = [j for j in res["jobs"] if j.status == "failed"]
    assert failed[0].overrides["network.n"] == "10" and "perfect square" in failed[0].error
    assert not (failed[0].path / "metrics.json").exists()


def test_experiment_configs_compose():
    for f in sorted((CONF / "experiment").glob("*.yaml")):
        cfg = _compose([f"experiment={f.stem}"])
        c = to_config(cfg)
        if f.stem in ("paper_chain", "paper_grid", "paper_salinity"):
            assert (c.network.size(), c.sensors.count, c.T, c.rate) == (100, 30, 50.0, 10.0)
    assert _conf(["experiment=paper_chain"]).network.kind is NetworkKind.chain
    assert _conf(["experiment=paper_salinity"]).field.kind.name == "salinity"


def test_packaged_console_script_entry_point():
    from importlib.metadata import entry_points

    eps = {e.name: e.value for e in entry_points(group="console_scripts")}
    assert eps.get("torchfield") == "torchfield.app.main:main"


def test_library_does_not_import_hydra():
    code = ("import sys, torchfield, torchfield.plots, torchfield.fields; "
            "import importlib.util as u; [__import__(m) for m in ('torchfield.analysis', 'torchfield.ocean', "
            "'torchfield.observability') if u.find_spec(m)]; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('hydra', 'omegaconf')))")
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------- hooks into the parallel work
@pytest.mark.skipif(not HAVE_ANALYSIS, reason="torchfield.analysis has not landed")
def test_observability_mode(tmp_path):
    out = tmp_path / "obs"
    run_job(_conf(["mode=observability", "observability.n=16", "observability.ratios=[0.25,0.5]",
                   "observability.figures=[trace_bounds,energy]", "observability.sizes=[4,9,16]"]), out)
    m = json.loads((out / "metrics.json").read_text())
    assert m["mode"] == "observability" and set(m["figures"]) == {"trace_bounds", "energy"}
    assert list(out.glob("*.png"))


@pytest.mark.skipif(not HAVE_OCEAN, reason="torchfield.ocean has not landed")
def test_salinity_field(tmp_path):
    m = check_metrics(_write(tmp_path, ["experiment=paper_salinity", "solver=direct"]), dist_atol=1e-12)
    assert m["field"] == "salinity" and m["units"]
    x = np.load(tmp_path / "run" / "result.npz")["x_true"]
    assert 30 < x.mean() < 40  # psu


@pytest.mark.slow
@pytest.mark.skipif(not (HAVE_ANALYSIS and HAVE_OCEAN), reason="needs torchfield.analysis and torchfield.ocean")
def test_reproduce_paper_figures(tmp_path):
    out = tmp_path / "repro"
    p = subprocess.run([sys.executable, str(REPO / "scripts" / "reproduce_paper.py"), "--out", str(out),
                        "--no-sweeps", "--threads", "1"], check=False, capture_output=True, text=True,
                       timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert p.returncode == 0, p.stderr[-3000:]
    report = (out / "REPORT.md").read_text()
    for fig in ("estimate_chain/field.png", "estimate_grid/field.png", "estimate_grid_saline/field.png",
                "observability_n100/trace_bounds_n100.png", "observability_n10000/trace_bounds_n10000.png",
                "observability_n100/energy.png"):
        assert (out / fig).is_file(), fig
        assert fig in report
    assert "relative error **68.2" in report and "relative error **2.41 %**" in report
    assert report.count("bounds hold at every ratio: **True**") == 2
