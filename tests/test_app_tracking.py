"""``mode=tracking`` (experiment=tracking, tracking_salinity): small sizes, in process."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import python_m, run_in_process
from hydra import compose, initialize_config_dir

from torchfield.app.config import ConfigError, register, to_config
from torchfield.app.main import config_dir
from torchfield.app.tracking import drifting_fields, tracking_job

register()
SMALL = ["network.n=16", "sensors.count=4", "T=2.0", "rate=5.0", "tracking.windows=5", "plot=false"]


def _conf(overrides):
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3", job_name="test"):
        return to_config(compose(config_name="config", overrides=list(overrides)))


def test_tracking_job_metrics_and_track_nc(tmp_path):
    conf = _conf(["experiment=tracking", *SMALL, "tracking.drift=0.05"])
    m = tracking_job(conf, tmp_path)
    assert m["mode"] == "tracking" and m["windows"] == 5 and len(m["per_window"]) == 5
    for name in ("per_window", "filter", "smoother"):
        assert 0 <= m[f"{name}_coverage_95"] <= 1 and m[f"{name}_rmse"] > 0
    # the metrics are the truth against the track's own estimates
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(tmp_path / "track.nc") as ds:
        assert dict(ds.sizes)["window"] == 5
        err = ds["value_estimate"].values - ds["value_true"].values
        assert abs(float(np.sqrt((err ** 2).mean())) - m["smoother_rmse"]) < 1e-12
        np.testing.assert_allclose(ds["time"].values, 2.0 * np.arange(5))
    assert json.loads((tmp_path / "metrics.json").read_text())["route"] == m["route"]
    assert m["rmse"] == m["smoother_rmse"]


def test_the_bump_drifts_at_its_speed():
    conf = _conf(["experiment=tracking", *SMALL, "tracking.drift=0.1", "tracking.breathe=0"])
    from torchfield.app.build import build_network

    net = build_network(conf.network)
    X, *_ = drifting_fields(conf, net)
    pos = net.positions.double()
    cx = [(X[j] * pos[:, 0]).sum() / X[j].sum() for j in range(3)]
    assert float(cx[1] - cx[0]) > 0.03 and float(cx[2] - cx[1]) > 0.03  # moves east
    still = _conf(["experiment=tracking", *SMALL, "tracking.drift=0", "tracking.breathe=0"])
    Y, *_ = drifting_fields(still, net)
    assert float((Y[1] - Y[0]).abs().max()) == 0.0


def test_salinity_is_labelled_synthetic(tmp_path):
    pytest.importorskip("xarray")
    conf = _conf(["experiment=tracking_salinity", *SMALL, "tracking.q=1e-4", "tracking.F=1.0",
                  "tracking.prior_cov=false", "tracking.prior_std=0.3"])
    m = tracking_job(conf, tmp_path)
    assert "synthetic" in m["field_meta"]["synthetic_drift"] and m["q_used"] == 1e-4
    import xarray as xr

    with xr.open_dataset(tmp_path / "track.nc") as ds:
        assert "synthetic" in ds.attrs["synthetic_drift"]
        assert ds["salinity_estimate"].attrs["units"] == "1"


def test_tracking_config_errors():
    with pytest.raises(ConfigError, match="tracking.windows"):
        _conf(["experiment=tracking", "tracking.windows=0"])
    with pytest.raises(ConfigError, match="tracking.q"):
        _conf(["experiment=tracking", "tracking.q=-1"])
    with pytest.raises(ConfigError, match="noise.sigma > 0"):
        tracking_job(_conf(["experiment=tracking", *SMALL, "noise.sigma=0"]), "/tmp/unused-tracking")


def test_sweep_over_drift_and_q_resumes_and_collects(tmp_path, capfd):
    sweep = tmp_path / "sweep"
    args = ["-m", "experiment=tracking", *SMALL, "tracking.drift=0.01,0.08", "tracking.q=1e-3",
            "tracking.F=1.0", f"hydra.sweep.dir={sweep}", "resume=true"]
    r = run_in_process(capfd, python_m("torchfield"), ["torchfield", *args], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    metrics = sorted(sweep.glob("*/metrics.json"))
    assert len(metrics) == 2
    first = [json.loads(p.read_text())["run_id"] for p in metrics]
    r = run_in_process(capfd, python_m("torchfield"), ["torchfield", *args], cwd=tmp_path)
    assert r.returncode == 0 and "skipped" in (r.stdout + r.stderr)
    assert [json.loads(p.read_text())["run_id"] for p in metrics] == first  # not rerun
    from torchfield.app.collect import collect

    res = collect(sweep, plot=False)
    assert res["counts"]["finished"] == 2
    drifts = sorted(json.loads(p.read_text())["drift"] for p in metrics)
    assert drifts == [0.01, 0.08]
