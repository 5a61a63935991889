"""to_xarray and write_netcdf: layout, CF attributes, and a write -> open round trip."""

import os

import numpy as np
import pytest
import torch

import torchfield as tf

xr = pytest.importorskip("xarray")
from torchfield.export import to_xarray, write_netcdf


@pytest.fixture(scope="module")
def salinity_run():
    net = tf.grid(6)
    obs = tf.Observer(net, net.first(11), T=10.0, rate=10.0)
    fld = tf.salinity("natl_subtropical", depth=25)
    x = fld.at(net.positions)
    y = obs.observe(x, noise=0.01, generator=torch.Generator().manual_seed(0))
    rec = tf.reconstruct(obs, y, lam=1e-4, prior="consensus")
    post = tf.posterior(obs, y, 1e-4, 0.01, prior="consensus")
    return net, obs, fld, x, rec, post


def test_layout_and_coordinates(salinity_run):
    net, obs, fld, x, rec, post = salinity_run
    ds = to_xarray(rec, obs, posterior=post, field=fld)
    assert dict(ds.sizes) == {"field": 1, "robot": 36}
    for v in ("salinity_estimate", "salinity_true", "salinity_std"):
        assert ds[v].dims == ("field", "robot")
    np.testing.assert_allclose(ds["salinity_estimate"].values[0], rec.x0.numpy())
    np.testing.assert_allclose(ds["salinity_true"].values[0], x.numpy())
    np.testing.assert_allclose(ds["salinity_std"].values[0], post.std.numpy())
    assert ds["accessible"].values.tolist() == [1] * 11 + [0] * 25
    # SPEC §6: the unit square spans the first to the last cell centre
    lon0, lon1, lat0, lat1 = fld.extent
    pos = net.positions.numpy()
    np.testing.assert_allclose(ds["lat"].values, lat0 + pos[:, 1] * (lat1 - lat0))
    np.testing.assert_allclose(ds["lon"].values, lon0 + pos[:, 0] * (lon1 - lon0))
    assert float(ds["depth"]) == 25.0
    assert float(ds["lam"][0]) == pytest.approx(1e-4)
    assert float(ds["sigma"][0]) == pytest.approx(0.01)


def test_netcdf_round_trip(tmp_path, salinity_run):
    _, obs, fld, _, rec, post = salinity_run
    ident = {"run_id": "20260101-000000-1-abcdef01", "config_hash": "0123abcd",
             "overrides": ["field=salinity", "noise.sigma=0.01"]}
    path = write_netcdf(tmp_path / "out" / "estimate.nc", rec, obs, posterior=post, field=fld,
                        attrs=ident)
    ds = to_xarray(rec, obs, posterior=post, field=fld, attrs=ident)
    with xr.open_dataset(path) as back:
        back.load()
    for v in ds.variables:
        np.testing.assert_array_equal(back[v].values, ds[v].values, err_msg=v)
        for key, val in ds[v].attrs.items():
            np.testing.assert_array_equal(back[v].attrs[key], val, err_msg=f"{v}.{key}")
    for key, val in ds.attrs.items():
        assert back.attrs[key] == val or key == "history", key  # history: the time of writing
    # CF-1.8 essentials
    assert back.attrs["Conventions"] == "CF-1.8"
    assert back["lat"].attrs["units"] == "degrees_north"
    assert back["lon"].attrs["units"] == "degrees_east"
    for v in ("salinity_true", "salinity_estimate", "salinity_std"):
        assert back[v].attrs["units"] == "1" and back[v].attrs["long_name"]
        assert back[v].attrs["standard_name"].startswith("sea_water_practical_salinity")
        assert set(back[v].encoding["coordinates"].split()) >= {"lat", "lon"}
    assert back["salinity_std"].attrs["standard_name"].endswith("standard_error")
    assert back.attrs["run_id"] == ident["run_id"] and back.attrs["config_hash"] == "0123abcd"
    assert back.attrs["overrides"] == '["field=salinity", "noise.sigma=0.01"]'
    assert back.attrs["field_box"] == "natl_subtropical"
    # coordinates carry no fill value (CF: coordinates hold no missing data)
    assert "_FillValue" not in back["lat"].encoding
    assert not list(tmp_path.glob("out/.*.tmp"))


def test_batch_of_fields_and_plain_values(tmp_path):
    net = tf.chain(8)
    obs = tf.Observer(net, net.first(3), T=5.0, rate=10.0)
    x = torch.stack([tf.gaussian_field(net.positions), 2 * tf.gaussian_field(net.positions)])
    rec = tf.reconstruct(obs, obs.observe(x), lam=1e-6)
    ds = to_xarray(rec, obs, field=x)
    assert dict(ds.sizes) == {"field": 2, "robot": 8}
    assert "lat" not in ds.coords and "value_true" in ds and "salinity_true" not in ds
    np.testing.assert_allclose(ds["value_true"].values, x.numpy())
    path = write_netcdf(tmp_path / "e.nc", ds)
    with xr.open_dataset(path) as back:
        np.testing.assert_array_equal(back["value_estimate"].values, rec.x0.numpy())
        assert back.attrs["Conventions"] == "CF-1.8"


def test_app_style_field_object(tmp_path):
    """The app's Field (values at the robots, units, extent, meta) is taken as it is."""
    from types import SimpleNamespace

    net = tf.grid(4)
    obs = tf.Observer(net, net.first(5), T=5.0, rate=10.0)
    gf = tf.salinity()
    truth = SimpleNamespace(values=gf.at(net.positions), units="psu", extent=gf.extent, meta=gf.meta)
    rec = tf.reconstruct(obs, obs.observe(truth.values), lam=1e-6, prior="consensus")
    a = to_xarray(rec, obs, field=truth)
    b = to_xarray(rec, obs, field=gf)
    np.testing.assert_array_equal(a["lat"].values, b["lat"].values)
    np.testing.assert_array_equal(a["salinity_true"].values, b["salinity_true"].values)


def test_refusals():
    net = tf.grid(3)
    with pytest.raises(ValueError, match="N = 9"):
        to_xarray(torch.zeros(8), net)
    with pytest.raises(TypeError, match="Network or Observer"):
        to_xarray(torch.zeros(9), "grid")
    with pytest.raises(ValueError, match=r"out of range 0\.\.8"):
        to_xarray(torch.zeros(9), net, accessible=[9])
    mask = torch.zeros(9, dtype=torch.bool)
    mask[[4, 7]] = True  # a boolean mask names the robots it marks, not robots 0 and 1
    assert to_xarray(torch.zeros(9), net, accessible=mask)["accessible"].values.tolist() == \
        [0, 0, 0, 0, 1, 0, 0, 1, 0]
    with pytest.raises(TypeError, match="Posterior"):
        to_xarray(torch.zeros(9), net, posterior=torch.zeros(9))
    obs = tf.Observer([tf.grid(3), tf.chain(9)], [0, 1], T=2.0, rate=5.0)
    with pytest.raises(ValueError, match="batch"):
        to_xarray(torch.zeros(9), obs)


def test_salinity_script_netcdf(tmp_path):
    """scripts/salinity.py --netcdf: one field per noise level, NaN std where noise-free."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "salinity_script", Path(__file__).resolve().parent.parent / "scripts" / "salinity.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    path = script.write_estimate(tmp_path / "estimate.nc", size=16, noises=(0.0, 0.01), T=5.0)
    with xr.open_dataset(path) as ds:
        assert dict(ds.sizes) == {"field": 2, "robot": 16}
        assert ds["noise_psu"].values.tolist() == [0.0, 0.01]
        std = ds["salinity_std"].values
        assert np.isnan(std[0]).all() and (std[1] > 0).all()
        assert ds["accessible"].dims == ("robot",) and int(ds["accessible"].sum()) == 5
        assert ds.attrs["Conventions"] == "CF-1.8" and ds.attrs["prior"] == "consensus"
        assert ds["salinity_true"].attrs["units"] == "1"
        np.testing.assert_array_equal(ds["salinity_true"].values[0], ds["salinity_true"].values[1])


def test_variables_holding_nan_declare_it_as_their_fill_value(tmp_path):
    """CF: a data variable with missing values declares _FillValue = NaN (read back as the
    attribute by netCDF4 itself); variables without NaN and coordinates declare none."""
    netCDF4 = pytest.importorskip("netCDF4")
    net = tf.chain(6)
    obs = tf.Observer(net, net.first(2), T=2.0, rate=5.0)
    x = tf.gaussian_field(net.positions)
    ds = to_xarray(tf.reconstruct(obs, obs.observe(x), lam=1e-6), obs, field=x)
    ds["value_true"][0, 3] = np.nan  # a robot whose true value is unknown
    path = write_netcdf(tmp_path / "e.nc", ds)
    with netCDF4.Dataset(path) as nc:
        v = nc.variables["value_true"]
        assert "_FillValue" in v.ncattrs() and np.isnan(v.getncattr("_FillValue"))
        assert "_FillValue" not in nc.variables["value_estimate"].ncattrs()
    with xr.open_dataset(path) as back:
        assert np.isnan(back["value_true"].encoding["_FillValue"])
        assert np.isnan(back["value_true"].values[0, 3])
        np.testing.assert_array_equal(back["value_true"].values[0, :3], x.numpy()[:3])


def test_an_unwritable_folder_is_named_not_the_temporary_file(tmp_path, monkeypatch):
    """netCDF4 reports the temporary name it was writing; the error names the user's path."""
    net = tf.chain(4)
    ds = to_xarray(torch.zeros(4), net)

    def refuse(self, target, *a, **k):  # what netCDF4 raises in a folder it cannot write
        raise PermissionError(13, "Permission denied", str(target))

    monkeypatch.setattr(xr.Dataset, "to_netcdf", refuse)
    target = tmp_path / "ro" / "estimate.nc"
    with pytest.raises(PermissionError, match="cannot write .*estimate.nc: permission denied") as e:
        write_netcdf(target, ds)
    assert ".tmp" not in str(e.value) and e.value.filename == str(target)
    assert not list((tmp_path / "ro").iterdir())


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root writes into read-only folders")
def test_a_read_only_folder_is_named(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(PermissionError, match="cannot write .*estimate.nc"):
            write_netcdf(folder / "estimate.nc", to_xarray(torch.zeros(4), tf.chain(4)))
    finally:
        folder.chmod(0o755)


def test_a_folder_as_the_target_is_refused(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a folder"):
        write_netcdf(tmp_path, to_xarray(torch.zeros(4), tf.chain(4)))
