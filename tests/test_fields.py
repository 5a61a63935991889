"""GriddedField (bilinear sampling on lat/lon cell centres, land handling) and gaussian_field."""

import math

import numpy as np
import pytest
import torch

from torchfield.fields import GriddedField, gaussian_field
from torchfield.networks import grid


def _linear_field(a=36.0, b=0.07, c=-0.03):
    lat = np.arange(10.5, 20.0, 1.0)          # 10 centres
    lon = np.array([-60.5, -59.5, -57.0, -56.5, -52.0, -50.5])  # non-uniform on purpose
    f = lambda la, lo: a + b * la + c * lo
    values = f(lat[:, None], lon[None, :])
    return GriddedField(lat, lon, values), f, lat, lon


def test_bilinear_reproduces_linear_field_exactly():
    fld, f, lat, lon = _linear_field()
    p = torch.rand(500, 2, dtype=torch.float64)
    p[:4] = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0]])  # the box's corners
    got = fld.at(p)
    # Independent: the mapping, then the closed form.
    qlon = lon[0] + p[:, 0].numpy() * (lon[-1] - lon[0])
    qlat = lat[0] + p[:, 1].numpy() * (lat[-1] - lat[0])
    np.testing.assert_allclose(got.numpy(), f(qlat, qlon), rtol=0, atol=1e-12)
    assert got.shape == (500,) and got.dtype == torch.float64


def test_bilinear_matches_hand_computed_cell():
    # A non-linear (bilinear-in-the-cell) check: one cell, weights by hand.
    fld = GriddedField([0.0, 1.0], [0.0, 2.0], [[1.0, 3.0], [5.0, 11.0]])
    x, y = 0.25, 0.6   # lon = 0.5 (tx = 0.25), lat = 0.6 (ty = 0.6)
    want = 0.4 * 0.75 * 1 + 0.4 * 0.25 * 3 + 0.6 * 0.75 * 5 + 0.6 * 0.25 * 11
    assert float(fld.at([[x, y]])[0]) == pytest.approx(want, abs=1e-14)


def test_robots_on_cell_centres_read_grid_values_exactly():
    rng = np.random.default_rng(1)
    lat = np.arange(10.5, 40.0, 1.0)
    lon = np.arange(-59.5, -30.0, 1.0)
    values = (36.5 + rng.normal(0, 0.5, (lat.size, lon.size))).astype(np.float32).astype(np.float64)
    fld = GriddedField(lat, lon, values)
    # Every cell centre, positions by the inverse of the mapping.
    yy, xx = np.meshgrid((lat - lat[0]) / (lat[-1] - lat[0]), (lon - lon[0]) / (lon[-1] - lon[0]),
                         indexing="ij")
    pos = torch.tensor(np.stack([xx, yy], -1))   # (ny, nx, 2): any leading shape works
    got = fld.at(pos)
    assert got.shape == values.shape
    assert np.array_equal(got.numpy(), values)


def test_grid_of_robots_aligned_with_cells():
    # A 30x30 robot grid has positions (c + 1/2)/30, which are not cell centres of a 30-cell
    # box (those are c/29): values must then be genuine blends, strictly inside the data range.
    rng = np.random.default_rng(2)
    lat = np.arange(30.0)
    lon = np.arange(30.0)
    v = rng.normal(size=(30, 30))
    fld = GriddedField(lat, lon, v)
    net = grid(30)
    got = fld.at(net.positions).numpy()
    # Independent reference: scipy's regular-grid linear interpolation.
    from scipy.interpolate import RegularGridInterpolator

    ref = RegularGridInterpolator((lat, lon), v)(np.stack(
        [net.positions[:, 1].numpy() * 29, net.positions[:, 0].numpy() * 29], -1))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)


def _with_land():
    lat = np.array([0.5, 1.5, 2.5, 3.5])
    lon = np.array([10.5, 11.5, 12.5, 13.5])
    v = np.arange(16.0).reshape(4, 4) + 30
    v[3, 3] = np.nan       # NE corner cell on land
    v[0, 1] = np.nan       # one more, along the south edge
    return GriddedField(lat, lon, v), v


def test_land_error_names_the_cells():
    fld, _ = _with_land()
    with pytest.raises(ValueError) as e:
        fld.at([[1.0, 1.0], [0.2, 0.0]])
    msg = str(e.value)
    assert "(3.5N, 13.5E)" in msg and "(0.5N, 11.5E)" in msg and "land='nearest'" in msg


def test_land_error_only_for_cells_a_robot_uses():
    fld, v = _with_land()
    # The SW corner cell centre sits next to the NaN at (0.5N, 11.5E) with weight 0: no error.
    got = fld.at([[0.0, 0.0], [0.5, 0.5]])
    assert float(got[0]) == v[0, 0]
    assert torch.isfinite(got).all()


def test_land_nearest_fills_from_nearest_ocean_cell():
    fld, v = _with_land()
    filled = fld.filled()
    assert not filled.land.any()
    # Ocean cells unchanged; each land cell has the value of an ocean cell at minimal index distance.
    ocean = ~np.isnan(v)
    assert np.array_equal(filled.values.numpy()[ocean], v[ocean])
    oi, oj = np.nonzero(ocean)
    for i, j in zip(*np.nonzero(~ocean)):
        d = np.hypot(oi - i, oj - j)
        candidates = v[oi[d == d.min()], oj[d == d.min()]]
        assert filled.values[i, j].item() in candidates
    got = fld.at([[1.0, 1.0], [0.2, 0.0]], land="nearest")
    assert torch.isfinite(got).all()
    assert float(got[0]) == filled.values[3, 3].item()
    assert fld.land.sum() == 2  # the original is untouched


def test_gridded_field_validation():
    with pytest.raises(ValueError, match="strictly increasing"):
        GriddedField([1.0, 0.0], [0.0, 1.0], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="shape"):
        GriddedField([0.0, 1.0], [0.0, 1.0, 2.0], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="all NaN"):
        GriddedField([0.0, 1.0], [0.0, 1.0], np.full((2, 2), np.nan))
    with pytest.raises(ValueError, match="inf"):
        GriddedField([0.0, 1.0], [0.0, 1.0], [[0.0, np.inf], [0.0, 0.0]])
    fld = GriddedField([0.0, 1.0], [0.0, 1.0], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="outside the unit square"):
        fld.at([[0.5, 1.2]])
    with pytest.raises(ValueError, match="land must be"):
        fld.at([[0.5, 0.5]], land="zero")
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        fld.at([0.5, 0.5, 0.5])
    assert fld.extent == (0.0, 1.0, 0.0, 1.0)


def test_gaussian_field_closed_form():
    p = torch.tensor([[0.5, 0.5], [0.65, 0.5], [0.2, 0.9], [0.0, 0.0]], dtype=torch.float64)
    got = gaussian_field(p)
    s = 0.15
    want = [math.exp(-((x - 0.5) ** 2 + (y - 0.5) ** 2) / (2 * s * s)) for x, y in p.tolist()]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-15)
    assert float(got[0]) == 1.0
    assert float(got[1]) == pytest.approx(math.exp(-0.5), rel=1e-14)  # one width away
    g2 = gaussian_field(p, center=(0.2, 0.9), width=0.3, amplitude=2.5)
    assert float(g2[2]) == 2.5
    with pytest.raises(ValueError, match="width"):
        gaussian_field(p, width=0.0)


# ----------------------------------------------------------------------------- gaussian_field's area
def test_gaussian_field_domain_scales_the_unit_square_bump():
    net = grid(7)
    unit = gaussian_field(net.positions)
    # the unit square itself: bit-identical to the default
    assert torch.equal(gaussian_field(net.positions, domain=(0.0, 1.0, 0.0, 1.0)), unit)
    # a 400 m x 300 m area: an independent closed form in metres
    p = net.positions.double() * torch.tensor([400.0, 300.0])
    got = gaussian_field(p, center=(0.3, 0.6), width=0.2, domain=(0, 400, 0, 300))
    c = np.array([0.3 * 400, 0.6 * 300])
    w = 0.2 * 400
    want = np.exp(-((p.numpy() - c) ** 2).sum(-1) / (2 * w * w))
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-14)
    box = gaussian_field(p + 1000.0, domain="positions")
    bb = (1000.0 + p[:, 0].min().item(), 1000.0 + p[:, 0].max().item(),
          1000.0 + p[:, 1].min().item(), 1000.0 + p[:, 1].max().item())
    assert torch.allclose(box, gaussian_field(p + 1000.0, domain=bb), rtol=0, atol=0)
    with pytest.raises(ValueError, match="domain"):
        gaussian_field(p, domain=(0, 0, 0, 0))
    with pytest.raises(ValueError, match="domain"):
        gaussian_field(p, domain="box")


def test_gaussian_field_warns_on_metre_positions_without_domain():
    from torchfield.errors import ModelWarning

    p = grid(5).positions.double() * 400.0
    with pytest.warns(ModelWarning, match="far off the unit square"):
        v = gaussian_field(p)
    assert float(v.max()) < 1e-100  # what the warning is about: the bump is nowhere
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gaussian_field(grid(5).positions)  # unit square: silent
