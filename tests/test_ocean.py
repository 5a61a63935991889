"""Shipped salinity extracts, the NetCDF reader (and the traps it refuses), the salinity
reconstruction. Only the NetCDF tests need xarray; the others run without it."""

import csv
import json
import math
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import torch

from torchfield.ocean import open_netcdf, salinity, salinity_boxes, salinity_study

DATA = Path(str(resources.files("torchfield") / "data" / "salinity"))
LAYERS = {0: "woa13_0m", 20: "levitus82_20m", 30: "levitus82_30m"}
BOXES = ("natl_subtropical", "natl_front", "satl_gyre")


def read_csv(box, depth):
    """Independent parse of a shipped CSV: (lat, lon, values (ny, nx) as float32 -> float64)."""
    with open(DATA / f"{box}_{LAYERS[depth]}.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    lat = sorted({float(r["lat"]) for r in rows})
    lon = sorted({float(r["lon"]) for r in rows})
    v = np.full((len(lat), len(lon)), np.inf)
    for r in rows:
        # The CSV holds float32 values in shortest round-trip form: parse as float32.
        v[lat.index(float(r["lat"])), lon.index(float(r["lon"]))] = np.float32(r["salinity_psu"])
    assert np.isfinite(v).all(), "CSV does not fill its grid"
    return np.array(lat), np.array(lon), v


def test_boxes_listed():
    boxes = salinity_boxes()
    assert sorted(boxes) == sorted(BOXES)
    assert boxes["natl_subtropical"]["shape"] == (30, 30)
    assert boxes["natl_subtropical"]["lat_range"] == (10.5, 39.5)
    assert boxes["natl_subtropical"]["depths"] == (0.0, 20.0, 25.0, 30.0)


def test_package_ships_provenance_and_manifest():
    assert "Levitus" in (DATA / "PROVENANCE.md").read_text()
    man = json.loads((DATA / "manifest.json").read_text())
    for entry in man["shared"]:
        assert (DATA / entry["file"]).exists() and (DATA / entry["npz"]).exists()


@pytest.mark.parametrize("box", BOXES)
@pytest.mark.parametrize("depth", [0, 20, 30])
def test_loader_returns_shipped_values_exactly(box, depth):
    lat, lon, v = read_csv(box, depth)
    f = salinity(box, depth)
    assert np.array_equal(f.lat.numpy(), lat) and np.array_equal(f.lon.numpy(), lon)
    assert np.array_equal(f.values.numpy(), v)
    assert f.units == "psu" and f.meta["depth_m"] == depth and f.meta["box"] == box
    assert ("World Ocean Atlas 2013" if depth == 0 else "Levitus (1982)") in f.meta["product"]
    assert ("Zweng" if depth == 0 else "Levitus, S., 1982") in f.meta["citation"]


@pytest.mark.parametrize("box", BOXES)
def test_depth_25_is_mean_of_20_and_30(box):
    _, _, v20 = read_csv(box, 20)
    _, _, v30 = read_csv(box, 30)
    f = salinity(box, 25)
    assert np.array_equal(f.values.numpy(), (v20 + v30) / 2)
    assert f.meta["depth_m"] == 25.0
    assert "20 m and 30 m" in f.meta["interpolation"] and "Levitus" in f.meta["interpolation"]


def test_salinity_errors():
    with pytest.raises(ValueError, match="unknown salinity box"):
        salinity("pacific")
    with pytest.raises(ValueError, match="not shipped"):
        salinity(depth=50)


@pytest.mark.parametrize("depth,exc", [("25", TypeError), (True, TypeError), (None, TypeError),
                                       (math.nan, ValueError)])
def test_salinity_and_open_netcdf_refuse_the_same_depths(woa_file, depth, exc):
    """A depth is a number of metres in both loaders: the string '25' is refused by both (it
    once loaded the shipped 25 m field), by the same words."""
    path, *_ = woa_file
    with pytest.raises(exc, match="depth must be a") as a:
        salinity("natl_subtropical", depth)
    if depth is None:  # None means "no depth axis" for a file, and has no shipped meaning
        return
    with pytest.raises(exc, match="depth must be a") as b:
        open_netcdf(path, depth=depth)
    assert str(a.value).split(",")[0] == str(b.value).split(",")[0]


@pytest.mark.parametrize("bbox,exc,words", [
    ((10, 20, -60), ValueError, r"bbox must be 4 numbers \(lat_min, lat_max, lon_min, lon_max\).*got 3"),
    ((10, 20, -60, -30, 5), ValueError, "got 5 value"),
    ("10,20,-60,-30", TypeError, "bbox must be 4 numbers"),
    (10, TypeError, "bbox must be 4 numbers"),
    ((10, 20, "w", -30), TypeError, "lon_min is 'w'"),
    ((10, math.inf, -60, -30), ValueError, "lat_max is inf, not finite"),
])
def test_a_malformed_bbox_is_named(woa_file, bbox, exc, words):
    path, *_ = woa_file
    with pytest.raises(exc, match=words):
        open_netcdf(path, bbox=bbox)


# ----------------------------------------------------------------------------- NetCDF

LEVELS = np.array([0.0, 10.0, 20.0, 30.0, 50.0])


@pytest.fixture
def xr():
    return pytest.importorskip("xarray")


def _xarray():
    return pytest.importorskip("xarray")


def write_woa(path, lat, lon360, data, fill=-99.0, attrs=None):
    """A small file in WOA13's layout: s_an(time, depth, lat, lon), 0..360 longitudes."""
    xr = _xarray()
    ds = xr.Dataset(
        {"s_an": (("time", "depth", "lat", "lon"), data[None].astype(np.float32),
                  {"units": "1", "long_name": "Objectively analyzed mean fields for salinity", **(attrs or {})})},
        coords={"time": ("time", [6.0], {"units": "months since 1955-01-01 00:00:00", "calendar": "360_day"}),
                "depth": ("depth", LEVELS, {"units": "meters", "positive": "down"}),
                "lat": ("lat", lat, {"units": "degrees_north"}),
                "lon": ("lon", lon360, {"units": "degrees_east"})},
        attrs={"title": "test file in World Ocean Atlas layout"})
    ds.to_netcdf(path, encoding={"s_an": {"_FillValue": None if fill is None else np.float32(fill)}})


@pytest.fixture
def woa_file(tmp_path, xr):
    """natl_subtropical's shipped 20 m / 30 m values at those levels, other levels synthetic,
    inside a wider grid in 0..360 longitudes (its box lies at 300.5..329.5 E)."""
    f20, f30 = salinity("natl_subtropical", 20), salinity("natl_subtropical", 30)
    lat = np.arange(5.5, 45.0, 1.0)
    lon360 = np.arange(280.5, 340.0, 1.0)
    ia = np.searchsorted(lat, f20.lat.numpy())
    io = np.searchsorted(lon360, f20.lon.numpy() + 360)
    rng = np.random.default_rng(0)
    data = 35 + rng.random((len(LEVELS), lat.size, lon360.size))
    data[2][np.ix_(ia, io)] = f20.values.numpy()
    data[3][np.ix_(ia, io)] = f30.values.numpy()
    data[:, 0, 0] = np.nan   # a land cell, written as the fill value
    path = tmp_path / "woa13_test_s00_01.nc"
    write_woa(path, lat, lon360, data)
    return path, data, lat, lon360


def test_netcdf_reads_back_the_shipped_field(woa_file):
    path, *_ = woa_file
    box = salinity_boxes()["natl_subtropical"]
    bbox = (*box["lat_range"], *box["lon_range"])
    for depth in (20, 25, 30):
        ref = salinity("natl_subtropical", depth)
        got = open_netcdf(path, depth=depth, bbox=bbox)
        assert torch.equal(got.lat, ref.lat) and torch.equal(got.lon, ref.lon)
        assert torch.equal(got.values, ref.values)
        assert got.units == "psu" and got.meta["file_units"] == "1"
    assert "interpolation" in open_netcdf(path, depth=25, bbox=bbox).meta


def test_netcdf_depth_between_levels_and_fill(woa_file, xr):
    path, data, lat, lon360 = woa_file
    # No bbox: the whole file, longitudes mapped to -180..180 and sorted.
    got = open_netcdf(path, depth=42.0)
    w = (42.0 - 30.0) / 20.0
    want = (1 - w) * data[3].astype(np.float32).astype(np.float64) + w * data[4].astype(np.float32).astype(np.float64)
    assert np.array_equal(got.lon.numpy(), lon360 - 360) and np.array_equal(got.lat.numpy(), lat)
    np.testing.assert_allclose(got.values.numpy(), want, rtol=0, atol=1e-12, equal_nan=True)
    assert torch.isnan(got.values[0, 0]) and got.meta["land_cells"] == 1
    assert got.meta["levels_used"] == [(30.0, 1 - w), (50.0, w)]
    # On disk the land cell really is the fill value, not a NaN.
    with xr.open_dataset(path, mask_and_scale=False, decode_times=False) as raw:
        assert float(raw["s_an"][0, 3, 0, 0]) == -99.0
    # The land cell is named by GriddedField.at, and filled on request.
    with pytest.raises(ValueError, match=r"\(5\.5N, -79\.5E\)"):
        got.at([[0.0, 0.0]])
    assert float(got.at([[0.0, 0.0]], land="nearest")[0]) in (got.values[0, 1].item(), got.values[1, 0].item())


def test_netcdf_box_across_greenwich(tmp_path, xr):
    lat = np.array([0.5, 1.5, 2.5])
    lon360 = np.concatenate([np.arange(0.5, 5.0), np.arange(355.5, 360.0)])  # 0.5..4.5, 355.5..359.5
    data = np.broadcast_to(lon360 % 360, (len(LEVELS), 3, lon360.size)).copy() + np.arange(3)[:, None]
    path = tmp_path / "greenwich.nc"
    write_woa(path, lat, lon360, data)
    got = open_netcdf(path, depth=0, bbox=(0, 3, -3, 3), plausible_range=None)  # values are longitudes
    assert got.lon.tolist() == [-2.5, -1.5, -0.5, 0.5, 1.5, 2.5]
    assert np.array_equal(got.values.numpy()[0], np.float32(got.lon.numpy() % 360))


def test_netcdf_errors(woa_file, monkeypatch):
    path, *_ = woa_file
    with pytest.raises(KeyError, match="'t_an' not in .*s_an"):
        open_netcdf(path, variable="t_an")
    with pytest.raises(ValueError, match="outside the file's depth levels 0..50"):
        open_netcdf(path, depth=75)
    with pytest.raises(ValueError, match="outside"):
        open_netcdf(path, depth=-1)
    with pytest.raises(ValueError, match="selects 0 latitude"):
        open_netcdf(path, bbox=(60, 70, -60, -30))
    with pytest.raises(ValueError, match="lat_min"):
        open_netcdf(path, bbox=(30, 10, -60, -30))
    with pytest.raises(FileNotFoundError):
        open_netcdf(path.with_name("missing.nc"))
    monkeypatch.setitem(sys.modules, "xarray", None)  # simulate the extra not being installed
    with pytest.raises(ImportError, match=r"pip install torchfield\[ocean\]"):
        open_netcdf(path)


# ----------------------------------------------------------------------------- end to end

def _reconstruct(net, field, k=30, prior="zero", noise=0.0):
    """The paper's case through the public API, independently of salinity_study."""
    from torchfield.observer import Observer
    from torchfield.solvers import reconstruct

    x = field.at(net.positions)
    obs = Observer(net, net.first(k), T=50.0, rate=10.0)
    rec = reconstruct(obs, obs.observe(x), lam=1e-6, method="direct", prior=prior)
    return x, rec.x0


def test_end_to_end_natl_subtropical_25m():
    from torchfield.networks import chain, grid

    fld = salinity("natl_subtropical", 25)
    res = {}
    for topo, net in (("grid", grid(10)), ("chain", chain(100))):
        for prior in ("zero", "consensus"):
            x, xh = _reconstruct(net, fld, prior=prior)
            res[topo, prior] = float((xh - x).pow(2).mean().sqrt())
    x = fld.at(grid(10).positions)
    std = float(x.std(unbiased=False))
    assert 0.3 < std < 1.0   # the box's real contrast, ~0.49 psu at these sites
    # The grid recovers the field to a few percent of its own variability.
    assert res["grid", "zero"] < 0.1 * std and res["grid", "consensus"] < 0.1 * std
    # The grid beats the chain (same sites, same accessible robots) with either prior.
    assert res["grid", "consensus"] < 0.2 * res["chain", "consensus"]
    assert res["grid", "zero"] < 0.01 * res["chain", "zero"]
    # On the chain the zero prior drags the poorly observed modes toward 0 psu: tens of psu off,
    # while the consensus prior keeps them at the field's mean.
    assert res["chain", "consensus"] < 0.05 * res["chain", "zero"]
    assert res["chain", "zero"] > 10 * std
    # On the well-observed grid the prior barely matters at lam = 1e-6 (they agree to 1 %):
    # the constant mode it shifts is the best-observed one.
    assert abs(res["grid", "consensus"] - res["grid", "zero"]) < 0.01 * res["grid", "zero"]


def _check_rows_against_api(rows, outdir, figures):
    from torchfield.networks import chain, grid

    fld = salinity("natl_subtropical", 25)
    # Noise-free rows agree with the independent reconstruction above. That one runs through
    # the "eigh" propagator, the study through the DCT one. Their Gramians differ by rounding,
    # ||dG|| ~ eps T sqrt(N) ~ 1e-13, and the solve amplifies that by ||x|| / lam:
    # ||dx|| <~ 1e-13 * 365 psu / 1e-6 ~ 4e-5 psu. Hence absolute tolerances of 1e-4 psu.
    for topo, net in (("grid", grid(10)), ("chain", chain(100))):
        for prior in ("zero", "consensus"):
            x, xh = _reconstruct(net, fld, prior=prior)
            (row,) = [r for r in rows if r["topology"] == topo and r["prior"] == prior and r["noise_psu"] == 0]
            assert row["k"] == 30 and row["N"] == 100
            e = (xh - x).numpy()
            assert row["rmse_psu"] == pytest.approx(np.sqrt(np.mean(e ** 2)), abs=1e-4)
            assert row["max_abs_psu"] == pytest.approx(np.abs(e).max(), abs=1e-4)
            assert row["rel_error"] == pytest.approx(np.linalg.norm(e) / np.linalg.norm(x.numpy()), abs=1e-4 / 36)
            assert row["field_std_psu"] == pytest.approx(float(x.numpy().std()), rel=1e-12)
            if figures:
                assert (outdir / row["figure"]).stat().st_size > 10_000
            else:
                assert row["figure"] == ""


def test_salinity_study_rows_and_files(tmp_path):
    rows = salinity_study(tmp_path, sizes=(100,), noises=(0.0, 0.01), figures="none")
    assert len(rows) == 2 * 2 * 2   # topology x noise x prior
    keys = {"topology", "N", "k", "noise_psu", "prior", "rel_error", "rmse_psu", "max_abs_psu",
            "field_std_psu"}
    assert keys <= set(rows[0])
    _check_rows_against_api(rows, tmp_path, figures=False)
    # Noisy rows choose lam by GCV from their own data (the rule is recorded): on the grid,
    # where the problem is well posed, that beats the noise-free rows' lam = 1e-6 applied to
    # the same noisy data, with either prior.
    fixed = salinity_study(tmp_path / "fixed", sizes=(100,), noises=(0.01,), figures="none", noisy_lam=1e-6)
    for r in rows:
        if r["noise_psu"] > 0:
            assert r["lam_rule"] == "gcv" and r["lam"] != 1e-6
            if r["topology"] == "grid":
                (f,) = [q for q in fixed if q["topology"] == "grid" and q["prior"] == r["prior"]]
                assert f["lam"] == 1e-6 and f["lam_rule"] == ""
                assert r["rmse_psu"] < f["rmse_psu"]
    with open(tmp_path / "rows.csv", newline="") as f:
        back = list(csv.DictReader(f))
    assert len(back) == len(rows) and float(back[0]["rmse_psu"]) == rows[0]["rmse_psu"]
    meta = json.loads((tmp_path / "rows.json").read_text())["field"]
    assert "Levitus" in meta["interpolation"]
    assert not list(tmp_path.glob("*.png"))


@pytest.mark.slow
def test_salinity_study_figures(tmp_path):
    rows = salinity_study(tmp_path, sizes=(100,), noises=(0.0,), figures="clean")
    _check_rows_against_api(rows, tmp_path, figures=True)
    assert len(list(tmp_path.glob("*.png"))) == 4


# ------------------------------------------------------------------- NetCDF traps refused
def _small(path, data, lat=(0.5, 1.5, 2.5), lon=(0.5, 1.5, 2.5), fill=None, attrs=None, encoding=None):
    """s_an(lat, lon) without a depth axis; ``fill=None`` declares no fill value."""
    xr = _xarray()
    ds = xr.Dataset({"s_an": (("lat", "lon"), np.asarray(data, dtype=np.float32), attrs or {})},
                    coords={"lat": ("lat", np.asarray(lat, float), {"units": "degrees_north"}),
                            "lon": ("lon", np.asarray(lon, float), {"units": "degrees_east"})})
    enc = {"_FillValue": None if fill is None else np.float32(fill), **(encoding or {})}
    ds.to_netcdf(path, encoding={"s_an": enc})
    return path


GOOD = np.full((3, 3), 35.0)


def test_undeclared_fill_value_is_refused_with_count_and_place(tmp_path):
    data = GOOD.copy()
    data[0, 1] = data[2, 2] = -9999.0
    path = _small(tmp_path / "f.nc", data)
    with pytest.raises(ValueError, match=r"2 value\(s\) of 's_an' lie outside the plausible range 0\.\.45 psu "
                                         r"\(first: -9999 at \(0\.5N, 1\.5E\), -9999 at \(2\.5N, 2\.5E\)\)"):
        open_netcdf(path, depth=None)
    # the range is configurable, and can be switched off
    assert float(open_netcdf(path, depth=None, plausible_range=None).values[0, 1]) == -9999.0
    data[0, 1] = data[2, 2] = 46.0
    assert float(open_netcdf(_small(tmp_path / "g.nc", data), depth=None, plausible_range=(0, 50)).values[2, 2]) == 46.0


@pytest.mark.parametrize("how", ["fill_value", "missing_value", "valid_range", "valid_min", "valid_max"])
def test_declared_missing_values_become_land(tmp_path, how):
    data = GOOD.copy()
    bad = {"fill_value": -9999.0, "missing_value": -9999.0, "valid_range": -1.0, "valid_min": -1.0,
           "valid_max": 99.0}[how]
    data[1, 1] = bad
    kw = {"fill_value": {"fill": -9999.0}, "missing_value": {"encoding": {"missing_value": np.float32(-9999.0)}},
          "valid_range": {"attrs": {"valid_range": np.array([0.0, 45.0], np.float32)}},
          "valid_min": {"attrs": {"valid_min": np.float32(0.0)}},
          "valid_max": {"attrs": {"valid_max": np.float32(45.0)}}}[how]
    got = open_netcdf(_small(tmp_path / "f.nc", data, **kw), depth=None)
    v = got.values.numpy()
    assert np.isnan(v[1, 1]) and np.isnan(v).sum() == 1 and got.meta["land_cells"] == 1
    assert (v[~np.isnan(v)] == 35.0).all()


def test_curvilinear_grid_is_refused(tmp_path):
    xr = _xarray()
    y, x = np.meshgrid(np.arange(3.0), np.arange(4.0), indexing="ij")
    ds = xr.Dataset({"s_an": (("y", "x"), np.full((3, 4), 35.0, np.float32))},
                    coords={"nav_lat": (("y", "x"), 10 + y + 0.1 * x, {"units": "degrees_north"}),
                            "nav_lon": (("y", "x"), -40 + x + 0.1 * y, {"units": "degrees_east"})})
    ds.to_netcdf(tmp_path / "orca.nc")
    with pytest.raises(ValueError, match=r"curvilinear grid: coordinate 'nav_lat' is 2-D \('y', 'x'\)"):
        open_netcdf(tmp_path / "orca.nc", depth=None)


def test_index_dimensions_without_coordinates_are_refused(tmp_path):
    xr = _xarray()
    xr.Dataset({"s_an": (("y", "x"), np.full((3, 4), 35.0, np.float32))}).to_netcdf(tmp_path / "bare.nc")
    with pytest.raises(ValueError, match=r"dimension 'y' of 's_an' has no coordinate values \(only indices 0\.\.2\)"):
        open_netcdf(tmp_path / "bare.nc", depth=None)


@pytest.mark.parametrize("lat, lon, words", [
    ((0.5, 1.5, 2.5), (0.5, 1.5, 1.5), r"coordinate 'lon' repeats 1\.5 at indices 1 and 2"),
    ((0.5, 2.5, 1.5), (0.5, 1.5, 2.5), r"coordinate 'lat' is not monotonic: it turns at index 1"),
])
def test_duplicated_or_unsorted_coordinates_are_refused(tmp_path, lat, lon, words):
    with pytest.raises(ValueError, match=words):
        open_netcdf(_small(tmp_path / "f.nc", GOOD, lat=lat, lon=lon), depth=None)


def test_longitudes_across_180_are_monotonic(tmp_path):
    # 179, -180, -179 E increases across the antimeridian: accepted, and a box across 180E
    # keeps all three columns in one frame
    path = _small(tmp_path / "f.nc", GOOD, lon=(179.0, -180.0, -179.0))
    got = open_netcdf(path, depth=None, bbox=(0, 3, 178, -178))
    assert got.lon.tolist() == [179.0, 180.0, 181.0]


def test_a_huge_declared_box_is_refused_before_reading(tmp_path):
    nc4 = pytest.importorskip("netCDF4")
    _xarray()
    import tracemalloc

    path = tmp_path / "huge.nc"
    with nc4.Dataset(path, "w") as ds:
        ds.createDimension("lat", 40000)
        ds.createDimension("lon", 40000)
        ds.createVariable("lat", "f8", ("lat",))[:] = np.linspace(-89.99, 89.99, 40000)
        ds.createVariable("lon", "f8", ("lon",))[:] = np.linspace(-179.99, 179.99, 40000)
        ds["lat"].units, ds["lon"].units = "degrees_north", "degrees_east"
        ds.createVariable("s_an", "f4", ("lat", "lon"), zlib=True, chunksizes=(1000, 1000))  # never written
    assert path.stat().st_size < 5_000_000  # a small file declaring 1.6e9 cells
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"40000 latitudes x 40000 longitudes = 1600000000 cells, "
                                             r"more than max_cells=16000000"):
            open_netcdf(path, depth=None)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 100 * 1024**2


# ------------------------------------------------------------- loader dead ends, one line each
def test_a_fifo_is_refused_without_blocking(tmp_path):
    import os
    import threading

    fifo = tmp_path / "pipe.nc"
    os.mkfifo(fifo)
    out = {}

    def read():
        try:
            open_netcdf(fifo, depth=None)
        except Exception as e:  # noqa: BLE001 -- reported below
            out["error"] = e

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(10)
    if t.is_alive():  # the old code blocks in open(): give it a writer so that the thread ends
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        t.join(10)
        pytest.fail("open_netcdf blocked on a FIFO")
    e = out["error"]
    assert isinstance(e, ValueError) and str(e) == f"NetCDF file {fifo} is a FIFO, not a regular file"


def _truncated(path, fmt):
    xr = _xarray()
    ds = xr.Dataset({"s_an": (("lat", "lon"), np.full((60, 60), 35.0, np.float32))},
                    coords={"lat": ("lat", np.arange(60) + 0.5, {"units": "degrees_north"}),
                            "lon": ("lon", np.arange(60) + 0.5, {"units": "degrees_east"})})
    # the data variable written last, so that a NetCDF-3 file loses only data, not coordinates
    ds = ds[["lat", "lon", "s_an"]]
    full = path.with_suffix(".full")
    ds.to_netcdf(full, format=fmt)
    raw = full.read_bytes()
    path.write_bytes(raw[: len(raw) * 3 // 4])
    return path


@pytest.mark.parametrize("make, words", [
    (lambda p: p.write_text("lat,lon,salinity\n10.5,-59.5,36.1\n") and p,
     r"{p} is not a NetCDF file: it starts with b'lat,lon,', neither 'CDF' \(NetCDF-3\) nor the HDF5 signature"),
    (lambda p: p.write_bytes(b"") or p, r"NetCDF file {p} is empty \(0 bytes\)"),
    (lambda p: p.mkdir() or p, r"NetCDF file {p} is a folder, not a file"),
    (lambda p: _truncated(p, "NETCDF4"),
     r"NetCDF file {p} could not be read \(NetCDF: HDF error\): truncated or corrupt\? Download or copy it again"),
    (lambda p: _truncated(p, "NETCDF3_64BIT"),
     r"NetCDF file {p} is shorter than its header declares, or corrupt \(\d+ bytes\): truncated\?"),
], ids=["text", "empty", "folder", "truncated-nc4", "truncated-nc3"])
def test_loader_dead_ends_are_one_clear_line(tmp_path, xr, make, words):
    import re

    p = make(tmp_path / "woa.nc")
    with pytest.raises(ValueError) as e:
        open_netcdf(p, depth=None)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg
    assert re.fullmatch(words.format(p=re.escape(str(p))) + ".*", msg), msg


def test_depth_and_time_parameters_are_named(tmp_path, xr):
    lat, lon = np.array([0.5, 1.5]), np.array([0.5, 1.5])
    months = 35.0 + np.arange(12)[:, None, None] * 0.1 + np.zeros((12, 2, 2))
    ds = xr.Dataset({"s_an": (("time", "lat", "lon"), months.astype(np.float32))},
                    coords={"time": ("time", np.arange(12.0), {"units": "months since 1955-01-01"}),
                            "lat": ("lat", lat, {"units": "degrees_north"}),
                            "lon": ("lon", lon, {"units": "degrees_east"})})
    monthly = tmp_path / "monthly.nc"
    ds.to_netcdf(monthly)
    with pytest.raises(ValueError, match=r"monthly\.nc: 's_an' has a time axis 'time' of length 12 .*"
                                         r"choose one with time_index=0\.\.11 \(field\.time_index in the app\)"):
        open_netcdf(monthly, depth=None)
    with pytest.raises(ValueError, match=r"'s_an' has no depth axis .*pass depth=None \(field\.depth=null in the app\)"):
        open_netcdf(monthly, depth=25, time_index=0)
    for i in (3, -1):
        got = open_netcdf(monthly, depth=None, time_index=i).values.numpy()
        assert np.array_equal(got, np.full((2, 2), np.float32(35.0 + (i % 12) * 0.1)))
    with pytest.raises(IndexError, match=r"time_index 12 is out of range for the time axis 'time' of length 12"):
        open_netcdf(monthly, depth=None, time_index=12)
    with pytest.raises(TypeError, match="time_index must be an integer"):
        open_netcdf(monthly, depth=None, time_index=1.5)
    ds.isel(time=slice(0, 0)).to_netcdf(tmp_path / "none.nc")
    with pytest.raises(ValueError, match=r"none\.nc: 's_an' holds no data: its axis 'time' has length 0"):
        open_netcdf(tmp_path / "none.nc", depth=None)
    flat = _small(tmp_path / "flat.nc", GOOD)
    with pytest.raises(ValueError, match=r"'s_an' has no time axis .*time_index=2 was given; pass time_index=None"):
        open_netcdf(flat, depth=None, time_index=2)


def test_depth_none_on_a_file_with_levels_names_them(woa_file):
    path, *_ = woa_file
    with pytest.raises(ValueError, match=r"'s_an' has a depth axis 'depth' with 5 levels \(0\.\.50 m\); "
                                         r"pass depth= in metres \(field\.depth in the app\)"):
        open_netcdf(path, depth=None)
    with pytest.raises(ValueError, match="depth must be a finite number"):
        open_netcdf(path, depth=float("nan"))


# --------------------------------------------------------------------- NetCDF validity
def test_valid_min_applies_per_level_before_interpolating(tmp_path, xr):
    lat, lon = np.array([0.5, 1.5, 2.5]), np.array([0.5, 1.5, 2.5])
    data = np.full((len(LEVELS), 3, 3), 35.0)
    data[3] = 36.0            # 30 m
    data[2, 1, 1] = -1.0      # 20 m: invalid by valid_min = 0
    path = tmp_path / "f.nc"
    write_woa(path, lat, lon, data, fill=None, attrs={"valid_min": np.float32(0.0)})
    got = open_netcdf(path, depth=25).values.numpy()
    # linearly interpolated (-1 + 36) / 2 = 17.5 would be plausible salinity: it must be NaN
    assert np.isnan(got[1, 1]) and np.isnan(got).sum() == 1
    assert (got[~np.isnan(got)] == 35.5).all()


def test_netcdf_default_fill_without_attribute_is_land(tmp_path, xr):
    data = GOOD.copy()
    data[2, 0] = 9.969209968386869e36  # netCDF's default float fill, no _FillValue declared
    got = open_netcdf(_small(tmp_path / "f.nc", data), depth=None)
    v = got.values.numpy()
    assert np.isnan(v[2, 0]) and got.meta["land_cells"] == 1 and (v[~np.isnan(v)] == 35.0).all()


@pytest.mark.filterwarnings("ignore:saving variable s_an with floating point data as an integer")
def test_valid_bounds_of_packed_data_are_in_packed_units(tmp_path, xr):
    # stored = (psu - 30) / 0.01 as int16: valid_min 300 (packed) means 33 psu
    data = GOOD.copy()
    data[0, 2] = 32.0
    attrs = {"valid_min": np.int16(300), "valid_max": np.int16(1400)}  # 33..44 psu
    enc = {"dtype": "int16", "scale_factor": 0.01, "add_offset": 30.0}
    path = _small(tmp_path / "f.nc", data, attrs=attrs, encoding=enc)
    with xr.open_dataset(path, mask_and_scale=False) as raw:  # really packed on disk
        assert raw["s_an"].dtype == np.int16 and int(raw["s_an"][0, 2]) == 200
    v = open_netcdf(path, depth=None).values.numpy()
    assert np.isnan(v[0, 2]) and np.isnan(v).sum() == 1
    np.testing.assert_allclose(v[~np.isnan(v)], 35.0, atol=1e-6)


def test_nemo_curvilinear_grid_with_index_axes_is_refused(tmp_path, xr):
    y, x = np.meshgrid(np.arange(10.0), np.arange(10.0), indexing="ij")
    ds = xr.Dataset({"s_an": (("y", "x"), np.full((10, 10), 35.0, np.float32)),
                     "nav_lat": (("y", "x"), 10 + y + 0.1 * x, {"units": "degrees_north"}),
                     "nav_lon": (("y", "x"), -40 + x + 0.1 * y, {"units": "degrees_east"})},
                    coords={"y": ("y", np.arange(10)), "x": ("x", np.arange(10))})
    ds.to_netcdf(tmp_path / "orca.nc")
    with xr.open_dataset(tmp_path / "orca.nc") as back:  # nav_lat stays a data variable
        assert "nav_lat" in back.data_vars and "coordinates" not in back["s_an"].attrs
    with pytest.raises(ValueError, match=r"curvilinear grid: variable 'nav_lat' holds 2-D latitudes \('y', 'x'\)"):
        open_netcdf(tmp_path / "orca.nc", depth=None)
    # without nav_lat/nav_lon the y/x indices 0..9 are still not degrees
    ds.drop_vars(["nav_lat", "nav_lon"]).to_netcdf(tmp_path / "bare_xy.nc")
    with pytest.raises(ValueError, match=r"coordinate 'y' of 's_an' has no units and holds the indices 0\.\.9"):
        open_netcdf(tmp_path / "bare_xy.nc", depth=None)


def test_latitudes_beyond_90_are_refused(tmp_path):
    path = _small(tmp_path / "f.nc", GOOD, lat=(85.5, 89.5, 93.5))
    with pytest.raises(ValueError, match=r"coordinate 'lat' holds 1 latitude\(s\) beyond -90\.\.90 degrees "
                                         r"\(e\.g\. 93\.5\)"):
        open_netcdf(path, depth=None)
