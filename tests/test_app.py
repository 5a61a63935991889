"""The Hydra application: configured runs, bad overrides, sweeps, launchers, job identity.

In-process tests compose the configs with Hydra's compose API and call the job function
(fast). The command-line behaviour (exit codes, stdout and stderr, run folders, sweeps,
resume, launchers) is checked on ``python -m torchfield`` run in this process as ``-m`` runs
it (:func:`_run_cli`: the environment, folder, exit status and output of a new process,
launchers' worker processes included, without a new interpreter importing torch), and in a
new interpreter (:func:`_cli`) where the process is the point: a default run end to end, a
refused override, SIGTERM, a wheel installed elsewhere, what the library imports. The long
ones are marked slow. Collecting damaged folders: tests/test_collect.py; memory refusals:
tests/test_memory.py.
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import shutil
import subprocess
import sys
from pathlib import Path

import hydra
import numpy as np
import pytest
import torch
from conftest import python_m, python_script, run_in_process
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException, MissingConfigException

import torchfield as tf
from torchfield.app import build as build_mod
from torchfield.app import collect as collect_mod
from torchfield.app import jobs as jobs_mod
from torchfield.app import main as main_mod
from torchfield.app import run as run_mod
from torchfield.app.config import ConfigError, NetworkConf, NetworkKind, register, to_config
from torchfield.app.jobs import FolderBusy, folder_lock
from torchfield.app.main import config_dir
from torchfield.app.run import run_job
from torchfield.io import write_json
from torchfield.memory import MemoryLimitError

REPO = Path(__file__).resolve().parents[1]
CONF = config_dir()
register()


def _compose(overrides=(), **kw):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3", job_name="test"):
        return compose(config_name="config", overrides=list(overrides), **kw)


def _conf(overrides=()):
    return to_config(_compose(overrides))


def _env(extra=None):
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1", **(extra or {})}
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def _cli(args, cwd, timeout=300, env_extra=None):
    """``python -m torchfield ARGS`` in a new interpreter: for what needs the process boundary
    (a real run end to end, signals, a package installed elsewhere)."""
    return subprocess.run([sys.executable, "-m", "torchfield", *args], check=False, cwd=cwd,
                          env=_env(env_extra), capture_output=True, text=True, timeout=timeout)


def _run_cli(capfd, args, cwd, env_extra=None):
    """``python -m torchfield ARGS`` as :func:`_cli` runs it (the same environment, folder, exit
    status, stdout and stderr, the launchers' worker processes included), in this process:
    torchfield/__main__.py is run as ``-m`` runs it (conftest's python_m), without a new
    interpreter importing torch and Hydra first. A new interpreter reads
    ``TORCHFIELD_CONFIG_DIR`` when it imports the app (the config path of its ``@hydra.main``):
    where the environment sets it, the app is made again here as that import makes it."""
    env = _env(env_extra)
    app, sweep = main_mod._app, dict(main_mod._SWEEP)

    def target():
        if env.get("TORCHFIELD_CONFIG_DIR"):
            main_mod._app = hydra.main(version_base="1.3", config_path=str(main_mod.config_dir()),
                                       config_name="config")(app.__wrapped__)
        python_m("torchfield")()

    try:
        return run_in_process(capfd, target, ["torchfield", *args], cwd=cwd, env=env)
    finally:
        main_mod._app = app
        main_mod._SWEEP.clear()
        main_mod._SWEEP.update(sweep)


def _csv(path: Path) -> list[dict]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _finished_looking(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name in ("metrics.json", "result.npz", "field.png")]


def _metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


# --------------------------------------------------------------- recompute from result.npz
def _laplacian(edges, weights, n):
    L = np.zeros((n, n))
    np.add.at(L, (edges[:, 0], edges[:, 1]), -weights)
    np.add.at(L, (edges[:, 1], edges[:, 0]), -weights)
    L[np.arange(n), np.arange(n)] = -L.sum(axis=1)
    return L


def recompute(npz_path: Path, metrics: dict) -> dict:
    """Every number of metrics.json that follows from the data, recomputed with numpy alone
    (no torchfield): the Laplacian from the stored edge list, y_m = C exp(-L t_m) x0 by numpy's
    eigendecomposition of L, the sampled Gramian G = sum_m w_m exp(-L t_m) C^T C exp(-L t_m)
    with trapezoid weights (SPEC §3), and x* = (G + lam I)^-1 (b + lam x_prior) by
    numpy.linalg.solve."""
    d = np.load(npz_path)
    x_true, x_hat = d["x_true"], d["x_hat"]
    n, acc = len(x_true), d["accessible"]
    rate, T, lam = float(d["rate"]), float(d["T"]), float(d["lam"])
    M = round(T * rate)
    t = np.arange(M + 1) / rate
    assert np.allclose(d["t"], t)
    evals, V = np.linalg.eigh(_laplacian(d["edges"], d["weights"], n))
    w = np.full(M + 1, 1 / rate)
    w[0] = w[-1] = 0.5 / rate
    G, b, y = np.zeros((n, n)), np.zeros(n), d["y_obs"]
    clean = np.empty_like(y)
    for m in range(M + 1):
        A = (V[acc] * np.exp(-evals * t[m])) @ V.T  # C exp(-L t_m), (k, N)
        G += w[m] * A.T @ A
        b += w[m] * A.T @ y[m]
        clean[m] = A @ x_true
    if float(d["sigma"]) == 0:
        np.testing.assert_allclose(y, clean, rtol=0, atol=1e-10)
    else:  # the noise really has the configured size
        assert np.std(y - clean) == pytest.approx(float(d["sigma"]), rel=0.1)
    prior = np.full(n, y[-1].mean()) if metrics["prior"] == "consensus" else np.zeros(n)
    H = G + lam * np.eye(n)
    x_star = np.linalg.solve(H, b + lam * prior)
    e = x_hat - x_true
    return {
        "N": n, "k": len(acc), "ratio": len(acc) / n, "T": T, "rate": rate, "lam": lam, "M": M,
        "rel_error": np.linalg.norm(e) / np.linalg.norm(x_true),
        "rel_anomaly_error": np.linalg.norm(e) / np.linalg.norm(x_true - x_true.mean()),
        "rmse": math.sqrt(float(np.mean(e**2))),
        "max_abs_error": float(np.abs(e).max()),
        "x_star": x_star,
        "cond": np.linalg.cond(H),
        "G": G, "b": b, "yy": float(np.einsum("m,mk,mk->", w, y, y)), "H": H, "prior_x": prior,
    }


def xstar_rtol(cond: float) -> float:
    """How closely two correct float64 solves of (G + lam I) x = b agree: rounding in G and b
    (sums of M+1 products) is amplified by the condition number, ~5e7 on the paper's cases
    (||G|| ~ T = 50, lam = 1e-6). Measured: 6.5e-9 (grid), 2.8e-7 (chain). 100 eps cond keeps
    a margin over both, and is still far below what a real mistake costs (a wrong trapezoid
    weight, a dropped sample or a wrong prior moves x* by 1e-4 and more)."""
    return 100 * np.finfo(float).eps * cond


def check_metrics(folder: Path, plot=True):
    names = ("metrics.json", "result.npz", "field.png") if plot else ("metrics.json", "result.npz")
    for name in names:
        assert (folder / name).is_file(), f"{name} missing in {folder}"
    if plot:
        assert (folder / "field.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = _metrics(folder)
    for key in ("network", "N", "k", "ratio", "T", "rate", "lam", "method", "propagator", "rel_error",
                "rmse", "max_abs_error", "dist_to_exact", "iterations", "seconds", "device", "dtype",
                "torch", "seed", "run_id", "overrides", "config_hash", "files"):
        assert key in m, key
    r = recompute(folder / "result.npz", m)
    for key in ("N", "k", "M"):
        assert m[key] == r[key], key
    assert m["lam_used"] == pytest.approx(r["lam"], rel=1e-12)
    for key in ("ratio", "T", "rate", "rel_error", "rel_anomaly_error", "rmse", "max_abs_error"):
        assert m[key] == pytest.approx(r[key], rel=1e-9), key
    d = np.load(folder / "result.npz")
    x_hat, x_star = d["x_hat"], r["x_star"]
    rel = lambda a, b: np.linalg.norm(a - b) / np.linalg.norm(b)
    if str(m.get("route", m["method"])).startswith("direct"):
        # The direct solve is x* itself: no yardstick of its own (its error_bound says how close
        # it is); compare it with the independent one, and check the bound holds.
        assert m["dist_to_exact"] is None and "direct solve of x* itself" in m["dist_to_exact_note"]
        assert rel(x_hat, x_star) < xstar_rtol(r["cond"])
        assert rel(x_hat, x_star) <= m["error_bound"] + xstar_rtol(r["cond"])
    else:
        assert rel(d["x_exact"], x_star) < xstar_rtol(r["cond"])  # the job's yardstick is the true x*
        # dist_to_exact is the stated formula on the stored arrays, to rounding
        want = np.linalg.norm(x_hat - d["x_exact"]) / np.linalg.norm(d["x_exact"])
        assert m["dist_to_exact"] == pytest.approx(want, rel=1e-9)
    assert str(d["run_id"]) == m["run_id"]
    return m


# ------------------------------------------------------------------------- single runs
def test_default_config_is_the_papers_grid_case():
    c = _conf()
    assert (c.network.kind, c.network.size(), c.sensors.ratio, c.T, c.rate, c.lam) == \
        (NetworkKind.grid, 100, 0.3, 50.0, 10.0, 1e-6)
    assert c.solver.method.name == "auto"


def _write(tmp_path, overrides):
    out = tmp_path / "run"
    run_job(_conf(overrides), out)
    return out


def test_run_writes_its_files_and_metrics_recompute(tmp_path):
    m = check_metrics(_write(tmp_path, ["solver=cg"]))
    assert (m["network"], m["N"], m["k"], m["method"]) == ("grid", 100, 30, "cg")
    assert m["converged"] and m["dist_to_exact"] < 1e-6 and m["dist_to_exact_note"] is None
    assert m["rel_error"] == pytest.approx(0.0241, abs=5e-4)  # the core's sanity number
    assert m["figure"] == "field.png" and m["plot_error"] is None
    np.testing.assert_allclose(np.load(tmp_path / "run" / "result.npz")["x_hat"],
                               recompute(tmp_path / "run" / "result.npz", m)["x_star"], rtol=0,
                               atol=1e-6)


@pytest.mark.parametrize("overrides, expect", [
    (["network=chain", "sensors=count", "sensors.count=30", "solver=direct"], {"network": "chain", "k": 30}),
    (["network=grid", "network.n=200", "network.l1=20", "sensors.ratio=0.1", "solver=direct",
      "noise=gaussian", "seed=3", "prior=consensus", "lam=1e-4"], {"N": 200, "k": 20}),
    (["network=random_geometric", "network.n=60", "network.radius=0.3", "sensors=random",
      "solver=direct", "T=10", "rate=5"], {"N": 60, "k": 18, "M": 50}),
    (["network=random_geometric", "network.n=60", "network.radius=0.3", "propagator=chebyshev",
      "solver=cg", "solver.operator=sweep", "T=10", "rate=2"],  # M = 20: ~90 CG iterations of 2 sweeps
     {"propagator": "chebyshev", "method": "cg"}),
])
def test_run_variants_recompute(tmp_path, overrides, expect):
    m = check_metrics(_write(tmp_path, [*overrides, "plot=false"]), plot=False)
    for k, v in expect.items():
        assert m[k] == v, k


def test_failed_job_writes_error_json_not_metrics(tmp_path, monkeypatch):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text('{"status": "finished"}')  # a stale one from an older run

    def boom(*a, **k):
        raise tf.DivergenceError("synthetic failure")

    monkeypatch.setattr(tf, "reconstruct", boom)
    with pytest.raises(tf.DivergenceError, match="synthetic failure"):
        run_job(_conf(), out)
    assert not (out / "metrics.json").exists()
    assert (out / "previous").is_dir() and list((out / "previous").rglob("metrics.json"))
    err = json.loads((out / "error.json").read_text())
    assert (err["status"], err["type"], err["message"]) == ("failed", "DivergenceError", "synthetic failure")
    assert err["run_id"] == json.loads((out / "run.json").read_text())["run_id"]


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    class Unserialisable:
        pass

    with pytest.raises(TypeError, match="not JSON serializable"):
        write_json(tmp_path / "metrics.json", {"x": Unserialisable()})
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_keeps_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        path = write_json(tmp_path / "m.json", {"a": 1})
        assert os.umask(0o027) == 0o027  # the writer did not change it
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]


# ------------------------------------------- lam chosen from the data, posterior, placement
def test_lam_rule_and_posterior_std(tmp_path):
    out = _write(tmp_path, ["noise=gaussian", "lam=gcv", "solver=auto", "posterior=true", "plot=false"])
    m = check_metrics(out, plot=False)
    assert (m["lam"], m["lam_rule"]) == ("gcv", "gcv") and 0 < m["lam_used"] < 1
    r = recompute(out / "result.npz", m)
    d = np.load(out / "result.npz")
    # SPEC §7: GCV V(lam) = n_d rho / (n_d - t)^2 with rho the weighted residual and
    # t = tr G (G + lam I)^-1; the chosen lam is (at least) a local minimum of it.
    G, b, yy = r["G"], r["b"], r["yy"]
    g = np.linalg.eigvalsh(G)
    n_d = (r["M"] + 1) * r["k"]

    def gcv(lam):
        x = np.linalg.solve(G + lam * np.eye(len(b)), b)
        rho = x @ G @ x - 2 * b @ x + yy
        return n_d * rho / (n_d - np.sum(g / (g + lam))) ** 2

    lam = m["lam_used"]
    assert gcv(lam) <= min(gcv(lam / 2), gcv(lam * 2))
    # SPEC §7: Sigma = sigma^2 h (G + lam I)^-1, h = 1 / rate; std_i = sqrt(Sigma_ii)
    std = np.sqrt(0.01**2 / r["rate"] * np.diag(np.linalg.inv(r["H"])))
    np.testing.assert_allclose(d["std"], std, rtol=xstar_rtol(r["cond"]))
    inside = np.abs(d["x_hat"] - d["x_true"]) <= 1.959963984540054 * std
    assert m["posterior_coverage_95"] == inside.mean() and m["posterior_std_mean"] == pytest.approx(std.mean())


def test_sensors_placed_by_the_trace_criterion(tmp_path):
    out = _write(tmp_path, ["sensors=placed", "sensors.criterion=trace", "sensors.ratio=0.2", "solver=direct",
                            "plot=false"])
    m = check_metrics(out, plot=False)
    d = np.load(out / "result.npz")
    # SPEC §8: tr W_O(S) is modular, sum over S of diag(V diag(c) V^T), c_j = (1 - e^{-2 l_j T}) / (2 l_j)
    evals, V = np.linalg.eigh(_laplacian(d["edges"], d["weights"], m["N"]))
    T = float(d["T"])
    c = np.where(evals > 1e-12, (1 - np.exp(-2 * np.clip(evals, 1e-12, None) * T)) / (2 * np.clip(evals, 1e-12, None)), T)
    score = (V**2) @ c
    assert m["k"] == 20 and len(set(d["accessible"].tolist())) == 20
    assert score[d["accessible"]].sum() == pytest.approx(np.sort(score)[-20:].sum(), rel=1e-9)  # ties allowed
    assert score[d["accessible"]].sum() > score[:20].sum()  # better than the first 20 robots


# ----------------------------------------------------------- the reference solve (x*)
@pytest.mark.filterwarnings("ignore:.*not certified")  # lam = 0: no error bound, as expected
def test_lam_zero_with_an_iterative_solver_keeps_the_result(tmp_path):
    out = _write(tmp_path, ["lam=0", "solver=lbfgs", "solver.max_iter=30", "network.n=16", "plot=false"])
    m = _metrics(out)
    assert m["dist_to_exact"] is None and "lam=0" in m["dist_to_exact_note"]
    assert m["method"] == "lbfgs" and (out / "result.npz").is_file()
    assert "x_exact" not in np.load(out / "result.npz")
    assert not (out / "error.json").exists()


def test_reference_solve_beyond_exact_max_n_is_null_with_reason(tmp_path):
    m = _metrics(_write(tmp_path, ["solver=cg", "exact_max_n=50", "plot=false"]))
    assert m["dist_to_exact"] is None and m["dist_to_exact_note"] == "N=100 > exact_max_n=50"


def test_a_failing_reference_solve_is_a_warning_not_a_failure(tmp_path, monkeypatch, caplog):
    real = tf.reconstruct

    def flaky(obs, y, *a, method="auto", **k):
        if method == "direct":
            raise tf.DivergenceError("G + lam I is not positive definite")
        return real(obs, y, *a, method=method, **k)

    monkeypatch.setattr(tf, "reconstruct", flaky)
    out = _write(tmp_path, ["solver=cg", "network.n=16", "plot=false"])
    m = _metrics(out)
    assert m["status"] == "finished" and m["dist_to_exact"] is None
    assert "DivergenceError: G + lam I is not positive definite" in m["dist_to_exact_note"]
    assert "dist_to_exact not computed" in caplog.text
    assert (out / "result.npz").is_file() and not (out / "error.json").exists()


# ------------------------------------------------------------------------------ figures
def test_metrics_are_written_before_the_figure_and_a_failing_figure_is_recorded(tmp_path, monkeypatch, caplog):
    from torchfield import plots

    seen = {}

    def broken(positions, x_true, x_hat, path, **kw):
        seen["metrics"] = _metrics(Path(path).parent)  # already there when the figure starts
        raise RuntimeError("no contour for this layout")

    monkeypatch.setattr(plots, "plot_field_comparison", broken)
    out = _write(tmp_path, ["network.n=16"])
    assert seen["metrics"]["status"] == "finished" and seen["metrics"]["figure"] is None
    m = _metrics(out)
    assert m["status"] == "finished" and m["figure"] is None
    assert m["plot_error"] == "RuntimeError: no contour for this layout"
    assert "field.png not written" in caplog.text
    assert not (out / "field.png").exists() and not (out / "error.json").exists()


# ----------------------------------------------------------------------- bad overrides
@pytest.mark.parametrize("override, words", [
    ("sensors.ratio=1.5", ["sensors.ratio=1.5", "0 < ratio <= 1"]),
    ("T=-1", ["T=-1", "> 0"]),
    ("network.n=10", ["network.n=10", "perfect square", "network.l1"]),
    ("sensors.count=30", ["sensors.ratio", "sensors.count", "exactly one"]),
    ("network.n=30 network.l1=7", ["network.n=30", "multiple", "network.l1=7"]),
    ("network=chain network.l2=4", ["network.l2=4", "grid and torus"]),
    ("propagator.tol=1e-9", ["propagator.tol", "rk4"]),
    ("field.plausible_range=[45,0]", ["field.plausible_range", "low < high"]),
    ("lam=nosuch", ["lam=nosuch", "gcv, discrepancy, lcurve, evidence"]),
    ("lam=gcv solver=cg", ["lam=gcv", "solver=direct or solver=auto", "not solver=cg"]),
    ("lam=discrepancy solver=direct", ["lam=discrepancy needs the noise level", "noise.sigma > 0"]),
    ("posterior=true", ["posterior=true", "noise.sigma > 0"]),
])
def test_bad_values_name_the_key(override, words):
    with pytest.raises(ConfigError) as e:
        _conf(override.split())
    for w in words:
        assert w in str(e.value)


@pytest.mark.parametrize("override, closest", [
    ("+lamda=1", "lam"), ("+solver.tols=1e-3", "solver.tol"), ("+network.radius2=3", "network.radius"),
])
def test_unknown_keys_added_with_plus_are_refused(override, closest):
    key = override[1:].split("=")[0]
    with pytest.raises(ConfigError, match=re.escape(f"{key}: no such key (did you mean {closest}?)")):
        _conf([override])


def test_a_misspelt_key_without_plus_names_the_closest_one(tmp_path, capfd):
    p = _run_cli(capfd, ["lamda=1", "solver.tols=1", "hydra.run.dir=run"], cwd=tmp_path)
    assert p.returncode == 1 and not (tmp_path / "run").exists()
    assert p.stderr.strip().splitlines()[-1].endswith("(did you mean lam?)")


def test_unknown_key_without_a_close_match():
    with pytest.raises(ConfigError, match=r"zzzz: no such key\. "):
        _conf(["+zzzz=1"])


@pytest.mark.parametrize("override, words", [
    ("solver.method=newton", ["solver.method", "cg, direct, lbfgs, adam"]),
    ("network.kind=star", ["network.kind", "chain, grid, ring, torus, random_geometric"]),
    ("network.size=4", ["size", "NetworkConf"]),
    ("T=long", ["T", "Float"]),
])
def test_bad_types_fail_at_composition(override, words):
    with pytest.raises(ConfigCompositionException, match=r"Error merging override|Could not override") as e:
        _compose([override])
    text = f"{e.value} {e.value.__cause__}"
    for w in words:
        assert w in text, text


def test_unknown_group_option_lists_the_choices():
    with pytest.raises(MissingConfigException, match="network/nosuch") as e:
        _compose(["network=nosuch"])
    assert set(e.value.options) >= {"chain", "grid", "ring", "torus", "random_geometric"}


@pytest.mark.parametrize("args, words, fresh", [
    (["network=nosuch"], ["network=nosuch", "chain, configuration, grid"], True),  # a new interpreter
    (["+lamda=1"], ["lamda: no such key (did you mean lam?)"], False),
    (["sensors.ratio=1.5"], ["sensors.ratio=1.5"], False),
    (["T=-1"], ["T=-1"], False),
    (["network.n=10"], ["network.n=10", "perfect square"], False),
    (["solver.method=newton"], ["solver.method", "newton"], False),
])
def test_cli_bad_overrides_one_line_and_no_folder(tmp_path, capfd, args, words, fresh):
    run = tmp_path / "run"
    argv = [*args, f"hydra.run.dir={run}"]
    p = _cli(argv, cwd=tmp_path, timeout=120) if fresh else _run_cli(capfd, argv, cwd=tmp_path)
    assert p.returncode == 1
    out = (p.stdout + p.stderr).strip().splitlines()
    assert len(out) == 1, out  # one message, said once
    assert out[0].startswith("torchfield: ")
    for w in words:
        assert w in out[0], out
    assert not run.exists()  # refused before Hydra made a run folder
    assert _finished_looking(tmp_path) == []


def test_cli_default_run(tmp_path):
    p = _cli(["hydra.run.dir=run"], cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "rel_error 2.4" in p.stdout + p.stderr
    m = check_metrics(tmp_path / "run")
    assert (m["network"], m["N"], m["k"], m["method"], m["route"]) == ("grid", 100, 30, "auto", "direct/rows")
    assert m["converged"] and m["error_bound"] <= 1e-6
    assert (tmp_path / "run" / "torchfield.log").is_file()
    assert not (tmp_path / "run" / ".torchfield.lock").exists()  # released at the end


def test_cli_runtime_error_is_one_line_with_error_json(tmp_path, capfd):
    missing = tmp_path / "nosuch.nc"
    p = _run_cli(capfd, ["field=salinity", f"field.path={missing}", "hydra.run.dir=run"], cwd=tmp_path)
    assert p.returncode == 1
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert lines == [f"torchfield: no such NetCDF file: {missing}"], lines
    err = json.loads((tmp_path / "run" / "error.json").read_text())
    assert err["type"] == "FileNotFoundError" and err["traceback"]
    assert "no such NetCDF file" in (tmp_path / "run" / "torchfield.log").read_text()  # the log has it too


def test_cli_help_describes_the_app(tmp_path, capfd):
    p = _run_cli(capfd, ["--help", "network=chain", "solver=direct"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    h = p.stdout
    assert h.startswith("torchfield: scalar field estimation by a networked robot swarm.")
    assert "dX/dt = -L X" in h and "k accessible robots" in h
    for group in ("network", "field", "sensors", "solver", "propagator", "noise", "experiment"):
        assert f"\n  {group} " in h, group  # a described group line
        assert f"\n{group}: " in h, group  # and its options, as found in conf/
    assert "network: chain, configuration, grid, random_geometric, random_regular, ring, torus, watts_strogatz" in h
    for text in ("-m network=chain,grid", "hydra/launcher=joblib", "resume=true", "torchfield-collect",
                 "docs/app.md", "--cfg job"):
        assert text in h, text
    # the keys of the config composed from the chosen groups
    assert "lam: 1.0e-06" in h and "kind: chain" in h and "method: direct" in h and "kind: grid" not in h
    assert "Powered by Hydra" not in h


def test_default_folders_are_unique_below_the_second():
    cfg = _compose(return_hydra_config=True)
    from omegaconf import OmegaConf

    raw = OmegaConf.to_container(cfg.hydra, resolve=False)
    for key in ("run", "sweep"):
        assert raw[key]["dir"].endswith("-%f}-${tf_uid:}"), raw[key]["dir"]
    a = str(cfg.hydra.run.dir)
    b = str(_compose(return_hydra_config=True).hydra.run.dir)
    assert a != b  # microseconds apart
    suffix = a.rsplit("-", 1)[1]
    assert len(suffix) == 9 and suffix[:5] == f"{os.getpid() % 100000:05d}"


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


# ------------------------------------------------------------- one run per job folder
def test_a_second_run_in_a_busy_folder_refuses_and_touches_nothing(tmp_path):
    out = tmp_path / "run"
    with folder_lock(out):
        (out / "metrics.json").write_text("{}")  # what the running job has written so far
        with pytest.raises(FolderBusy, match=rf"{out} is in use by pid {os.getpid()}"):
            run_job(_conf(["network.n=16", "plot=false"]), out)
        assert sorted(p.name for p in out.iterdir()) == [".torchfield.lock", "metrics.json"]
    run_job(_conf(["network.n=16", "plot=false"]), out)  # released: now it runs
    assert _metrics(out)["N"] == 16


def test_cli_run_into_a_busy_folder_refuses_and_restores_its_hydra_files(tmp_path, capfd):
    out = tmp_path / "run"
    run_job(_conf(["network.n=16", "plot=false"]), out)  # a run whose lock we then hold
    run = json.loads((out / "run.json").read_text())
    (out / ".hydra").mkdir()
    (out / ".hydra" / "overrides.yaml").write_text("- network.n=16\n- plot=false\n")
    with folder_lock(out):
        p = _run_cli(capfd, ["network.n=25", "plot=false", f"hydra.run.dir={out}"], cwd=tmp_path)
    assert p.returncode == 1
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"torchfield: job folder {out} is in use by pid {os.getpid()}")
    assert _metrics(out)["run_id"] == run["run_id"]  # untouched
    assert "network.n=25" not in (out / ".hydra" / "overrides.yaml").read_text()  # Hydra's rewrite undone
    assert collect_mod.classify(out).status == "finished"


def test_cli_sweep_into_a_busy_sweep_folder_refuses(tmp_path, capfd):
    sweep = tmp_path / "sweep"
    with folder_lock(sweep):
        p = _run_cli(capfd, ["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert p.returncode == 1
    assert f"sweep folder {sweep} is in use by pid {os.getpid()}" in p.stderr
    assert "Traceback" not in p.stderr
    assert sorted(x.name for x in sweep.iterdir()) == []  # no multirun.yaml, no job folder


# --------------------------------------------------------------- sweeps and their folders
@pytest.mark.slow
def test_rerun_with_a_bad_config_into_a_used_sweep_folder(tmp_path, capfd):
    """The old results of job 1 must not pass as the new job 1's: it fails validation, and its
    folder then holds only its own error.json (the old files are in previous/)."""
    sweep = tmp_path / "sweep"
    first = _run_cli(capfd, ["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    old = _metrics(sweep / "1")
    p = _run_cli(capfd, ["-m", "network.n=16,15", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert p.returncode == 1
    text = p.stdout + p.stderr
    assert "Traceback" not in text
    fails = [ln for ln in text.splitlines() if "network.n=15 is not a perfect square" in ln]
    assert len(fails) == 1 and "job 1 [network.n=15 plot=False]: failed" in fails[0]
    assert "1 job(s) of the sweep failed" in text
    assert not (sweep / "1" / "metrics.json").exists() and not (sweep / "1" / "result.npz").exists()
    moved = list((sweep / "1" / "previous").glob("*/metrics.json"))
    assert [json.loads(m.read_text())["run_id"] for m in moved] == [old["run_id"]]
    res = collect_mod.collect(sweep, plot=False)
    assert (res["counts"]["finished"], res["counts"]["failed"]) == (1, 1)
    (failed,) = [j for j in res["jobs"] if j.status == "failed"]
    assert failed.overrides["network.n"] == "15" and "perfect square" in failed.error
    assert collect_mod.main([str(sweep), "--no-plot"]) == 1
    assert collect_mod.main([str(sweep), "--no-plot", "--allow-incomplete"]) == 0


@pytest.mark.slow
def test_two_sweeps_into_one_folder_are_told_apart(tmp_path, capfd):
    sweep = tmp_path / "sweep"
    assert _run_cli(capfd, ["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"],
                    cwd=tmp_path).returncode == 0
    assert _run_cli(capfd, ["-m", "network.n=36", "plot=false", f"hydra.sweep.dir={sweep}"],
                    cwd=tmp_path).returncode == 0
    res = collect_mod.collect(sweep, plot=False)
    by = {j.path.name: j for j in res["jobs"]}
    assert by["0"].status == "finished" and by["0"].metrics["N"] == 36
    assert by["1"].status == "mixed" and "not a job of this sweep" in by["1"].problem
    # and a metrics.json that does not match its folder's overrides is stale, never finished
    m = _metrics(sweep / "0")
    write_json(sweep / "0" / "metrics.json", {**m, "overrides": ["network.n=400", "plot=False"]})
    job = collect_mod.classify(sweep / "0")
    assert job.status == "stale" and "network.n=400" in job.problem


@pytest.mark.slow
def test_resume_skips_finished_jobs_and_reruns_the_rest(tmp_path, capfd):
    sweep = tmp_path / "sweep"
    args = ["-m", "network.n=16,25,36", "plot=false", f"hydra.sweep.dir={sweep}"]
    assert _run_cli(capfd, args, cwd=tmp_path).returncode == 0
    ids = {n: _metrics(sweep / n)["run_id"] for n in ("0", "1", "2")}
    (sweep / "1" / "metrics.json").unlink()  # as if job 1 had been killed
    run2 = json.loads((sweep / "2" / "run.json").read_text())
    ident = {k: run2[k] for k in ("run_id", "overrides", "config_hash", "job_num", "sweep_token")}
    (sweep / "2" / "metrics.json").unlink()  # and job 2 had failed
    write_json(sweep / "2" / "error.json", {"status": "failed", **ident, "type": "RuntimeError",
                                            "message": "node lost"})
    res = collect_mod.collect(sweep, plot=False)
    text = collect_mod.report(res, sweep, 0.95)
    assert "a resume (the same command with resume=true) would rerun 2 job(s): 1, 2" in text
    p = _run_cli(capfd, [*args, "resume=true"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "job 0 [network.n=16 plot=False resume=True]: finished before" in p.stdout + p.stderr
    after = {n: _metrics(sweep / n)["run_id"] for n in ("0", "1", "2")}
    assert after["0"] == ids["0"]  # skipped, untouched
    assert after["1"] != ids["1"] and after["2"] != ids["2"]  # rerun
    assert collect_mod.collect(sweep, plot=False)["counts"]["finished"] == 3
    # a resume whose job 2 changed is refused for that job; its finished result stays
    p = _run_cli(capfd, ["-m", "network.n=16,25,49", "plot=false", f"hydra.sweep.dir={sweep}", "resume=true"],
                 cwd=tmp_path)
    assert p.returncode == 1
    assert ("not overwritten: stale: metrics.json is from a run with overrides [network.n=36 plot=False]"
            in p.stdout + p.stderr)
    assert _metrics(sweep / "2")["run_id"] == after["2"] and _metrics(sweep / "2")["N"] == 36
    assert "network.n=36" in (sweep / "2" / ".hydra" / "overrides.yaml").read_text()  # restored


@pytest.mark.slow
def test_sweep_failure_is_one_line_and_the_sweep_goes_on(tmp_path, capfd):
    sweep = tmp_path / "sweep"
    p = _run_cli(capfd, ["-m", "network.n=10,16", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert p.returncode == 1
    text = p.stdout + p.stderr
    assert "Traceback" not in text and "Error executing job" not in text
    assert sum("perfect square" in ln for ln in text.splitlines()) == 1
    res = collect_mod.collect(sweep, plot=False)
    assert (res["counts"]["finished"], res["counts"]["failed"]) == (1, 1)  # job 1 ran after job 0 failed


def test_cli_sweep_with_an_unknown_key_refuses_before_any_job(tmp_path, capfd):
    sweep = tmp_path / "sweep"
    p = _run_cli(capfd, ["-m", "network.n=16,25", "+lamda=1", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert p.returncode == 1
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert len(lines) == 1 and "lamda: no such key (did you mean lam?)" in lines[0], lines
    assert not sweep.exists()


# --------------------------------------------------------------- launchers
def _stop_joblib_workers():
    from joblib.externals.loky import get_reusable_executor

    get_reusable_executor().shutdown(wait=True, kill_workers=True)  # (the running one, if any)


@pytest.fixture
def _joblib_workers():
    """A sweep on the joblib launcher run in this process starts its worker processes (loky's
    reusable executor) as a new command does, and they are stopped after the test, as they are
    when a command's process ends: no test's sweep runs on another test's workers."""
    _stop_joblib_workers()
    yield
    _stop_joblib_workers()


@pytest.mark.slow
def test_joblib_multirun_resume_and_collect(tmp_path, capfd, _joblib_workers):
    sweep = tmp_path / "sweep"
    args = ["-m", "network=chain,grid", "sensors.ratio=0.1,0.3", "solver=direct", "plot=false",
            "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}"]
    p = _run_cli(capfd, args, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    res = collect_mod.collect(sweep)
    assert res["counts"]["finished"] == 4 and res["expected"] == 4
    rows = _csv(sweep / "jobs.csv")
    assert len(rows) == 4
    got = {(r["network"], r["sensors.ratio"]): float(r["rel_error"]) for r in rows}
    assert got["grid", "0.3"] == pytest.approx(0.0241, abs=5e-4)
    assert got["chain", "0.3"] == pytest.approx(0.682, abs=5e-3)
    for job in sweep.iterdir():
        if job.name.isdigit():
            check_metrics(job, plot=False)
    ids = {j.path.name: j.metrics["run_id"] for j in res["jobs"]}
    shutil.rmtree(sweep / "3")
    p = _run_cli(capfd, [*args, "resume=true"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    res = collect_mod.collect(sweep, plot=False)
    assert res["counts"]["finished"] == 4
    new = {j.path.name: j.metrics["run_id"] for j in res["jobs"]}
    assert [n for n in ids if new[n] == ids[n]] == ["0", "1", "2"] and new["3"] != ids["3"]


# ------------------------------------------------------------------ threads per job
@pytest.mark.parametrize("launcher, cores, env, want", [
    (None, 2, {}, (2, 1)),  # a single run: every core
    ({"_target_": "hydra._internal.core_plugins.basic_launcher.BasicLauncher"}, 8, {}, (8, 1)),
    ({"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 2}, 2, {}, (1, 2)),
    ({"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 3}, 8, {}, (2, 3)),
    ({"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 4}, 2, {}, (1, 4)),
    ({"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": -1}, 4, {}, (1, 4)),
    ({"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": -2}, 8, {}, (1, 7)),
    ({"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher",
      "cpus_per_task": 4}, 16, {}, (4, 1)),
    (None, 8, {"OMP_NUM_THREADS": "3"}, (3, 1)),  # the environment's choice caps it
    ({"_target_": "x.JoblibLauncher", "n_jobs": 2}, 8, {"OMP_NUM_THREADS": "8"}, (4, 2)),
])
def test_job_threads_share_the_cores_among_parallel_jobs(launcher, cores, env, want):
    got = run_mod.job_threads(0, launcher, cores=cores, env=env)
    assert (got["torch_threads"], got["parallel_jobs"]) == want and got["cores"] == cores
    assert run_mod.job_threads(3, launcher, cores=cores, env=env)["torch_threads"] == 3  # as given


def test_a_job_runs_with_its_threads_records_them_and_restores_the_callers(tmp_path, monkeypatch):
    seen = {}
    real = run_mod.reconstruction_job

    def job(*a, **k):
        seen["threads"] = torch.get_num_threads()
        return real(*a, **k)

    monkeypatch.setattr(run_mod, "reconstruction_job", job)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    before = torch.get_num_threads()
    m = run_job(_conf(["network.n=16", "plot=false", "threads=2"]), tmp_path / "a")
    assert seen["threads"] == m["torch_threads"] == 2 and torch.get_num_threads() == before
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert run["torch_threads"] == 2 and run["cores"] == run_mod.usable_cores()
    m = run_job(_conf(["network.n=16", "plot=false"]), tmp_path / "b")  # threads=0: the share
    assert m["torch_threads"] == seen["threads"] == 1  # capped by OMP_NUM_THREADS=1


@pytest.mark.slow
def test_a_joblib_sweep_gives_each_job_its_share_of_the_cores(tmp_path, capfd, _joblib_workers):
    """n_jobs=2 with OMP_NUM_THREADS at the machine's cores (as a user may export it): each
    job runs max(1, cores // 2) torch threads, not the environment's count per job."""
    cores = run_mod.usable_cores()
    sweep = tmp_path / "sweep"
    p = _run_cli(capfd, ["-m", "network.n=16,25", "plot=false", "hydra/launcher=joblib",
                         "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}"], cwd=tmp_path,
                 env_extra={"OMP_NUM_THREADS": str(cores)})
    assert p.returncode == 0, p.stderr[-3000:]
    for n in ("0", "1"):
        run = json.loads((sweep / n / "run.json").read_text())
        assert (run["torch_threads"], run["parallel_jobs"], run["cores"]) == (max(1, cores // 2), 2, cores)
        assert _metrics(sweep / n)["torch_threads"] == max(1, cores // 2)


def test_the_slurm_launcher_gives_blas_the_jobs_cpus():
    from omegaconf import OmegaConf

    cfg = _compose(["hydra/launcher=slurm", "hydra.launcher.cpus_per_task=4"], return_hydra_config=True)
    launcher = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    assert launcher["setup"] == ["export OMP_NUM_THREADS=4 OPENBLAS_NUM_THREADS=4 MKL_NUM_THREADS=4"]
    assert run_mod.job_threads(0, launcher, cores=16, env={})["torch_threads"] == 4


# ------------------------------------------------ damaged results, blocked job folders
def test_resume_repairs_damaged_results(tmp_path, capfd):
    """Eight bytes altered inside job 0's x_hat (np.load fails its CRC) and job 1's result.npz
    rewritten whole with another x_hat (a valid zip): collect names both damaged, a resume runs
    both again, and the sweep is whole."""
    from test_collect import alter_x_hat

    sweep = tmp_path / "sweep"
    args = ["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"]
    assert _run_cli(capfd, args, cwd=tmp_path).returncode == 0
    ids = {n: _metrics(sweep / n)["run_id"] for n in ("0", "1")}
    alter_x_hat(sweep / "0" / "result.npz")
    d = dict(np.load(sweep / "1" / "result.npz"))
    np.savez(sweep / "1" / "result.npz", **{**d, "x_hat": d["x_hat"] * 0.5})
    res = collect_mod.collect(sweep, plot=False)
    assert [(j.status, j.action) for j in res["jobs"]] == [("damaged", "run")] * 2
    assert all(j.problem.startswith("result.npz is damaged") for j in res["jobs"])
    text = collect_mod.report(res, sweep, 0.95)
    assert "2 damaged" in text and "would rerun 2 job(s): 0, 1" in text
    p = _run_cli(capfd, [*args, "resume=true"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    res = collect_mod.collect(sweep, plot=False)
    assert res["counts"]["finished"] == 2
    for n in ("0", "1"):
        assert _metrics(sweep / n)["run_id"] != ids[n]
        check_metrics(sweep / n, plot=False)  # the new result.npz recomputes
        assert (sweep / n / "previous" / ids[n] / "result.npz").is_file()  # the damaged one, kept


@pytest.mark.parametrize("make, what", [(lambda p: p.write_text("notes"), "a regular file"),
                                        (os.mkfifo, "a FIFO (named pipe)")])
def test_a_sweep_refuses_to_start_where_a_job_folder_is_not_a_folder(tmp_path, capfd, make, what):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    make(sweep / "1")
    args = ["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}", "resume=true"]
    p = _run_cli(capfd, args, cwd=tmp_path)
    assert p.returncode == 1
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert lines == [f"torchfield: {sweep / '1'} is {what}, not a folder: job 1 [network.n=25 "
                     "plot=False resume=True] cannot be written there (move it away or remove it); "
                     "nothing was run"], lines
    assert sorted(x.name for x in sweep.iterdir()) == ["1"]  # no job ran, no multirun.yaml
    job = collect_mod.classify(sweep / "1")
    assert (job.status, job.action) == ("corrupt", "keep") and f"is {what}, not a folder" in job.problem
    if what == "a regular file":
        (sweep / "1").unlink()
        assert _run_cli(capfd, args, cwd=tmp_path).returncode == 0  # moved away: the sweep runs
        assert collect_mod.collect(sweep, plot=False)["counts"]["finished"] == 2


@pytest.mark.slow
def test_submitit_local_job(tmp_path, capfd):
    sweep = tmp_path / "sweep"
    p = _run_cli(capfd, ["-m", "network=chain", "solver=direct", "hydra/launcher=submitit_local",
                         "hydra.launcher.timeout_min=10", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    m = check_metrics(sweep / "0")
    assert (m["network"], m["N"], m["k"]) == ("chain", 100, 30)
    assert (sweep / ".submitit").is_dir()
    assert collect_mod.collect(sweep)["counts"]["finished"] == 1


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
    assert eps.get("torchfield-collect") == "torchfield.app.collect:main"


def test_library_does_not_import_hydra():
    code = ("import sys, torchfield, torchfield.plots, torchfield.fields, torchfield.memory, "
            "torchfield.analysis, torchfield.ocean, torchfield.observability, torchfield.io; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('hydra', 'omegaconf')))")
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_wheel_ships_the_configs(tmp_path):
    """`pip install .` (not editable) then `torchfield` from any folder: the wheel carries conf/."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md"):
        shutil.copy(REPO / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(REPO / "torchfield", src / "torchfield", ignore=ignore)
    shutil.copytree(REPO / "conf", src / "conf", ignore=ignore)
    env = _env()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    w = subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist"), str(src)],
                       check=False, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert w.returncode == 0, w.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("torchfield-*.whl")
    target = tmp_path / "site"
    i = subprocess.run([*pip, "install", "--no-deps", "--target", str(target), str(wheel)],
                       check=False, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert i.returncode == 0, i.stderr[-3000:]
    assert (target / "torchfield" / "conf" / "config.yaml").read_text() == (REPO / "conf" / "config.yaml").read_text()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**env, "PYTHONPATH": str(target)}
    env.pop("TORCHFIELD_CONFIG_DIR", None)
    where = subprocess.run([sys.executable, "-c", "import torchfield.app.main as m; print(m.__file__, m.config_dir())"],
                           check=False, capture_output=True, text=True, timeout=120, env=env, cwd=elsewhere)
    assert where.stdout.split() == [str(target / "torchfield" / "app" / "main.py"), str(target / "torchfield" / "conf")]
    p = subprocess.run([sys.executable, "-m", "torchfield", "--cfg", "job", "network=chain"], check=False,
                       capture_output=True, text=True, timeout=120, env=env, cwd=elsewhere)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "network:\n  kind: chain\n" in p.stdout and "lam: 1.0e-06" in p.stdout


# ------------------------------------------------------- observability and salinity jobs
def test_observability_mode(tmp_path):
    out = tmp_path / "obs"
    run_job(_conf(["mode=observability", "observability.n=16", "observability.ratios=[0.25,0.5]",
                   "observability.figures=[trace_bounds,energy]", "observability.sizes=[4,9,16]"]), out)
    m = _metrics(out)
    assert m["mode"] == "observability" and set(m["figures"]) == {"trace_bounds", "energy"}
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs and set(pngs) <= set(m["files"])


def test_salinity_field(tmp_path):
    m = check_metrics(_write(tmp_path, ["experiment=paper_salinity", "solver=direct"]))
    assert m["field"] == "salinity" and m["units"] == "psu"
    res = np.load(tmp_path / "run" / "result.npz")
    x = res["x_true"]
    assert 30 < x.mean() < 40  # psu
    # the CF-1.8 NetCDF beside result.npz holds the same numbers, with units and the identity
    import xarray as xr

    assert "estimate.nc" in m["files"]
    with xr.open_dataset(tmp_path / "run" / "estimate.nc") as ds:
        assert ds.attrs["Conventions"].startswith("CF-1.8")
        assert ds["lat"].attrs["units"] == "degrees_north" and ds["lon"].attrs["units"] == "degrees_east"
        names = {v: ds[v].attrs.get("long_name", "") for v in ds.data_vars}
        est = next(v for v, ln in names.items() if "estimat" in ln.lower())
        np.testing.assert_allclose(ds[est].values.reshape(-1), res["x_hat"].reshape(-1), rtol=1e-12)
        assert m["run_id"] in str(ds.attrs)
    # run.json holds the SHA-256 of every file of the result, the NetCDF file included
    import hashlib

    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert set(run["sha256"]) == {"metrics.json", "result.npz", "estimate.nc", "field.png"}
    for name, digest in run["sha256"].items():
        assert hashlib.sha256((tmp_path / "run" / name).read_bytes()).hexdigest() == digest, name


def test_estimate_nc_writes_the_horizon_rounded():
    """A rate with a rounding error of its own (1 / (5.1 - 5.0) = 10.000000000000036 Hz) makes
    M / rate = 29.999999999999893 s: written to 12 significant digits, T_s is 30 s."""
    import xarray as xr

    net = tf.grid(3)
    rate = 1 / (5.1 - 5.0)
    obs = tf.Observer(net, net.first(3), T=30.0, rate=rate)
    assert obs.M == 300 and obs.T == 29.999999999999893  # the library's horizon: M / rate
    rec = tf.reconstruct(obs, obs.observe(tf.gaussian_field(net.positions)), lam=1e-6, method="direct")
    ds = tf.to_xarray(rec, obs)
    assert isinstance(ds, xr.Dataset)
    assert repr(ds.attrs["T_s"]) == "30.0" and repr(ds.attrs["rate_hz"]) == "10.0"
    obs = tf.Observer(net, net.first(3), T=0.3, rate=3.0)  # 1/3 s: kept to 12 digits, not to 1
    ds = tf.to_xarray(tf.reconstruct(obs, obs.observe(tf.gaussian_field(net.positions)), lam=1e-6,
                                     method="direct"), obs)
    assert ds.attrs["T_s"] == pytest.approx(1 / 3, rel=1e-12) and ds.attrs["rate_hz"] == 3.0


@pytest.mark.slow
def test_reproduce_paper_figures(tmp_path, capfd):
    out = tmp_path / "repro"
    # `python scripts/reproduce_paper.py ...` (its runs are in-process already), in this process
    script = str(REPO / "scripts" / "reproduce_paper.py")
    p = run_in_process(capfd, python_script(script), [script, "--out", str(out), "--no-sweeps", "--no-noise", "--threads", "1"], env=_env())
    assert p.returncode == 0, p.stderr[-3000:]
    report = (out / "REPORT.md").read_text()
    for fig in ("estimate_chain/field.png", "estimate_grid/field.png", "estimate_grid_saline/field.png",
                "observability_n100/trace_bounds_n100.png", "observability_n10000/trace_bounds_n10000.png",
                "observability_n100/energy.png"):
        assert (out / fig).is_file(), fig
        assert fig in report
    assert "relative error **68.2" in report and "relative error **2.41 %**" in report
    assert report.count("bounds hold at every ratio: **True**") == 2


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


# ------------------------------------------------------- the checks before Hydra starts
def test_precheck_expands_a_sweep_like_the_basic_sweeper():
    from torchfield.app.main import precheck

    info = precheck(["-m", "experiment=paper_sweep"])
    assert info["multirun"] and len(info["jobs"]) == 24 and info["sweep_dir"] is None
    assert sorted({j for job in info["jobs"] for j in job if j.startswith("network=")}) == \
        ["network=chain", "network=grid"]
    info = precheck(["-m", "network.n=16,10", "hydra.sweep.dir=somewhere"])  # n=10: that job's error.json
    assert info["jobs"] == [["network.n=16", "hydra.sweep.dir=somewhere"], ["network.n=10", "hydra.sweep.dir=somewhere"]]
    assert info["sweep_dir"] == "somewhere"
    with pytest.raises(SystemExit, match=r"^torchfield: network=nosuch: no option 'nosuch' in config group 'network'"):
        precheck(["-m", "network=grid,nosuch"])
    with pytest.raises(SystemExit, match=r"^torchfield: \[network.n=25 \+lamda=1\] lamda: no such key"):
        precheck(["-m", "network.n=25", "+lamda=1"])
    assert precheck(["--help"]) == {"multirun": False, "jobs": None, "sweep_dir": None,
                                    "hashes": None}  # left to Hydra


def test_precheck_refuses_a_single_run_too_large(monkeypatch):
    from torchfield.app.main import precheck

    monkeypatch.setenv("TORCHFIELD_MEMORY_LIMIT", "1G")
    with pytest.raises(SystemExit, match=r"^torchfield: a direct solve's dense N x N matrix .* more than the memory limit of 1 GiB"):
        precheck(["solver=direct", "network.n=40000"])


# ============================================================ hardening: the app's dead ends


def test_stray_temporaries_of_a_killed_writer_are_cleaned_on_the_next_run(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    stray = [".metrics.json.0123456789ab.tmp", ".result.npz.a1b2c3d4e5f6.tmp"]
    for name in stray:
        (out / name).write_bytes(b"half")
    keep = [".keep", ".metrics.json.xyz.tmp", "notes.tmp"]  # not atomic_write's names
    for name in keep:
        (out / name).write_text("mine")
    run_job(_conf(["network.n=16", "plot=false"]), out)
    names = {p.name for p in out.iterdir()}
    assert not names & set(stray) and set(keep) <= names
    assert not [n for n in names if n.endswith(".tmp") and n not in keep]


def test_a_job_stopped_while_drawing_its_figure_is_not_finished_and_is_rerun(tmp_path, monkeypatch):
    from torchfield import plots

    real = plots.plot_field_comparison

    def killed(*a, **k):
        raise KeyboardInterrupt  # the process dies while drawing: nothing after this runs

    monkeypatch.setattr(plots, "plot_field_comparison", killed)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_job(_conf(["network.n=16"]), out)
    m = _metrics(out)
    assert (m["plot"], m["figure"], m["plot_error"]) == (True, None, None)
    st = jobs_mod.job_status(out, m["overrides"], m["config_hash"])
    ident = jobs_mod.JobIdentity(jobs_mod.new_run_id(), m["overrides"], m["config_hash"])
    assert st.status != "finished" and "field.png was never drawn" in st.reason
    assert jobs_mod.resume_decision(out, ident)[0] == "run"
    monkeypatch.setattr(plots, "plot_field_comparison", real)
    run_job(_conf(["network.n=16"]), out, ident)
    m = _metrics(out)
    assert m["figure"] == "field.png" and "field.png" in m["files"] and (out / "field.png").is_file()
    assert jobs_mod.resume_decision(out, ident)[0] == "skip"


def test_sigterm_logs_interrupted_and_the_job_records_it(tmp_path, monkeypatch, caplog):
    import signal

    def terminated(*a, **k):
        os.kill(os.getpid(), signal.SIGTERM)  # delivered here, in the middle of the solve
        raise AssertionError("SIGTERM did not stop the job")

    monkeypatch.setattr(tf, "reconstruct", terminated)
    old = signal.signal(signal.SIGTERM, main_mod._interrupted)
    try:
        with pytest.raises(SystemExit) as e:
            run_job(_conf(["network.n=16", "plot=false"]), tmp_path / "run")
    finally:
        signal.signal(signal.SIGTERM, old)
    assert e.value.code == 128 + signal.SIGTERM
    assert f"interrupted by SIGTERM (pid {os.getpid()})" in caplog.text
    err = json.loads((tmp_path / "run" / "error.json").read_text())
    assert (err["type"], err["message"]) == ("Interrupted", "interrupted by SIGTERM")
    st = jobs_mod.job_status(tmp_path / "run", err["overrides"], err["config_hash"])
    assert (st.status, st.action) == ("failed", "run")


def test_error_json_on_a_full_disk_is_a_log_line_not_a_new_error(tmp_path, monkeypatch, caplog):
    import errno

    def full(path, obj):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(run_mod, "write_json", full)
    assert run_mod.write_failure(tmp_path, RuntimeError("boom")) is False
    assert "error.json not written" in caplog.text and "No space left on device" in caplog.text


# ------------------------------------------------------------------------- memory
def _bytes(conf, words):
    return [b for what, b, _ in build_mod.job_memory(conf) if words in what]


def test_job_memory_covers_the_accessible_modes_of_a_long_chain(monkeypatch):
    """python -m torchfield network=chain network.n=200000: the spectral reads build C V, a
    k x N matrix (96 GB in float64), before any solve."""
    conf = _conf(["network=chain", "network.n=200000"])
    (modes,) = _bytes(conf, "accessible modes")
    assert modes >= 60000 * 200000 * 8  # k = 0.3 N, float64
    monkeypatch.setenv("TORCHFIELD_MEMORY_LIMIT", "16G")
    with pytest.raises(MemoryLimitError, match="accessible modes C V, k x N = 60000 x 200000"):
        build_mod.check_job_memory(conf)
    with pytest.raises(SystemExit, match=r"^torchfield: the lattice propagator's accessible modes"):
        main_mod.precheck(["network=chain", "network.n=200000"])


@pytest.mark.parametrize("overrides", [["network=chain", "network.n=50"],
                                       ["network=random_geometric", "network.n=60", "sensors=random"]])
def test_accessible_modes_estimate_covers_the_librarys_allocation(overrides):
    conf = _conf(overrides)
    net = build_mod.build_network(conf.network)
    obs = build_mod.build_observer(conf, net, build_mod.build_accessible(conf.sensors, net))
    modes = obs.propagator.accessible_modes()
    assert modes.shape[-2:] == (obs.k, net.n)
    (est,) = _bytes(conf, "accessible modes")
    assert est >= 2 * modes.numel() * modes.element_size()  # the identity it is built from, and it


_NETS = {"grid": ["network=grid", "network.n=16"],
         "grid_rows": ["network=grid", "network.n=16", "sensors=count", "sensors.count=8"],
         "chain": ["network=chain", "network.n=16"],
         "rgg": ["network=random_geometric", "network.n=16", "network.radius=0.5"]}
_ROUTE_CASES = [  # (network, overrides): propagators x lost samples x motion x solvers
    *[(net, [p, s]) for net in ("grid", "grid_rows", "chain", "rgg")
      for p, s in (("propagator=auto", "solver=auto"), ("propagator=auto", "solver=cg"),
                   ("propagator=expm", "solver=auto"))],
    ("grid", ["propagator=chebyshev", "solver=cg", "solver.operator=gramian"]),
    ("grid_rows", ["propagator=spectral", "solver=direct"]),
    ("chain", ["propagator=spectral", "lam=gcv", "noise=gaussian"]),
    *[(net, [extra, s]) for net in ("grid", "grid_rows", "rgg") for extra in ("loss=0.2", "motion=random_waypoint")
      for s in ("solver=auto", "solver=cg")],
    ("grid", ["loss=0.2", "propagator=expm", "solver=auto"]),
    ("chain", ["motion=random_waypoint", "lam=gcv", "noise=gaussian"]),
]


@pytest.mark.parametrize("limit", ["8", "default"])
@pytest.mark.parametrize("net, overrides", _ROUTE_CASES)
def test_the_app_expects_the_route_the_library_takes(tmp_path, monkeypatch, limit, net, overrides):
    """The memory check's prediction of the propagator and the form of G (build.py, from the
    config alone) is what the job then runs (the library's own report, metrics.json's
    ``propagator`` and ``route``), on both sides of the matrix limit (lowered to 8 robots so
    that both sides are small) and of the eigh limit."""
    import torchfield.plan as plan
    import torchfield.propagators as propagators

    if limit == "8":  # the library's limits: the app's plan reads the same ones
        monkeypatch.setattr(plan, "MATRIX_MAX_N", 8)
        monkeypatch.setattr(propagators, "EIGH_MAX_N", 8)
    conf = _conf([*_NETS[net], *overrides, "plot=false", "T=2", "rate=5", "exact_max_n=0"])
    m = run_mod.reconstruction_job(conf, tmp_path)
    form = m["route"].split("/")[-1].split("+")[0]
    assert (build_mod.propagator_name(conf), build_mod._solve_form(conf)) == (m["propagator"], form), m["route"]


def test_job_memory_counts_the_posterior_covariance_as_n_by_n():
    n = 2500
    conf = _conf(["network.n=2500", "noise=gaussian", "posterior=true"])
    (post,) = _bytes(conf, "posterior covariance")
    assert post == 2 * n * n * 8  # (G + lam I) and its inverse, float64
    limit = 2 * n * n * 8 - 1
    with pytest.raises(MemoryLimitError, match="posterior covariance"):
        build_mod.check_job_memory(conf, limit=limit)
    build_mod.check_job_memory(_conf(["network.n=2500", "noise=gaussian"]), limit=limit)


def test_cli_refuses_a_chain_too_large_before_making_a_folder(tmp_path, capfd):
    p = _run_cli(capfd, ["network=chain", "network.n=200000", "hydra.run.dir=run"], cwd=tmp_path,
                 env_extra={"TORCHFIELD_MEMORY_LIMIT": "16G"})
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert p.returncode == 1 and len(lines) == 1, lines
    assert "accessible modes" in lines[0] and "more than the memory limit of 16 GiB" in lines[0]
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------ fields through the app
def test_field_depth_null_and_time_index_reach_the_netcdf_loader(monkeypatch):
    seen = {}

    class Stop(Exception):
        pass

    def fake(path, **kw):
        seen.update(kw, path=path)
        raise Stop

    from torchfield import ocean

    monkeypatch.setattr(ocean, "open_netcdf", fake)
    conf = _conf(["field=salinity", "field.path=/data/sss.nc", "field.depth=null", "field.time_index=3"])
    with pytest.raises(Stop):
        build_mod.build_field(conf.field, tf.grid(4))
    assert (seen["path"], seen["depth"], seen["time_index"]) == ("/data/sss.nc", None, 3)
    with pytest.raises(ConfigError, match="field.depth=null: only a NetCDF file"):
        _conf(["field=salinity", "field.depth=null"])
    with pytest.raises(ConfigError, match="field.time_index=-1"):
        _conf(["field=salinity", "field.path=x.nc", "field.time_index=-1"])


def test_salinity_defaults_to_the_consensus_prior_and_gcv_stays_near_the_field(tmp_path):
    assert _conf(["field=salinity"]).prior.name == "consensus"
    assert _conf(["field=salinity", "prior=zero"]).prior.name == "zero"  # the command line wins
    out = _write(tmp_path, ["field=salinity", "network=chain", "noise=gaussian", "lam=gcv", "plot=false"])
    m = _metrics(out)
    x = np.load(out / "result.npz")["x_true"]
    assert m["prior"] == "consensus"
    assert m["rmse"] < x.std()  # the zero prior's GCV estimate is ~45 s.d. off here


# ------------------------------------------- what stops a run or a sweep: one line, a summary
def _main(monkeypatch, capsys, args):
    """``torchfield ARGS`` in this process (so the test can make Hydra's writes fail);
    returns (SystemExit code or message, stdout + stderr)."""
    import signal

    monkeypatch.setattr(sys, "argv", ["torchfield", *args])
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    monkeypatch.setenv("TORCHFIELD_SWEEP_TOKEN", secrets.token_hex(8))
    old = signal.getsignal(signal.SIGTERM)
    try:
        main_mod.main()
        code = 0
    except SystemExit as e:
        code = e.code
    finally:
        signal.signal(signal.SIGTERM, old)
    out = capsys.readouterr()
    return code, out.out + out.err


def _enospc(*a, **k):
    import errno

    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_while_hydra_saves_a_jobs_config_stops_the_sweep_in_one_line(tmp_path, monkeypatch, capsys):
    import errno

    import hydra.core.utils as hydra_utils

    real = hydra_utils._save_config

    def save(cfg, filename, output_dir):
        if Path(output_dir).parent.name == "1":
            raise OSError(errno.ENOSPC, "No space left on device", str(Path(output_dir) / filename))
        return real(cfg, filename, output_dir)

    monkeypatch.setattr(hydra_utils, "_save_config", save)
    sweep = tmp_path / "sweep"
    code, text = _main(monkeypatch, capsys, ["-m", "network.n=16,25", "plot=false",
                                             f"hydra.sweep.dir={sweep}"])
    assert isinstance(code, str) and code.startswith("torchfield: the disk is full: ")
    assert str(sweep / "1" / ".hydra" / "config.yaml") in code and "\n" not in code
    assert f"sweep {sweep}: 1 finished, 0 failed" in text and "Traceback" not in text
    assert collect_mod.classify(sweep / "0").status == "finished"


def test_a_run_folder_that_is_a_file_is_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "run").write_text("notes")
    code, text = _main(monkeypatch, capsys, ["network.n=16", f"hydra.run.dir={tmp_path / 'run'}"])
    assert code == (f"torchfield: {tmp_path / 'run'} is a regular file, not a folder: nothing can be "
                    "written there (FileExistsError: File exists)")
    assert "Traceback" not in text and (tmp_path / "run").read_text() == "notes"


def test_a_read_only_run_folder_is_one_line(tmp_path, monkeypatch, capsys):
    import errno

    import hydra.core.utils as hydra_utils

    def save(cfg, filename, output_dir):
        raise PermissionError(errno.EACCES, "Permission denied", str(Path(output_dir) / filename))

    monkeypatch.setattr(hydra_utils, "_save_config", save)
    code, text = _main(monkeypatch, capsys, ["network.n=16", f"hydra.run.dir={tmp_path / 'run'}"])
    assert code == f"torchfield: permission denied: {tmp_path / 'run' / '.hydra' / 'config.yaml'} " \
                   "(PermissionError: Permission denied)"
    assert "Traceback" not in text


def test_a_full_disk_mid_sweep_fails_each_job_in_one_line_and_ends_with_the_summary(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(run_mod, "write_npz", _enospc)  # result.npz: the disk is full

    real = run_mod.write_json

    def write_json_full(path, obj):
        if Path(path).name == "error.json":
            _enospc()
        return real(path, obj)

    monkeypatch.setattr(run_mod, "write_json", write_json_full)
    sweep = tmp_path / "sweep"
    code, text = _main(monkeypatch, capsys, ["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"])
    assert code.startswith("torchfield: 2 job(s) of the sweep failed")
    assert "Traceback" not in text
    assert f"sweep {sweep}: 0 finished, 2 failed" in text
    for n in ("0", "1"):
        job = collect_mod.classify(sweep / n)
        assert job.status == "unfinished" and "stopped without writing error.json (a full disk?)" in job.problem


def test_a_sweep_folder_that_cannot_be_locked_is_one_line(tmp_path, monkeypatch, capsys):
    import errno

    sweep = tmp_path / "sweep"
    sweep.mkdir()
    real = os.open

    def read_only(path, flags, *a, **k):
        if str(path) == str(sweep / jobs_mod.LOCK_NAME):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real(path, flags, *a, **k)

    monkeypatch.setattr(os, "open", read_only)
    code, text = _main(monkeypatch, capsys, ["-m", "network.n=16", "plot=false", f"hydra.sweep.dir={sweep}",
                                             "resume=true"])
    assert code.startswith(f"torchfield: the sweep folder {sweep} cannot be used: permission denied: "
                           f"{sweep / jobs_mod.LOCK_NAME}")
    assert f"sweep {sweep}: 0 finished, 0 failed" in text and "Traceback" not in text


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores file permissions")
def test_cli_resume_into_a_read_only_sweep_folder(tmp_path):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    sweep.chmod(0o555)
    try:
        p = _cli(["-m", "network.n=16", "plot=false", f"hydra.sweep.dir={sweep}", "resume=true"], cwd=tmp_path)
    finally:
        sweep.chmod(0o755)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith(f"torchfield: the sweep folder {sweep} cannot be used")


def test_a_dead_launcher_worker_is_one_line_after_the_summary(tmp_path, monkeypatch, capsys):
    from joblib.externals.loky.process_executor import TerminatedWorkerError

    sweep = tmp_path / "sweep"

    def app():
        main_mod._SWEEP["dir"] = str(sweep)
        raise TerminatedWorkerError("A worker process managed by the executor was unexpectedly "
                                    "terminated (SIGKILL)\nmore")

    monkeypatch.setattr(main_mod, "_app", app)
    code, text = _main(monkeypatch, capsys, ["-m", "network.n=16,25", f"hydra.sweep.dir={sweep}"])
    assert code.startswith("torchfield: a worker process of the launcher died (TerminatedWorkerError: "
                           "A worker process managed by the executor was unexpectedly terminated")
    assert f"sweep {sweep}: 0 finished, 0 failed" in text and "Traceback" not in text


@pytest.mark.slow
def test_a_job_left_by_a_launch_with_other_config_files_is_not_taken_for_this_ones(tmp_path, capfd):
    """A sweep at T = 50, rerun with TORCHFIELD_CONFIG_DIR at a copy of conf/ with T = 45 and
    stopped after job 0: collect must not report one finished job at each T."""
    sweep = tmp_path / "sweep"
    args = ["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"]
    assert _run_cli(capfd, args, cwd=tmp_path).returncode == 0
    old_job1 = tmp_path / "old1"
    shutil.copytree(sweep / "1", old_job1, symlinks=True)
    conf45 = tmp_path / "conf45"
    shutil.copytree(CONF, conf45)
    text = (conf45 / "config.yaml").read_text()
    assert "\nT: 50.0" in text
    (conf45 / "config.yaml").write_text(text.replace("\nT: 50.0", "\nT: 45.0"))
    env = {"TORCHFIELD_CONFIG_DIR": str(conf45)}
    assert _run_cli(capfd, args, cwd=tmp_path, env_extra=env).returncode == 0
    shutil.rmtree(sweep / "1")
    shutil.copytree(old_job1, sweep / "1", symlinks=True)  # as if stopped before job 1 began
    record = json.loads((sweep / "torchfield_sweep.json").read_text())
    assert record["config_hashes"][0] == json.loads((sweep / "0" / "run.json").read_text())["config_hash"]
    res = collect_mod.collect(sweep, plot=False)
    by = {j.path.name: j for j in res["jobs"]}
    assert by["0"].status == "finished" and by["0"].metrics["T"] == 45.0
    assert (by["1"].status, by["1"].action) == ("stale", "keep")
    assert "the latest launch of this sweep asks for" in by["1"].problem
    # the resume of the T = 45 sweep decides as collect said: job 0 skipped, job 1 left alone
    p = _run_cli(capfd, [*args, "resume=true"], cwd=tmp_path, env_extra=env)
    assert p.returncode == 1
    out = p.stdout + p.stderr
    assert "job 0 [" in out and "finished before" in out and "not overwritten: stale" in out
    assert _metrics(sweep / "1")["T"] == 50.0


@pytest.mark.slow
def test_cli_sigterm_logs_interrupted_and_leaves_a_record(tmp_path):
    import signal
    import time

    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "torchfield", "network.n=900", "solver=cg",
                             "solver.operator=sweep", "propagator=rk4", "propagator.allow_slow=true", "solver.max_iter=100000",
                             "solver.tol=1e-300", "exact_max_n=0", "plot=false", f"hydra.run.dir={run}"],
                            cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (run / "run.json").exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        time.sleep(1.0)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "Traceback" not in out + err
    assert "interrupted by SIGTERM" in (run / "torchfield.log").read_text()
    rec = json.loads((run / "error.json").read_text())
    assert (rec["type"], rec["message"]) == ("Interrupted", "interrupted by SIGTERM")
    assert collect_mod.classify(run).status == "failed"


_KILLER = '''
import os
if os.environ.get("TF_TEST_KILL_N"):
    import signal
    import torchfield.app.run as run

    real = run.reconstruction_job

    def job(conf, outdir, ident=None):
        if conf.network.size() == int(os.environ["TF_TEST_KILL_N"]):
            os.kill(os.getpid(), signal.SIGKILL)  # the worker dies (the OOM killer, kill -9)
        return real(conf, outdir, ident)

    run.reconstruction_job = job
'''


@pytest.mark.slow
def test_a_killed_joblib_worker_ends_the_sweep_with_its_summary_and_one_line(tmp_path, capfd, _joblib_workers):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_KILLER)  # imported by every worker process
    sweep = tmp_path / "sweep"
    p = _run_cli(capfd, ["-m", "network.n=16,25,36", "plot=false", "hydra/launcher=joblib",
                         "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}"], cwd=tmp_path,
                 env_extra={"PYTHONPATH": str(site), "TF_TEST_KILL_N": "25"})
    assert p.returncode == 1 and "Traceback" not in p.stdout + p.stderr
    last = p.stderr.strip().splitlines()[-2:]
    assert last[0].startswith(f"torchfield: sweep {sweep}: ") and "finished" in last[0]
    assert last[1].startswith("torchfield: a worker process of the launcher died (TerminatedWorkerError")
    res = collect_mod.collect(sweep, plot=False)
    assert res["counts"]["finished"] + res["counts"]["unfinished"] + res["counts"]["missing"] == 3
    assert {j.action for j in res["jobs"] if j.status != "finished"} == {"run"}


def test_what_hydra_itself_refuses_stays_one_line(tmp_path, monkeypatch, capsys):
    """--cfg skips the app's own checks: Hydra's refusal reaches main() (which lets errors
    outside a job through to report them) and is still one line, not a traceback."""
    code, text = _main(monkeypatch, capsys, ["--cfg", "job", "network=nosuch"])
    assert isinstance(code, str) and code.startswith("torchfield: network=nosuch: no option 'nosuch'")
    assert "Traceback" not in text


def test_degree_matched_networks_are_built_from_their_configs():
    """network=random_regular / configuration / watts_strogatz build the library's graphs with the
    degrees they promise; bad settings are refused by name."""
    from torchfield.app.build import build_network

    net = build_network(_conf(["network=random_regular", "network.n=36", "network.degree=3"]).network)
    assert net.n == 36 and bool((net.degrees == 3).all()) and net.is_connected
    like = tf.grid(6)
    net = build_network(_conf(["network=configuration", "network.n=36", "network.like=grid"]).network)
    assert torch.equal(net.degrees.sort().values, like.degrees.sort().values)
    net = build_network(_conf(["network=watts_strogatz", "network.n=36", "network.p=0"]).network)
    assert torch.equal(net.edges, tf.torus(6).edges)  # p = 0: the torus itself
    for bad, words in ((["network=random_regular", "network.n=9", "network.degree=3"], "n * degree even"),
                       (["network=configuration", "network.like=ring"], "grid or chain"),
                       (["network=watts_strogatz", "network.p=2"], "[0, 1]"),
                       (["network=watts_strogatz", "network.n=30"], "perfect square")):
        with pytest.raises(Exception, match=re.escape(words)):
            _conf(bad)
