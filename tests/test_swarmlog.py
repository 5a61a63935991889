"""Swarm logs (SPEC §13): folders of CSV files and CF timeSeries NetCDF files, read, checked and
written back bit for bit; the observer of a log against one built by hand."""

import json
import math
import re
import shutil

import numpy as np
import pytest
import torch

import torchfield as tf
from torchfield.swarmlog import EXAMPLE, SwarmLogError, units


def _small(position_units="m", switching=False, windows=False, rate=5.0, jitter=False, seed=0):
    """A log of 12 robots on a 3 x 4 lattice (metres or degrees), 4 read, lossy samples."""
    rng = np.random.default_rng(seed)
    net = tf.grid(3, 4)
    pos = net.positions.numpy() * 100.0
    if position_units == "degrees":
        pos = np.stack([43.1 + pos[:, 1] / 111_000, 5.9 + pos[:, 0] / 81_000], 1)
    links = net.edges.numpy()
    w = 0.1 + 0.1 * rng.random(len(links))
    acc = [0, 5, 7, 11]
    times, values, wins = [], [], []
    for a in acc:
        m = np.flatnonzero(rng.random(61) > 0.1)
        t = m / rate
        if jitter:
            t = t + rng.uniform(0, 0.3 / rate, t.size)
        times.append(t)
        values.append(rng.normal(size=t.size))
        wins.append((m >= 30).astype(np.int64))
    kw = {}
    if switching:
        kw["t_on"] = np.where(np.arange(len(links)) % 3 == 0, 2.5, 0.0)
        kw["t_off"] = np.where(np.arange(len(links)) % 5 == 0, 7.0, np.inf)
    return tf.SwarmLog.from_arrays(pos, links, times, values, weights=w, accessible=acc,
                                   position_units=position_units, quantity="salinity", units="psu",
                                   rate=rate, provenance="test", windows=wins if windows else None,
                                   meta={"cruise": "X1"}, **kw)


def _same(a: tf.SwarmLog, b: tf.SwarmLog):
    assert list(a.robots) == list(b.robots)
    for name in ("coords", "accessible", "links", "weights", "sample_robot", "sample_time",
                 "sample_value"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    for name in ("t_on", "t_off", "sample_window"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None) and (x is None or np.array_equal(x, y)), name
    assert (a.quantity, a.units, a.rate, a.provenance, a.meta, a.position_units) == \
        (b.quantity, b.units, b.rate, b.provenance, b.meta, b.position_units)


# ------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("form", ["folder", "swarm.nc"])
@pytest.mark.parametrize("kind", ["m", "degrees", "switching", "windows"])
def test_round_trip_is_bit_identical(tmp_path, form, kind):
    log = _small("degrees" if kind == "degrees" else "m", switching=kind == "switching",
                 windows=kind == "windows")
    back = tf.read_swarm(log.write(tmp_path / form))
    _same(log, back)
    one, two = (log.window(1), back.window(1)) if kind == "windows" else (log, back)
    r1 = tf.reconstruct(one.observer(), one.y, lam=1e-3)
    r2 = tf.reconstruct(two.observer(), two.y, lam=1e-3)
    assert torch.equal(r1.x0, r2.x0)


def test_irregular_times_round_trip_and_model(tmp_path):
    log = _small(jitter=True)
    assert log.model() == ("times", None)  # jittered times lie on no grid
    back = tf.read_swarm(log.write(tmp_path / "j.nc"))
    _same(log, back)
    for a, b in zip(log.times, back.times):
        assert np.array_equal(a, b)
    obs = log.observer()
    assert obs.M + 1 == log.y.shape[0] == len(np.unique(log.sample_time))
    r1 = tf.reconstruct(obs, log.y, lam=1e-3)
    r2 = tf.reconstruct(back.observer(), back.y, lam=1e-3)
    assert torch.equal(r1.x0, r2.x0)


def test_cf_file_opens_in_xarray_with_coordinates_and_units(tmp_path):
    xr = pytest.importorskip("xarray")
    path = _small().write(tmp_path / "log.nc")
    with xr.open_dataset(path) as ds:
        assert ds.attrs["Conventions"] == "CF-1.8" and ds.attrs["featureType"] == "timeSeries"
        assert {"x", "y", "time", "robot"} <= set(ds.coords)
        assert ds["x"].attrs["units"] == "m" and ds["time"].attrs["units"] == "s"
        assert ds["time"].dtype == np.float64  # seconds since t = 0, not decoded as dates
        assert ds["value"].attrs["units"] == "psu" and ds["value"].attrs["long_name"] == "salinity"
        assert ds["robot"].attrs["cf_role"] == "timeseries_id"
        assert ds["row_size"].attrs["sample_dimension"] == "obs"
        assert int(ds["row_size"].sum()) == ds.sizes["obs"]
        assert ds["link_weight"].attrs["units"] == "s-1"
    path = _small("degrees").write(tmp_path / "geo.nc")
    with xr.open_dataset(path) as ds:
        assert ds["lat"].attrs["units"] == "degrees_north" and ds["lon"].attrs["standard_name"] == "longitude"
        assert "equirectangular" in ds.attrs["projection"]


def test_csv_floats_are_written_in_round_trip_form(tmp_path):
    v = np.array([0.1, 1 / 3, 2.0 ** -40, 1e300, np.nextafter(1.0, 2.0)])
    log = tf.SwarmLog.from_arrays([[0, 0], [1, 0]], [[0, 1]], [np.arange(5.0)], [v], accessible=[0])
    back = tf.read_swarm(log.write(tmp_path / "f"))
    assert np.array_equal(back.sample_value, v)


# ------------------------------------------------------------------------ the observer
def test_uniform_grid_log_equals_observer_built_by_hand():
    log = tf.read_swarm(EXAMPLE)
    assert log.model() == ("grid", 5.0)
    acc = log.accessible
    y = np.full((151, len(acc)), np.nan)
    for c, (t, v) in enumerate(zip(log.times, log.values)):
        y[np.rint(t * 5.0).astype(int), c] = v
    pos = log.positions
    net = tf.from_edges(log.links, log.n, log.weights, positions=pos)
    obs = tf.Observer(net, acc, T=30.0, rate=5.0)
    y = torch.tensor(y)
    assert torch.isnan(y).any() and torch.equal(torch.isnan(log.y), torch.isnan(y))
    assert torch.equal(log.y.nan_to_num(), y.nan_to_num())
    mine, hand = log.observer(), obs
    for lam in (1e-4, "gcv"):
        a = tf.reconstruct(mine, log.y, lam=lam, prior="consensus")
        b = tf.reconstruct(hand, y, lam=lam, prior="consensus")
        assert torch.equal(a.x0, b.x0)
    pa = tf.posterior(mine, log.y, lam=1e-3, sigma=0.01, prior="consensus")
    pb = tf.posterior(hand, y, lam=1e-3, sigma=0.01, prior="consensus")
    assert torch.equal(pa.std, pb.std)
    # the example is synthetic with its truth stored: the estimate is close to it
    truth = torch.tensor(log.meta["truth_degC"])
    rec = tf.reconstruct(mine, log.y, lam="gcv", prior="consensus")
    assert float((rec.x0 - truth).norm() / truth.norm()) < 0.01


def test_schedule_from_t_on_t_off_equals_switching_by_hand():
    log = _small(switching=True)
    sched = log.network
    assert isinstance(sched, tf.Schedule) and sched.times == (0.0, 2.5, 7.0)
    E = len(log.links)
    mid = [e for e in range(E) if e % 5 != 0]
    nets = [tf.from_edges(log.links[idx], log.n, log.weights[idx], positions=log.positions)
            for idx in ([e for e in range(E) if e % 3 != 0], list(range(E)), mid)]
    hand = tf.switching(nets, [0.0, 2.5, 7.0])
    x0 = torch.randn(log.n, dtype=torch.float64)
    a = log.observer().observe(x0)
    b = tf.Observer(hand, log.accessible, T=12.0, rate=5.0).observe(x0)
    assert torch.equal(a, b)


def test_links_that_come_and_go_read_at_irregular_times():
    log = _small(switching=True, jitter=True)
    assert isinstance(log.network, tf.Schedule)
    obs = log.observer()
    assert obs.sampling.irregular and obs.plan.propagator.startswith("switching/")
    hand = tf.Observer(log.network, log.accessible, times=log.times)
    x0 = torch.randn(log.n, dtype=torch.float64)
    torch.testing.assert_close(obs.observe(x0), hand.observe(x0), equal_nan=True, rtol=0, atol=0)
    rec = tf.reconstruct(obs, log.y, lam=1e-3)
    ref = tf.reconstruct(hand, log.y, lam=1e-3)
    assert torch.equal(rec.x0, ref.x0) and bool(rec.converged)


def test_degrees_to_metres_against_haversine():
    rng = np.random.default_rng(3)
    for lat0 in (0.0, 43.0, -65.0):
        lat = lat0 + rng.uniform(-0.01, 0.01, 30)   # about 2 km across
        lon = 179.995 + rng.uniform(-0.01, 0.01, 30)  # across the antimeridian too
        lon = (lon + 180) % 360 - 180
        xy, origin = units.equirectangular(lat, lon)
        i, j = np.triu_indices(30, 1)
        d = np.hypot(*(xy[i] - xy[j]).T)
        ref = units.haversine(lat[i], lon[i], lat[j], lon[j])
        # the method's own error, |dlat| tan|lat0| with dlat the half-extent (0.01 degrees)
        bound = math.radians(0.01) * math.tan(math.radians(abs(lat0))) + 1e-6
        np.testing.assert_allclose(d, ref, rtol=bound)
        assert np.abs(d / ref - 1).max() < 4e-4
        assert abs(origin[0] - lat.mean()) < 1e-12


def test_window_and_select():
    log = _small(windows=True)
    with pytest.raises(ValueError, match="2 windows"):
        _ = log.y
    w1 = log.window(1)
    assert w1.sample_window is None and (w1.sample_time > 0).all()
    sub = _small().select([0, 7])
    assert list(sub.accessible) == [0, 7] and sub.y.shape[1] == 2
    with pytest.raises(ValueError, match="not an accessible robot"):
        _small().select([1])


# ------------------------------------------------------------------------ bad input
@pytest.fixture
def folder(tmp_path):
    out = tmp_path / "log"
    shutil.copytree(EXAMPLE, out)
    return out


def _edit(folder, name, old, new, count=1):
    p = folder / name
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, count))


def _line(folder, name, i, new):
    p = folder / name
    lines = p.read_text().splitlines()
    lines[i - 1] = new(lines[i - 1]) if callable(new) else new
    p.write_text("\n".join(lines) + "\n")


def _fails(folder, pattern):
    with pytest.raises(SwarmLogError) as e:
        tf.read_swarm(folder)
    msg = str(e.value)
    assert "\n" not in msg
    assert re.search(pattern, msg), msg
    return msg


def test_bad_misspelt_column(folder):
    _edit(folder, "samples.csv", "time,robot,value", "time,robot,valeu")
    _fails(folder, r"samples\.csv: unknown column 'valeu'.*did you mean 'value'")


def test_bad_missing_column(folder):
    p = folder / "links.csv"
    p.write_text("\n".join(",".join(r.split(",")[:2]) for r in p.read_text().splitlines()) + "\n")
    _fails(folder, r"links\.csv: missing column 'weight'")


def test_bad_duplicate_robot_id(folder):
    _line(folder, "robots.csv", 4, lambda s: "r00" + s[3:])
    _fails(folder, r"robots\.csv line 4, column 'robot': duplicate robot id 'r00' \(also on line 2\)")


def test_bad_link_to_unknown_robot(folder):
    _line(folder, "links.csv", 5, "r00,r99,0.15")
    _fails(folder, r"links\.csv line 5, column 'b': unknown robot 'r99'")


@pytest.mark.parametrize("w, what", [("-0.15", "negative"), ("inf", "not finite"), ("nan", "NaN"),
                                     ("fast", "not a number")])
def test_bad_weight(folder, w, what):
    _line(folder, "links.csv", 3, lambda s: s.rsplit(",", 1)[0] + "," + w)
    _fails(folder, rf"links\.csv line 3, column 'weight': .*{what}")


def test_bad_time_before_zero(folder):
    _line(folder, "samples.csv", 2, lambda s: "-0.2," + s.split(",", 1)[1])
    _fails(folder, r"samples\.csv line 2, column 'time': time -0.2 s is before 0")


def test_bad_times_not_sorted_per_robot(folder):
    p = folder / "samples.csv"
    lines = p.read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]  # two samples of robot r00
    p.write_text("\n".join(lines) + "\n")
    _fails(folder, r"samples\.csv line 4, column 'time': .*comes before .*line 3")


def test_bad_nan_value(folder):
    _line(folder, "samples.csv", 6, lambda s: s.rsplit(",", 1)[0] + ",")
    _fails(folder, r"samples\.csv line 6, column 'value': missing or NaN value.*row left out")


def test_bad_unknown_units(folder):
    meta = json.loads((folder / "swarm.json").read_text())
    meta["position_units"] = "feet"
    (folder / "swarm.json").write_text(json.dumps(meta))
    _fails(folder, r"swarm\.json, key 'position_units': position units 'feet' are not known")
    meta["position_units"], meta["weight_units"] = "m", "1/min"
    (folder / "swarm.json").write_text(json.dumps(meta))
    _fails(folder, r"swarm\.json, key 'weight_units': .*'1/min' are not known")


def test_bad_lat_lon_mixed_with_x_y(folder):
    _line(folder, "robots.csv", 1, "robot,x,lat,accessible")
    _fails(folder, r"robots\.csv: positions mix x/y \(metres\) with lat/lon \(degrees\)")


def test_bad_accessible_robot_without_sample(folder):
    p = folder / "samples.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join([lines[0]] + [s for s in lines[1:] if ",r00," not in s]) + "\n")
    _fails(folder, r"robots\.csv line 2, column 'accessible': robot 'r00' is accessible but has no sample")


def test_bad_input_in_netcdf_names_variable_and_entry(tmp_path):
    xr = pytest.importorskip("xarray")
    path = _small().write(tmp_path / "a.nc")
    with xr.open_dataset(path, decode_timedelta=False) as ds:
        ds = ds.load()
    ds["link_weight"].values[3] = -1.0
    ds.to_netcdf(tmp_path / "b.nc")
    with pytest.raises(SwarmLogError, match=r"b\.nc link entry 3, column 'link_weight': weight -1 is negative"):
        tf.read_swarm(tmp_path / "b.nc")


def test_bad_arrays_name_the_argument():
    with pytest.raises(SwarmLogError, match=r"links entry 0: robot index 5 is not in 0\.\.1"):
        tf.SwarmLog.from_arrays([[0, 0], [1, 0]], [[0, 5]], [[0.0, 1.0]], [[1.0, 2.0]], accessible=[0])
    with pytest.raises(SwarmLogError, match=r"samples entry 1, column 'time'.*repeats"):
        tf.SwarmLog.from_arrays([[0, 0], [1, 0]], [[0, 1]], [[1.0, 1.0]], [[1.0, 2.0]], accessible=[0])


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(FileNotFoundError):
        tf.read_swarm(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SwarmLogError, match="robots.csv: missing"):
        tf.read_swarm(tmp_path / "empty")
    shutil.copytree(EXAMPLE, tmp_path / "log")
    with pytest.raises(SwarmLogError, match="give the folder of a CSV file"):
        tf.read_swarm(tmp_path / "log" / "samples.csv")
    (tmp_path / "x.nc").write_text("not netcdf")
    with pytest.raises(SwarmLogError, match=r"x\.nc: cannot be opened as NetCDF"):
        tf.read_swarm(tmp_path / "x.nc")


# ------------------------------------------------------------------------ results with units
def test_estimate_netcdf_carries_units_and_coordinates(tmp_path):
    xr = pytest.importorskip("xarray")
    log = tf.read_swarm(EXAMPLE)
    obs = log.observer()
    rec = tf.reconstruct(obs, log.y, lam=1e-3, prior="consensus")
    post = tf.posterior(obs, log.y, lam=1e-3, sigma=0.01, prior="consensus")
    path = log.write_estimate(tmp_path / "estimate.nc", rec, post)
    with xr.open_dataset(path) as ds:
        assert ds["x"].attrs["units"] == "m" and "unit square" not in ds["x"].attrs["long_name"]
        est = ds["water_temperature_estimate"]
        assert est.attrs["units"] == "degC" and ds["water_temperature_std"].attrs["units"] == "degC"
        assert np.array_equal(est.values[0], rec.x0.numpy())
        assert list(ds["robot_id"].values[:2]) == ["r00", "r01"]
        assert ds.attrs["quantity"] == "water temperature" and ds.attrs["sample_model"] == "grid"
    geo = _small("degrees")
    r = tf.reconstruct(geo.observer(), geo.y, lam=1e-3)
    ds = geo.to_xarray(r)
    assert ds["lat"].attrs["units"] == "degrees_north" and np.array_equal(ds["lat"].values, geo.coords[:, 0])
    assert ds["x"].attrs["units"] == "m" and "equirectangular" in ds.attrs["projection"]


def test_to_xarray_position_labels():
    pytest.importorskip("xarray")
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(4), T=2.0, rate=5.0)
    ds = tf.to_xarray(torch.zeros(16), obs)
    assert ds["x"].attrs["units"] == "1" and "unit square" in ds["x"].attrs["long_name"]
    big = tf.from_edges(net.edges, 16, positions=net.positions * 300.0)
    ds = tf.to_xarray(torch.zeros(16), big)  # metres not said: no units claimed, no unit square
    assert "units" not in ds["x"].attrs and "unit square" not in ds["x"].attrs["long_name"]
    ds = tf.to_xarray(torch.zeros(16), big, position_units="m")
    assert ds["y"].attrs["units"] == "m"


@pytest.mark.parametrize("ids, match", [(["a", "b", "a"], "duplicate robot id 'a'"),
                                        (["a", " b", "c"], "would not read back"),
                                        (["a", "NA", "c"], "would not read back"),
                                        (["a", "", "c"], "empty robot id")])
def test_from_arrays_checks_robot_ids_as_a_file_is(ids, match):
    with pytest.raises(tf.SwarmLogError, match=match):
        tf.SwarmLog.from_arrays([[0, 0], [1, 0], [2, 0]], [[0, 1], [1, 2]], [[0.0, 1.0]], [[1.0, 2.0]],
                                accessible=[0], robots=ids)
