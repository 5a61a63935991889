"""Figures: layout detection, panels, colour scales, legends, geographic axes, sensor sets and
λ curves. Agg backend, small networks; every figure is closed."""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.contour import ContourSet
from matplotlib.patches import PathPatch

import torchfield as tf
from torchfield import plots

SUBTROPICAL = (-59.5, -30.5, 10.5, 39.5)  # natl_subtropical's extent
SOUTH = (-29.5, -5.5, -34.5, -10.5)  # satl_gyre's extent


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _bump(pos):
    return tf.gaussian_field(torch.as_tensor(np.asarray(pos, dtype=float))).numpy()


def _panels(fig):
    """The field panels (colourbar insets and hidden axes left out)."""
    return [ax for ax in fig.axes if ax.get_title() and ax.get_visible()]


def _colourbar_axes(ax):
    return ax.child_axes[0]


def _is_round_step(step):
    mant = step / 10 ** math.floor(math.log10(step))
    return any(math.isclose(mant, m, rel_tol=1e-9) for m in (1, 2, 2.5, 5, 10))


def _assert_round_ticks(ticks):
    ticks = np.asarray(ticks, float)
    assert len(ticks) >= 2, ticks
    steps = np.diff(ticks)
    assert np.allclose(steps, steps[0], rtol=1e-9), ticks
    assert _is_round_step(steps[0]), ticks
    q = ticks / steps[0]
    assert np.allclose(q, np.rint(q), atol=1e-6), ticks  # multiples of the step


def _png(path):
    with open(path, "rb") as f:
        return f.read(8) == b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------- layout detection
def test_layout_detection_by_network():
    assert plots.plot_layout(tf.grid(5).positions) == "lattice"
    assert plots.plot_layout(tf.grid(4, 3).positions) == "lattice"
    assert plots.plot_layout(tf.torus(4).positions) == "lattice"
    assert plots.plot_layout(tf.chain(100).positions) == "lattice"  # serpentine on a 10 x 10 lattice
    assert plots.plot_layout(tf.chain(50).positions) == "line"
    assert plots.plot_layout(tf.ring(50).positions) == "line"
    assert plots.plot_layout(tf.random_geometric(40, 0.35, seed=2).positions) == "scatter"


def test_layout_detection_degenerate_positions():
    diagonal = np.stack([np.linspace(0, 1, 9), np.linspace(0, 1, 9)], 1)  # collinear, not axis-aligned
    dup = tf.grid(4).positions.numpy().copy()
    dup[3] = dup[2]
    nan = tf.grid(4).positions.numpy().copy()
    nan[5, 1] = np.nan
    assert plots.plot_layout(diagonal) == "line"
    assert plots.plot_layout(dup) == "line"
    assert plots.plot_layout(nan) == "line"
    assert plots.plot_layout(np.array([[0.2, 0.3], [0.5, 0.9]])) == "line"
    assert plots.plot_layout(np.array([[0.2, 0.3]])) == "line"
    assert plots.plot_layout(np.full((5, 2), 0.5)) == "line"
    holey = np.delete(tf.grid(6).positions.numpy(), [7, 20], axis=0)  # a lattice with missing cells
    assert plots.plot_layout(holey) == "lattice"
    with pytest.raises(ValueError, match="shape"):
        plots.plot_layout(np.zeros((4, 3)))


# --------------------------------------------------------------------------- every network plots
@pytest.mark.parametrize("net", [tf.chain(50), tf.ring(50), tf.chain(100), tf.grid(6),
                                 tf.random_geometric(40, 0.35, seed=2)], ids=lambda n: n.name)
def test_every_network_saves(net, tmp_path):
    x = _bump(net.positions)
    xh = x + 0.01 * np.cos(np.arange(net.n))
    out = plots.plot_field_comparison(net.positions, x, xh, tmp_path / "f" / "field.png",
                                      title=net.name, accessible=np.arange(10),
                                      std=np.full(net.n, 0.02))
    assert out == tmp_path / "f" / "field.png" and _png(out)
    assert [p.name for p in (tmp_path / "f").iterdir()] == ["field.png"]  # no temporary left behind


def test_degenerate_positions_save(tmp_path):
    grid = tf.grid(4).positions.numpy()
    dup = grid.copy()
    dup[1] = dup[0]
    nan = grid.copy()
    nan[2] = np.nan
    for i, pos in enumerate([dup, nan, grid[:1], grid[:2]]):
        v = np.linspace(0.0, 1.0, len(pos))
        assert _png(plots.plot_field_comparison(pos, v, v + 0.1, tmp_path / f"d{i}.png", accessible=[0]))


def test_line_layout_panels_and_legend():
    net = tf.chain(50)
    x = _bump(net.positions)
    fig = plots.field_comparison_figure(net.positions, x, x + 0.01, accessible=[0, 5, 9], units="psu")
    axes = _panels(fig)
    assert [ax.get_title() for ax in axes] == ["Actual and estimated field", "Absolute value of error"]
    assert axes[-1].get_xlabel() == "robot index"
    assert axes[0].get_ylabel() == "value (psu)" and axes[1].get_ylabel() == "|error| (psu)"
    labels = [t.get_text() for t in fig.legends[0].texts]
    assert labels == ["actual", "estimated", "accessible robots (k = 3)"]
    line = axes[0].get_lines()[0]
    assert np.array_equal(line.get_xdata(), np.arange(50)) and np.allclose(line.get_ydata(), x)

    fig = plots.field_comparison_figure(net.positions, x, x + 0.01, std=np.linspace(0.01, 0.02, 50))
    axes = _panels(fig)
    assert len(axes) == 3 and axes[2].get_title() == "Posterior standard deviation"
    assert "estimate ± 2 std" in [t.get_text() for t in fig.legends[0].texts]


# --------------------------------------------------------------------------- 2-D panels
def test_lattice_panels_contours_and_std_panel():
    net = tf.grid(6)
    x = _bump(net.positions)
    fig = plots.field_comparison_figure(net.positions, x, x + 0.01, units="psu")
    axes = _panels(fig)
    assert [ax.get_title() for ax in axes] == ["Actual field", "Estimated field", "Absolute value of error"]
    assert all(any(isinstance(c, ContourSet) for c in ax.collections) for ax in axes)
    # positions on the unit square are labelled so, not as metres
    assert all(ax.get_xlabel() == "x (unit square)" and ax.get_ylabel() == "y (unit square)" for ax in axes)
    assert _colourbar_axes(axes[0]).get_ylabel() == "psu"

    std = np.linspace(0.3, 0.5, net.n)
    fig = plots.field_comparison_figure(net.positions, x, x + 0.01, units="psu", std=std, std_units="psu (1σ)")
    axes = _panels(fig)
    assert len(axes) == 4 and axes[3].get_title() == "Posterior standard deviation"
    cax = _colourbar_axes(axes[3])
    assert cax.get_ylabel() == "psu (1σ)"
    lo, hi = cax.get_ylim()
    assert lo <= 0.3 and hi >= 0.5 and lo > 0.1  # its own scale, not the field's nor the error's


def test_colourbar_ticks_are_round():
    net = tf.grid(8)
    x = 0.9014 * _bump(net.positions) - 0.0051
    xh = x + 0.0137 * np.sin(np.arange(net.n))
    fig = plots.field_comparison_figure(net.positions, x, xh, std=0.0123 + 0.0031 * np.cos(np.arange(net.n)))
    fig.canvas.draw()
    for ax in _panels(fig):
        cax = _colourbar_axes(ax)
        _assert_round_ticks(cax.get_yticks())
        labels = [t.get_text().replace("$\\mathdefault{", "").replace("}$", "")
                  for t in cax.get_yticklabels() if t.get_text()]
        assert labels and all(len(s) <= 6 for s in labels), labels
        lo, hi = cax.get_ylim()  # the scale covers the data
        vals = {"Actual field": x, "Estimated field": xh}.get(ax.get_title())
        if vals is not None:
            assert lo <= vals.min() and hi >= vals.max()


def test_nice_levels():
    lev = plots.nice_levels(-0.0051, 0.9014, 15)
    _assert_round_ticks(lev)
    assert lev[0] <= -0.0051 and lev[-1] >= 0.9014 and 8 <= len(lev) <= 17
    lev = plots.nice_levels(36.0, 36.0, 10)  # a constant field still gets a scale around it
    assert lev[0] < 36.0 < lev[-1]
    _assert_round_ticks(lev)


def test_accessible_legend_and_circles_inside_the_axes():
    net = tf.grid(6)
    acc = [0, 5, 30, 35, 14]  # all four corners
    x = _bump(net.positions)
    fig = plots.field_comparison_figure(net.positions, x, x + 0.01, accessible=acc)
    assert [t.get_text() for t in fig.legends[0].texts] == ["accessible robots (k = 5)"]
    fig.canvas.draw()
    pos = net.positions.numpy()
    for ax in _panels(fig):
        circles = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
        assert len(circles) == 1 and len(circles[0].get_xdata()) == 5
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        assert x0 < pos[acc, 0].min() and x1 > pos[acc, 0].max()
        assert y0 < pos[acc, 1].min() and y1 > pos[acc, 1].max()
        # the whole circle, marker size included, lies in the axes' box (to a pixel)
        box, ext = ax.get_window_extent(), circles[0].get_window_extent()
        assert ext.x0 >= box.x0 - 1 and ext.x1 <= box.x1 + 1 and ext.y0 >= box.y0 - 1 and ext.y1 <= box.y1 + 1


def test_titles_do_not_overlap():
    net = tf.grid(6)
    x = _bump(net.positions)
    for kw in [{}, {"std": np.ones(net.n)}, {"extent": SUBTROPICAL}]:
        fig = plots.field_comparison_figure(net.positions, x, x, title="a title", accessible=[0], **kw)
        fig.canvas.draw()
        sup = fig.get_suptitle() and fig._suptitle.get_window_extent()
        legend = fig.legends[0].get_window_extent()
        for ax in _panels(fig):
            assert ax.title.get_window_extent().y1 <= sup.y0
            assert ax.xaxis.label.get_window_extent().y0 >= legend.y1


# --------------------------------------------------------------------------- geographic axes
def test_geographic_axes_hemisphere_labels():
    net = tf.grid(6)
    x = 35 + _bump(net.positions)
    for extent, ew, ns in [(SUBTROPICAL, "°W", "°N"), (SOUTH, "°W", "°S")]:
        fig = plots.field_comparison_figure(net.positions, x, x + 0.01, extent=extent, units="psu")
        fig.canvas.draw()
        ax = _panels(fig)[0]
        assert ax.get_xlabel() == "longitude" and ax.get_ylabel() == "latitude"
        xl = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
        yl = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
        assert len(xl) >= 3 and all(s.endswith(ew) for s in xl), xl
        assert len(yl) >= 3 and all(s.endswith(ns) for s in yl), yl
        assert not any(c in s for s in xl + yl for c in "-−"), xl + yl  # positive degrees
        lon0, lon1, lat0, lat1 = extent
        lon = lon0 + net.positions[:, 0].numpy() * (lon1 - lon0)
        lat = lat0 + net.positions[:, 1].numpy() * (lat1 - lat0)
        assert ax.get_xlim()[0] < lon.min() < lon.max() < ax.get_xlim()[1]
        assert ax.get_ylim()[0] < lat.min() < lat.max() < ax.get_ylim()[1]
    assert plots._lon_label(-40) == "40°W" and plots._lon_label(12.5) == "12.5°E"
    assert plots._lon_label(0) == "0°" and plots._lon_label(190) == "170°W"
    assert plots._lat_label(-20) == "20°S" and plots._lat_label(15) == "15°N" and plots._lat_label(0) == "0°"


# --------------------------------------------------------------------------- colour scales
def _field_scales(fig):
    a, e = _panels(fig)[:2]
    return _colourbar_axes(a).get_ylim(), _colourbar_axes(e).get_ylim(), a.get_title(), e.get_title()


def test_shared_scale_default_rule_and_override():
    net = tf.grid(6)
    x = _bump(net.positions)
    close = x + 0.02 * np.sin(np.arange(net.n))
    spiky = x.copy()
    spiky[7] = 8.0  # one outlier spans far more than the actual field's range

    sa, se, ta, te = _field_scales(plots.field_comparison_figure(net.positions, x, close))
    assert sa == se and ta == "Actual field" and te == "Estimated field"

    sa, se, ta, te = _field_scales(plots.field_comparison_figure(net.positions, x, spiky))
    assert sa != se and sa[1] < 2.0 and se[1] >= 8.0
    assert ta == "Actual field (own scale)" and te == "Estimated field (own scale)"

    sa, se, _, _ = _field_scales(plots.field_comparison_figure(net.positions, x, spiky, shared_scale=True))
    assert sa == se and se[1] >= 8.0
    sa, se, _, _ = _field_scales(plots.field_comparison_figure(net.positions, x, close, shared_scale=False))
    assert sa != se


# --------------------------------------------------------------------------- irregular positions
def test_irregular_positions_scatter_or_contour():
    net = tf.random_geometric(40, 0.35, seed=2)
    x = _bump(net.positions)
    fig = plots.field_comparison_figure(net.positions, x, x + 0.01, accessible=[1, 2])
    ax = _panels(fig)[0]
    assert not any(isinstance(c, ContourSet) for c in ax.collections)
    sc = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert len(sc) == 1 and len(sc[0].get_offsets()) == net.n
    fig = plots.field_comparison_figure(net.positions, x, x + 0.01, style="contour")
    assert any(isinstance(c, ContourSet) for c in _panels(fig)[0].collections)


def test_contour_falls_back_to_scatter_on_slivers(tmp_path):
    t = np.linspace(0, 1, 30)
    pos = np.stack([t, 0.5 + 1e-6 * np.sin(7 * t)], 1)  # not collinear, but every triangle a sliver
    assert plots.plot_layout(pos) == "scatter"
    v = np.sin(3 * t)
    fig = plots.field_comparison_figure(pos, v, v, style="contour")
    assert not any(isinstance(c, ContourSet) for c in _panels(fig)[0].collections)
    assert _png(plots.plot_field_comparison(pos, v, v, tmp_path / "s.png", style="contour"))


def test_nan_values_and_bad_inputs(tmp_path):
    net = tf.grid(5)
    x = _bump(net.positions)
    xh = x.copy()
    xh[12] = np.nan
    assert _png(plots.plot_field_comparison(net.positions, x, xh, tmp_path / "nan.png"))
    with pytest.raises(ValueError, match="fields"):
        plots.field_comparison_figure(net.positions, x[:-1], x)
    with pytest.raises(ValueError, match="std"):
        plots.field_comparison_figure(net.positions, x, x, std=np.ones(3))
    with pytest.raises(ValueError, match="0..24"):
        plots.field_comparison_figure(net.positions, x, x, accessible=[25])
    with pytest.raises(ValueError, match="style"):
        plots.field_comparison_figure(net.positions, x, x, style="surface")


def test_existing_call_signature_with_tensors(tmp_path):
    net = tf.grid(5)
    x = torch.as_tensor(_bump(net.positions))
    out = plots.plot_field_comparison(net.positions, x, x + 0.01, tmp_path / "old.png", extent=SUBTROPICAL,
                                      units="psu", title="t", accessible=torch.arange(5))
    assert _png(out)


# --------------------------------------------------------------------------- sensor sets
def test_sensor_sets_panels(tmp_path):
    net = tf.grid(5)
    sets = {"first": np.arange(5), "spread": [0, 4, 12, 20, 24], "mask": np.arange(25) % 6 == 0}
    fig = plots.sensor_sets_figure(net.positions, sets, edges=net.edges, title="three sets")
    axes = _panels(fig)
    assert [ax.get_title() for ax in axes] == ["first (k = 5)", "spread (k = 5)", "mask (k = 5)"]
    for ax in axes:
        assert sum(isinstance(c, LineCollection) for c in ax.collections) == 1
        assert len(ax.collections[0].get_segments()) == len(net.edges)
    assert [t.get_text() for t in fig.legends[0].texts] == ["robots", "communication links", "chosen sensors"]
    fig.canvas.draw()
    pos = net.positions.numpy()
    x0, x1 = axes[1].get_xlim()
    assert x0 < pos[:, 0].min() and x1 > pos[:, 0].max()

    four = plots.plot_sensor_sets(net.positions, {str(i): [i] for i in range(4)}, tmp_path / "s.png")
    assert _png(four)


def test_sensor_sets_on_a_ring_line_up_by_index(tmp_path):
    net = tf.ring(30)
    fig = plots.sensor_sets_figure(net.positions, {"a": [0, 10, 20]}, edges=net.edges)
    ax = _panels(fig)[0]
    assert ax.get_xlabel() == "robot index"
    assert sum(isinstance(p, PathPatch) for p in ax.patches) == 1  # the closing link 0 - 29 as an arc
    assert _png(plots.plot_sensor_sets(net.positions, {"a": [0, 10, 20]}, tmp_path / "r.png",
                                       edges=net.edges, title="ring"))
    with pytest.raises(ValueError, match="0..29"):
        plots.sensor_sets_figure(net.positions, {"a": [30]})


# --------------------------------------------------------------------------- λ curves
def test_lambda_curves(tmp_path):
    lams = np.logspace(-9, -1, 25)[::-1]  # any order
    gcv = (np.log10(lams) + 5) ** 2 + 1
    lcurve = np.stack([1 + 10 * lams, 1 / (lams + 1e-7)], 1)
    disc = np.log10(lams) + 4  # signed: linear axis
    chosen = {"GCV": 1e-5, "L-curve": 1e-6, "discrepancy": 1e-4}
    fig = plots.lambda_curves_figure(lams, {"GCV": gcv, "L-curve": lcurve, "discrepancy": disc}, chosen, 3e-6)
    g, lc, d = _panels(fig)
    assert [a.get_title() for a in (g, lc, d)] == ["GCV", "L-curve", "discrepancy"]
    assert g.get_xscale() == "log" and g.get_yscale() == "log" and d.get_yscale() == "linear"
    assert lc.get_xscale() == "log" and lc.get_xlabel() == "residual norm"
    vlines = [ln for ln in g.get_lines() if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1]]
    assert sorted(float(ln.get_xdata()[0]) for ln in vlines) == [3e-6, 1e-5]
    assert [t.get_text() for t in g.get_legend().texts] == ["chosen λ = 1e-5", "oracle λ = 3e-6"]
    assert "oracle λ = 3e-6" in [t.get_text() for t in lc.get_legend().texts]
    out = plots.plot_lambda_curves(lams, {"GCV": gcv, "L-curve": lcurve}, chosen, None, tmp_path / "lam.png")
    assert _png(out)
    with pytest.raises(ValueError, match="shape"):
        plots.lambda_curves_figure(lams, {"GCV": gcv[:-1]})


# --------------------------------------------------------------------------- without ground truth
def test_axis_units_follow_the_positions():
    net = tf.grid(5)
    x = _bump(net.positions)
    fig = plots.field_comparison_figure(net.positions * 400.0, x, x, position_units="m")
    assert all(ax.get_xlabel() == "x (m)" for ax in _panels(fig))
    fig = plots.field_comparison_figure(net.positions * 400.0, x, x)  # units unknown: none claimed
    assert all(ax.get_xlabel() == "x" for ax in _panels(fig))


def test_field_comparison_without_actual():
    net = tf.grid(6)
    e = _bump(net.positions)
    std = np.linspace(0.1, 0.2, net.n)
    fig = plots.field_comparison_figure(net.positions, None, e, std=std, units="degC", accessible=[0, 7])
    axes = _panels(fig)
    assert [ax.get_title() for ax in axes] == ["Estimated field", "Posterior standard deviation"]
    fig = plots.field_comparison_figure(tf.chain(30).positions, None, e[:30], std=std[:30])
    axes = _panels(fig)
    assert [ax.get_title() for ax in axes] == ["Estimated field", "Posterior standard deviation"]
    assert np.allclose(axes[1].get_lines()[0].get_ydata(), std[:30])


def test_estimate_map_is_masked_outside_the_hull(tmp_path):
    from matplotlib.path import Path as MPath
    from matplotlib.tri import TriContourSet
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(4)
    pos = rng.uniform(0, 1, (40, 2)) * [400.0, 300.0]
    e = 14 + np.sin(pos[:, 0] / 100)
    std = 0.1 + pos[:, 1] / 3000
    fig = plots.estimate_map_figure(pos, e, std, accessible=[1, 2, 3], quantity="water temperature",
                                    units="degC")
    axes = _panels(fig)
    assert [ax.get_title() for ax in axes] == ["Estimate", "Posterior standard deviation"]
    assert all(ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)" for ax in axes)
    assert _colourbar_axes(axes[0]).get_ylabel() == "water temperature (degC)"
    assert _colourbar_axes(axes[1]).get_ylabel() == "std (degC)"
    hull = MPath(pos[ConvexHull(pos).vertices])
    for ax in axes:
        sets = [c for c in ax.collections if isinstance(c, TriContourSet)]
        assert len(sets) == 1
        verts = np.concatenate([p.vertices for p in sets[0].get_paths() if len(p.vertices)])
        # every filled point lies in the robots' convex hull (to rounding)
        assert hull.contains_points(verts, radius=1e-6).all() or \
            hull.contains_points(verts, radius=-1e-6).all()
        circled = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
        assert len(circled) == 1 and len(circled[0].get_xdata()) == 3
    labels = [t.get_text() for t in fig.legends[0].texts]
    assert labels == ["robots (N = 40)", "read robots (k = 3)"]
    out = plots.plot_estimate_map(pos, e, tmp_path / "m.png", std=std)
    assert out.stat().st_size > 1000
