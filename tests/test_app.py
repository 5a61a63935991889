"""The Hydra application: configured runs, bad overrides, sweeps, launchers, job identity.

In-process tests compose the configs with Hydra's compose API and call the job function
(fast); the command-line behaviour (exit codes, run folders, sweeps, resume, launchers) is
checked in subprocesses, the long ones marked slow. Collecting damaged folders:
tests/test_collect.py; memory refusals: tests/test_memory.py.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException, MissingConfigException

import torchfield as tf
from torchfield.app import collect as collect_mod
from torchfield.app.config import ConfigError, NetworkConf, NetworkKind, register, to_config
from torchfield.app.jobs import FolderBusy, folder_lock
from torchfield.app.main import config_dir
from torchfield.app.run import run_job
from torchfield.io import write_json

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
    return subprocess.run([sys.executable, "-m", "torchfield", *args], check=False, cwd=cwd,
                          env=_env(env_extra), capture_output=True, text=True, timeout=timeout)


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
      "solver=cg", "solver.operator=sweep", "T=10", "rate=5"],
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


def test_a_misspelt_key_without_plus_names_the_closest_one(tmp_path):
    p = _cli(["lamda=1", "solver.tols=1", "hydra.run.dir=run"], cwd=tmp_path, timeout=120)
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


@pytest.mark.parametrize("args, words", [
    (["network=nosuch"], ["network=nosuch", "chain, grid"]),
    (["+lamda=1"], ["lamda: no such key (did you mean lam?)"]),
    pytest.param(["sensors.ratio=1.5"], ["sensors.ratio=1.5"], marks=pytest.mark.slow),
    pytest.param(["T=-1"], ["T=-1"], marks=pytest.mark.slow),
    pytest.param(["network.n=10"], ["network.n=10", "perfect square"], marks=pytest.mark.slow),
    pytest.param(["solver.method=newton"], ["solver.method", "newton"], marks=pytest.mark.slow),
])
def test_cli_bad_overrides_one_line_and_no_folder(tmp_path, args, words):
    run = tmp_path / "run"
    p = _cli([*args, f"hydra.run.dir={run}"], cwd=tmp_path, timeout=120)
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


def test_cli_runtime_error_is_one_line_with_error_json(tmp_path):
    missing = tmp_path / "nosuch.nc"
    p = _cli(["field=salinity", f"field.path={missing}", "hydra.run.dir=run"], cwd=tmp_path, timeout=120)
    assert p.returncode == 1
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert lines == [f"torchfield: no such NetCDF file: {missing}"], lines
    err = json.loads((tmp_path / "run" / "error.json").read_text())
    assert err["type"] == "FileNotFoundError" and err["traceback"]
    assert "no such NetCDF file" in (tmp_path / "run" / "torchfield.log").read_text()  # the log has it too


def test_cli_help_describes_the_app(tmp_path):
    p = _cli(["--help", "network=chain", "solver=direct"], cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    h = p.stdout
    assert h.startswith("torchfield: scalar field estimation by a networked robot swarm.")
    assert "dX/dt = -L X" in h and "k accessible robots" in h
    for group in ("network", "field", "sensors", "solver", "propagator", "noise", "experiment"):
        assert f"\n  {group} " in h, group  # a described group line
        assert f"\n{group}: " in h, group  # and its options, as found in conf/
    assert "network: chain, grid, random_geometric, ring, torus" in h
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


def test_cli_run_into_a_busy_folder_refuses_and_restores_its_hydra_files(tmp_path):
    out = tmp_path / "run"
    run_job(_conf(["network.n=16", "plot=false"]), out)  # a run whose lock we then hold
    run = json.loads((out / "run.json").read_text())
    (out / ".hydra").mkdir()
    (out / ".hydra" / "overrides.yaml").write_text("- network.n=16\n- plot=false\n")
    with folder_lock(out):
        p = _cli(["network.n=25", "plot=false", f"hydra.run.dir={out}"], cwd=tmp_path, timeout=120)
    assert p.returncode == 1
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"torchfield: job folder {out} is in use by pid {os.getpid()}")
    assert _metrics(out)["run_id"] == run["run_id"]  # untouched
    assert "network.n=25" not in (out / ".hydra" / "overrides.yaml").read_text()  # Hydra's rewrite undone
    assert collect_mod.classify(out).status == "finished"


def test_cli_sweep_into_a_busy_sweep_folder_refuses(tmp_path):
    sweep = tmp_path / "sweep"
    with folder_lock(sweep):
        p = _cli(["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert p.returncode == 1
    assert f"sweep folder {sweep} is in use by pid {os.getpid()}" in p.stderr
    assert "Traceback" not in p.stderr
    assert sorted(x.name for x in sweep.iterdir()) == []  # no multirun.yaml, no job folder


# --------------------------------------------------------------- sweeps and their folders
@pytest.mark.slow
def test_rerun_with_a_bad_config_into_a_used_sweep_folder(tmp_path):
    """The old results of job 1 must not pass as the new job 1's: it fails validation, and its
    folder then holds only its own error.json (the old files are in previous/)."""
    sweep = tmp_path / "sweep"
    first = _cli(["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    old = _metrics(sweep / "1")
    p = _cli(["-m", "network.n=16,15", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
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
def test_two_sweeps_into_one_folder_are_told_apart(tmp_path):
    sweep = tmp_path / "sweep"
    assert _cli(["-m", "network.n=16,25", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path).returncode == 0
    assert _cli(["-m", "network.n=36", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path).returncode == 0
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
def test_resume_skips_finished_jobs_and_reruns_the_rest(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", "network.n=16,25,36", "plot=false", f"hydra.sweep.dir={sweep}"]
    assert _cli(args, cwd=tmp_path).returncode == 0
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
    p = _cli([*args, "resume=true"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "job 0 [network.n=16 plot=False resume=True]: finished before" in p.stdout + p.stderr
    after = {n: _metrics(sweep / n)["run_id"] for n in ("0", "1", "2")}
    assert after["0"] == ids["0"]  # skipped, untouched
    assert after["1"] != ids["1"] and after["2"] != ids["2"]  # rerun
    assert collect_mod.collect(sweep, plot=False)["counts"]["finished"] == 3
    # a resume whose job 2 changed is refused for that job; its finished result stays
    p = _cli(["-m", "network.n=16,25,49", "plot=false", f"hydra.sweep.dir={sweep}", "resume=true"], cwd=tmp_path)
    assert p.returncode == 1
    assert "not overwritten: it holds a finished run of other overrides [network.n=36 plot=False]" in p.stdout + p.stderr
    assert _metrics(sweep / "2")["run_id"] == after["2"] and _metrics(sweep / "2")["N"] == 36
    assert "network.n=36" in (sweep / "2" / ".hydra" / "overrides.yaml").read_text()  # restored


@pytest.mark.slow
def test_sweep_failure_is_one_line_and_the_sweep_goes_on(tmp_path):
    sweep = tmp_path / "sweep"
    p = _cli(["-m", "network.n=10,16", "plot=false", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert p.returncode == 1
    text = p.stdout + p.stderr
    assert "Traceback" not in text and "Error executing job" not in text
    assert sum("perfect square" in ln for ln in text.splitlines()) == 1
    res = collect_mod.collect(sweep, plot=False)
    assert (res["counts"]["finished"], res["counts"]["failed"]) == (1, 1)  # job 1 ran after job 0 failed


def test_cli_sweep_with_an_unknown_key_refuses_before_any_job(tmp_path):
    sweep = tmp_path / "sweep"
    p = _cli(["-m", "network.n=16,25", "+lamda=1", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert p.returncode == 1
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert len(lines) == 1 and "lamda: no such key (did you mean lam?)" in lines[0], lines
    assert not sweep.exists()


# --------------------------------------------------------------- launchers
@pytest.mark.slow
def test_joblib_multirun_resume_and_collect(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", "network=chain,grid", "sensors.ratio=0.1,0.3", "solver=direct", "plot=false",
            "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}"]
    p = _cli(args, cwd=tmp_path, timeout=600)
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
    p = _cli([*args, "resume=true"], cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = collect_mod.collect(sweep, plot=False)
    assert res["counts"]["finished"] == 4
    new = {j.path.name: j.metrics["run_id"] for j in res["jobs"]}
    assert [n for n in ids if new[n] == ids[n]] == ["0", "1", "2"] and new["3"] != ids["3"]


@pytest.mark.slow
def test_submitit_local_job(tmp_path):
    sweep = tmp_path / "sweep"
    p = _cli(["-m", "network=chain", "solver=direct", "hydra/launcher=submitit_local",
              "hydra.launcher.timeout_min=10", f"hydra.sweep.dir={sweep}"], cwd=tmp_path, timeout=600)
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
    x = np.load(tmp_path / "run" / "result.npz")["x_true"]
    assert 30 < x.mean() < 40  # psu


@pytest.mark.slow
def test_reproduce_paper_figures(tmp_path):
    out = tmp_path / "repro"
    p = subprocess.run([sys.executable, str(REPO / "scripts" / "reproduce_paper.py"), "--out", str(out),
                        "--no-sweeps", "--no-noise", "--threads", "1"], check=False, capture_output=True, text=True,
                       timeout=600, env=_env())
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
    assert precheck(["--help"]) == {"multirun": False, "jobs": None, "sweep_dir": None}  # left to Hydra


def test_precheck_refuses_a_single_run_too_large(monkeypatch):
    from torchfield.app.main import precheck

    monkeypatch.setenv("TORCHFIELD_MEMORY_LIMIT", "1G")
    with pytest.raises(SystemExit, match=r"^torchfield: a direct solve's dense N x N matrix .* more than the memory limit of 1 GiB"):
        precheck(["solver=direct", "network.n=40000"])
