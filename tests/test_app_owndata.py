"""``python -m torchfield data=PATH``: the main job on a swarm's own log (no ground truth),
single runs, sweeps over lam rules and sensor subsets with resume and collect, bad input."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import torch
from conftest import python_m, run_in_process

import torchfield as tf
from torchfield.app import collect as collect_mod
from torchfield.swarmlog import EXAMPLE


def _run(capfd, args, cwd):
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    return run_in_process(capfd, python_m("torchfield"), ["torchfield", *args], cwd=cwd, env=env)


def test_single_run_on_a_log(capfd, tmp_path):
    out = tmp_path / "run"
    p = _run(capfd, [f"data={EXAMPLE}", f"hydra.run.dir={out}"], tmp_path)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert {"estimate.nc", "map.png", "result.npz"} <= set(m["files"])
    assert "rel_error" not in m  # no ground truth, no error claimed
    assert m["lam_rule"] == "gcv" and m["sigma_rule"] == "evidence" and m["prior"] == "consensus"
    assert m["units"] == "degC" and m["quantity"] == "water temperature" and m["sample_model"] == "grid"
    log = tf.read_swarm(EXAMPLE)
    assert m["received_fraction"] == len(log.sample_time) / (151 * 8)
    assert abs(m["sigma"] / 0.01 - 1) < 0.3  # the example's noise is 0.01 degC
    # the job's numbers against the library called directly
    obs, y = log.observer(), log.y
    rec = tf.reconstruct(obs, y, lam="gcv", prior="consensus")
    assert m["lam_used"] == float(rec.lam)
    res = np.load(out / "result.npz")
    assert np.array_equal(res["x_hat"], rec.x0.numpy())
    pred = obs.observe(rec.x0).numpy()
    got = ~np.isnan(y.numpy())
    assert m["residual_rms"] == pytest.approx(np.sqrt(np.mean((pred - y.numpy())[got] ** 2)), rel=1e-12)
    post = tf.posterior(obs, y, lam=float(rec.lam), sigma=None, prior="consensus")
    assert np.allclose(res["std"], post.std.numpy(), rtol=1e-12, atol=0)
    assert m["posterior_std_max"] == pytest.approx(float(post.std.max()), rel=1e-12)
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(out / "estimate.nc") as ds:
        assert ds["x"].attrs["units"] == "m"
        assert ds["water_temperature_estimate"].attrs["units"] == "degC"
    text = (out / "torchfield.log").read_text()
    assert "water temperature in degC, positions in m" in text and "on a 5 Hz grid" in text
    assert "lam gcv, sigma by the evidence" in text


def test_irregular_log_runs_at_its_own_times(capfd, tmp_path):
    rng = np.random.default_rng(0)
    net = tf.grid(4)
    times = [np.cumsum(rng.uniform(0.05, 0.3, 40)) for _ in range(3)]
    x0 = tf.gaussian_field(net.positions) + 10.0
    obs = tf.Observer(net, [0, 5, 10], times=times)
    y = obs.observe(x0).numpy()
    from torchfield.sampling import union_grid

    t, _ = union_grid(times)
    values = [y[np.searchsorted(t.numpy(), ta), a] for a, ta in enumerate(times)]
    log = tf.SwarmLog.from_arrays(net.positions.numpy() * 50, net.edges.numpy(), times, values,
                                  weights=np.full(net.num_edges, 0.5), accessible=[0, 5, 10],
                                  quantity="salinity", units="psu")
    path = log.write(tmp_path / "log.nc")
    out = tmp_path / "run"
    p = _run(capfd, [f"data={path}", f"hydra.run.dir={out}", "plot=false", "lam=1e-4",
                     "noise.sigma=0.01"], tmp_path)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["sample_model"] == "times" and m["rate"] is None and m["units"] == "psu"
    rec = tf.reconstruct(log.observer(), log.y, lam=1e-4, prior="consensus")
    assert np.array_equal(np.load(out / "result.npz")["x_hat"], rec.x0.numpy())
    assert "at each robot's own times" in (out / "torchfield.log").read_text()


def test_a_log_of_several_windows_is_tracked(capfd, tmp_path):
    net = tf.grid(4)
    acc = [0, 5, 10]
    obs = tf.Observer(net, acc, T=4.0, rate=5.0)
    g = torch.Generator().manual_seed(0)
    times, values, windows = {a: [] for a in acc}, {a: [] for a in acc}, {a: [] for a in acc}
    for j in range(3):
        x = 10.0 + tf.gaussian_field(net.positions, center=(0.3 + 0.1 * j, 0.5)).double()
        y = obs.observe(x, noise=0.01, generator=g).numpy()
        for i, a in enumerate(acc):
            keep = np.arange(obs.M + 1) % (3 + i) != 1  # each robot loses its own samples
            times[a].append(obs.times.numpy()[keep])
            values[a].append(y[keep, i])
            windows[a].append(np.full(keep.sum(), j))
    cat = lambda d: {a: np.concatenate(v) for a, v in d.items()}  # noqa: E731
    log = tf.SwarmLog.from_arrays(net.positions.numpy() * 50, net.edges.numpy(), cat(times),
                                  cat(values), windows=cat(windows), weights=np.full(net.num_edges, 1.0),
                                  quantity="salinity", units="psu", rate=5.0)
    path = log.write(tmp_path / "log")
    out = tmp_path / "run"
    p = _run(capfd, [f"data={path}", f"hydra.run.dir={out}", "plot=false", "noise.sigma=0.01",
                     "tracking.q=1e-3", "tracking.prior_std=0.5"], tmp_path)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["mode"] == "tracking" and m["windows"] == 3 and m["units"] == "psu"
    assert {"track.nc", "result.npz"} <= set(m["files"]) and len(m["per_window"]) == 3
    # the job's numbers against the library called directly on the log's windows
    back = tf.read_swarm(path)
    parts = [back.window(j) for j in back.windows]
    first = np.concatenate([np.asarray(v)[-1:] for v in parts[0].values])
    p0 = torch.full((net.n,), float(first.mean()), dtype=torch.float64)
    tr = tf.track([w.observer() for w in parts], [w.y for w in parts], q=1e-3, sigma=0.01,
                  prior=p0, prior_std=0.5)
    res = np.load(out / "result.npz")
    assert np.array_equal(res["mean"], tr.mean.numpy()) and np.array_equal(res["std"], tr.std.numpy())
    assert m["q_used"] == 1e-3 and m["sigma_used"] == 0.01 and m["route"] == tr.route
    # each window's smoothed estimate is near its field (noise 0.01 psu, 3 of 16 robots read)
    assert m["residual_rms"] < 0.05
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(out / "track.nc") as ds:
        assert ds.sizes["window"] == 3 and ds["x"].attrs["units"] == "m"
    assert "3 windows" in (out / "torchfield.log").read_text()


def test_given_lam_sigma_prior_and_subset(capfd, tmp_path):
    out = tmp_path / "run"
    p = _run(capfd, [f"data={EXAMPLE}", f"hydra.run.dir={out}", "lam=1e-3", "noise.sigma=0.02",
                     "prior=zero", "data_read=3", "data_pick=random", "plot=false"], tmp_path)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert (m["lam_used"], m["lam_rule"], m["sigma"], m["sigma_rule"], m["prior"], m["k"]) == \
        (1e-3, None, 0.02, "given", "zero", 3)
    log = tf.read_swarm(EXAMPLE)
    pick = np.sort(np.random.default_rng(0).choice(log.accessible, 3, replace=False))
    assert list(np.load(out / "result.npz")["accessible"]) == list(pick)


@pytest.mark.slow  # two jobs, then the resumed sweep and collect
def test_sweep_over_lam_rules_resume_and_collect(capfd, tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", f"data={EXAMPLE}", "lam=gcv,evidence", "plot=false", f"hydra.sweep.dir={sweep}"]
    p = _run(capfd, args, tmp_path)
    assert p.returncode == 0, p.stderr
    lams = {json.loads((sweep / j / "metrics.json").read_text())["lam_rule"] for j in ("0", "1")}
    assert lams == {"gcv", "evidence"}
    p = _run(capfd, [*args, "resume=true"], tmp_path)
    assert p.returncode == 0 and "2 skipped" in p.stdout + p.stderr
    assert collect_mod.main([str(sweep), "--no-plot"]) == 0


def test_bad_path_and_bad_log_are_one_line(capfd, tmp_path):
    out = tmp_path / "run"
    p = _run(capfd, [f"data={tmp_path / 'nothing'}", f"hydra.run.dir={out}"], tmp_path)
    assert p.returncode == 1 and "no swarm log there" in p.stderr
    assert not out.exists()  # refused before Hydra made the folder
    bad = tmp_path / "log"
    shutil.copytree(EXAMPLE, bad)
    text = (bad / "links.csv").read_text().replace("r00,r09,0.15", "r00,r09,-0.15", 1)
    (bad / "links.csv").write_text(text)
    p = _run(capfd, [f"data={bad}", f"hydra.run.dir={out}"], tmp_path)
    assert p.returncode == 1
    line = [s for s in p.stderr.splitlines() if s.startswith("torchfield:")]
    assert len(line) == 1 and "links.csv line 2, column 'weight'" in line[0] and "negative" in line[0]
    assert not out.exists()  # the log is checked before Hydra makes the job's folder
    p = _run(capfd, [f"data={EXAMPLE}", "data_read=9", f"hydra.run.dir={out}"], tmp_path)
    assert p.returncode == 1 and "data_read=9: the log reads only 8 robots" in p.stderr
    assert torch.get_num_threads() >= 1
