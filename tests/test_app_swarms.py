"""The app's lossy links and moving robots (``loss``, ``loss_burst``, the ``motion`` group)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import torchfield as tf
from torchfield.app import collect as collect_mod
from torchfield.app.config import ConfigError, register, to_config
from torchfield.app.main import config_dir
from torchfield.app.run import run_job
from torchfield.sampling import lossy_channel

CONF = config_dir()
register()
SMALL = ["network.n=16", "T=5", "plot=false", "sensors=count", "sensors.count=4", "exact_max_n=0"]


def _conf(overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3", job_name="test"):
        return to_config(compose(config_name="config", overrides=list(overrides)))


def test_loss_drops_the_stated_samples_and_reconstructs_from_the_rest(tmp_path):
    m = run_job(_conf([*SMALL, "loss=0.3", "loss_burst=3", "seed=4", "lam=1e-4"]), tmp_path)
    z = np.load(tmp_path / "result.npz")
    y = z["y_obs"]
    mask = lossy_channel(50, 4, 0.3, 3.0, seed=[4, 1]).numpy()
    assert np.array_equal(np.isnan(y), ~mask)  # exactly the channel's lost samples
    assert m["received_fraction"] == pytest.approx(mask.mean())
    assert (m["loss"], m["loss_burst"], m["switches"]) == (0.3, 3.0, 0)
    # the estimate is the library's masked minimiser of the same data
    net = tf.grid(4)
    obs = tf.Observer(net, z["accessible"].tolist(), T=5.0, rate=10.0)
    ref = tf.reconstruct(obs, torch.tensor(y), lam=1e-4, method="direct")
    np.testing.assert_allclose(z["x_hat"], ref.x0.numpy(), rtol=1e-8, atol=1e-10)
    assert m["converged"] is True


def test_random_waypoint_motion_links_by_proximity(tmp_path):
    m = run_job(_conf([*SMALL, "motion=random_waypoint", "motion.speed=0.05", "lam=1e-4",
                       "plot=true"]), tmp_path)
    assert {"field.png", "tracks.png"} <= set(m["files"])
    assert (tmp_path / "tracks.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    net = tf.grid(4)
    tracks = tf.random_waypoint(16, 0.05, 5.0, seed=0, start=net.positions)
    e = net.edges
    radius = float((net.positions[e[:, 0]] - net.positions[e[:, 1]]).norm(dim=-1).max()) * (1 + 1e-9)
    sched = tf.proximity_schedule(tracks, radius)
    assert m["switches"] == sched.switches > 0
    assert (m["motion"], m["speed"]) == ("random_waypoint", 0.05)
    assert m["propagator"].startswith("switching/")
    z = np.load(tmp_path / "result.npz")
    obs = tf.Observer(sched, z["accessible"].tolist(), T=5.0, rate=10.0)
    np.testing.assert_allclose(z["y_obs"], obs.observe(torch.tensor(z["x_true"])).numpy(), atol=1e-12)


def test_placed_sensors_are_chosen_for_the_moving_lossy_swarm(tmp_path):
    """sensors=placed with motion and loss places on the schedule's expected Gramian."""
    base = [o for o in SMALL if not o.startswith("sensors")]
    m = run_job(_conf([*base, "sensors=placed", "sensors.ratio=0.25", "motion=random_waypoint",
                       "motion.speed=0.05", "loss=0.2", "lam=1e-4"]), tmp_path)
    z = np.load(tmp_path / "result.npz")
    net = tf.grid(4)
    tracks = tf.random_waypoint(16, 0.05, 5.0, seed=0, start=net.positions)
    e = net.edges
    radius = float((net.positions[e[:, 0]] - net.positions[e[:, 1]]).norm(dim=-1).max()) * (1 + 1e-9)
    sched = tf.proximity_schedule(tracks, radius)
    want = tf.place_sensors(sched, 4, T=5.0, rate=10.0, lam=1e-4, loss=0.2)
    assert z["accessible"].tolist() == want.accessible.tolist()
    assert want.accessible.tolist() != tf.place_sensors(net, 4, T=5.0, rate=10.0,
                                                        lam=1e-4).accessible.tolist()
    assert m["switches"] > 0 and m["converged"] is True


@pytest.mark.parametrize("overrides, match", [
    (["loss=1.0"], "loss=1.0"),
    (["loss=-0.1"], "loss=-0.1"),
    (["loss_burst=0.5"], "loss_burst"),
    (["motion=random_waypoint", "motion.speed=0"], "motion.speed"),
    (["motion=random_waypoint", "motion.radius=-1"], "motion.radius"),
    (["motion=random_waypoint", "sensors=placed", "sensors.criterion=trace"], "criterion=trace"),
    (["loss=0.2", "sensors=placed", "sensors.criterion=trace"], "criterion=trace"),
])
def test_bad_loss_and_motion_configs_are_refused_by_name(overrides, match):
    with pytest.raises(ConfigError, match=match):
        _conf(overrides)


def test_a_sweep_over_loss_and_motion_resumes_and_collects(tmp_path):
    sweep = tmp_path / "sweep"
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    args = [sys.executable, "-m", "torchfield", "-m", *SMALL, "loss=0,0.3",
            "motion=random_waypoint", "motion.speed=0.02,0.05", "lam=1e-4", f"hydra.sweep.dir={sweep}"]
    p = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = collect_mod.collect(sweep, plot=False)
    assert res["counts"]["finished"] == 4
    rows = {(j.metrics["loss"], j.metrics["speed"]): j.metrics for j in res["jobs"]}
    assert rows[0.0, 0.02]["received_fraction"] == 1.0
    assert rows[0.3, 0.05]["received_fraction"] < 0.8
    assert 0 < rows[0.0, 0.02]["switches"] < rows[0.0, 0.05]["switches"]  # faster: more switches
    ids = {j.path.name: j.metrics["run_id"] for j in res["jobs"]}
    p = subprocess.run([*args, "resume=true"], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    again = {j.path.name: j.metrics["run_id"] for j in collect_mod.collect(sweep, plot=False)["jobs"]}
    assert again == ids  # every job was finished: none reran
    assert json.loads((sweep / "0" / "metrics.json").read_text())["status"] == "finished"


def test_salinity_with_motion_writes_its_netcdf(tmp_path):
    pytest.importorskip("netCDF4")
    m = run_job(_conf([*SMALL, "field=salinity", "motion=random_waypoint", "motion.speed=0.05",
                       "lam=1e-4"]), tmp_path)
    assert "estimate.nc" in m["files"] and (tmp_path / "estimate.nc").stat().st_size > 0
