"""The band route of the lam rules (torchfield/normal/band.py, SPEC §7): G's eigenvalues and
the data sums b^T (G + lam I)^-j b from one Householder reduction (to tridiagonal form by
LAPACK, or to band form by panels), against numpy on the dense Gramian summed by scipy's
expm, and choose_lam against the exact route."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from dense_reference import sampled_gramian, sampled_rhs

import torchfield as tf
import torchfield.plan as tfplan
from torchfield import noise
from torchfield.noise import _data, choose_lam, resolve_route, route_reason
from torchfield.normal import band
from torchfield.normal.band import BandSpectrum

F64 = torch.float64
EPS = float(torch.finfo(F64).eps)
RULES = ("gcv", "discrepancy", "lcurve", "evidence")


def _case(net, acc, T=6.0, fields=3, propagator="auto", seed=0):
    obs = tf.Observer(net, acc, T=T, rate=10.0, propagator=propagator)
    gen = torch.Generator().manual_seed(seed)
    # smooth fields (a bump, shifted and scaled) with noise: the rules' optima lie inside the grid
    x = tf.gaussian_field(net.positions) * (1 + torch.arange(fields, dtype=F64))[:, None] + \
        0.1 * torch.randn(fields, 1, generator=gen, dtype=F64)
    y = obs.observe(x, noise=1e-2, generator=gen)
    return obs, y


@pytest.fixture(params=["tridiagonal", "panels"])
def reduction(request, monkeypatch):
    """Both reductions at small N: LAPACK's tridiagonal one, and the panels to a band of 3."""
    if request.param == "panels":
        monkeypatch.setattr(band, "BAND_MIN_N", 1)
        monkeypatch.setattr(band, "BAND_WIDTH", 3)
    return request.param


@pytest.mark.parametrize("form", ["modal", "dense", "rows"])
def test_eigenvalues_and_data_sums_match_the_dense_gramian(form, reduction):
    """Against G and b summed sample by sample from scipy's expm (independent of torchfield)."""
    if form == "rows":
        net, acc = tf.grid(6, 5), list(range(6))  # the first row: whole rows, 5 blocks of 6
    else:
        net, acc = tf.grid(6, 5), [0, 7, 13, 22, 29]
    obs, y = _case(net, acc, propagator="eigh" if form == "dense" else "auto")
    ne = obs.normal_equations(0.0, form)
    assert ne.form == form and (ne.nb > 1) == (form == "rows")
    b, _, _, _ = _data(obs, y, None, ne)
    ts = BandSpectrum(ne, b)
    # the rows form's blocks (6 x 6) are too small for panels of 3: tridiagonal
    assert ts.width == (3 if reduction == "panels" and form != "rows" else 1)
    L = net.dense_laplacian().numpy()
    G = sampled_gramian(L, acc, obs.T, obs.rate)
    g_ref = np.linalg.eigvalsh(G)
    np.testing.assert_allclose(np.sort(ts.g[0].numpy()), g_ref, rtol=0, atol=1e-12 * g_ref[-1])
    lams = torch.logspace(-5, 1, 7, dtype=F64)
    S = ts.grid_sums(lams, (1, 2, 3, 4))
    for f in range(y.shape[0]):
        bf = sampled_rhs(L, acc, obs.T, obs.rate, y[f].numpy())
        np.testing.assert_allclose(b[0, f].numpy(), bf, rtol=1e-10, atol=1e-12 * np.abs(bf).max())
        for i, lam in enumerate(lams.tolist()):
            x1 = np.linalg.solve(G + lam * np.eye(len(G)), bf)
            x2 = np.linalg.solve(G + lam * np.eye(len(G)), x1)
            ref = {1: bf @ x1, 2: x1 @ x1, 3: x1 @ x2, 4: x2 @ x2}
            for p in (1, 2, 3, 4):
                # the conditioning of G + lam I sets the rounding: ||G|| / lam eps
                tol = 1e-13 * max(1.0, g_ref[-1] / lam)
                assert abs(float(S[p][0, f, i]) - ref[p]) <= tol * abs(ref[p]), (form, p, lam)
    # one lam per field and point: the same sums
    per = ts.field_sums(lams[[1, 4]].expand(1, y.shape[0], 2).contiguous(), (1, 2))
    for p in (1, 2):
        torch.testing.assert_close(per[p], S[p][:, :, [1, 4]], rtol=1e-13, atol=0)


def test_topologies_are_reduced_separately(reduction):
    nets = [tf.grid(5), tf.chain(25)]
    obs = tf.Observer(nets, [0, 12, 24], T=5.0, rate=10.0)
    y = obs.observe(torch.randn(2, 4, 25, dtype=F64, generator=torch.Generator().manual_seed(3)))
    ne = obs.normal_equations(0.0, "matrix")
    b, _, _, _ = _data(obs, y, None, ne)
    ts = BandSpectrum(ne, b)
    for gi, net in enumerate(nets):
        G = sampled_gramian(net.dense_laplacian().numpy(), [0, 12, 24], 5.0, 10.0)
        g_ref = np.linalg.eigvalsh(G)
        np.testing.assert_allclose(np.sort(ts.g[gi].numpy()), g_ref, atol=1e-12 * g_ref[-1])
        S = ts.grid_sums(torch.tensor([1e-3], dtype=F64), (1,))[1]
        for f in range(4):
            bf = b[gi, f].numpy()
            assert float(S[gi, f, 0]) == pytest.approx(bf @ np.linalg.solve(G + 1e-3 * np.eye(25), bf),
                                                        rel=1e-11)


@pytest.mark.parametrize("rule", RULES)
def test_choose_lam_matches_the_exact_route(rule, reduction):
    obs, y = _case(tf.grid(7), [0, 9, 17, 30, 41, 48], T=8.0, fields=3)
    gmax = float(np.linalg.eigvalsh(sampled_gramian(tf.grid(7).dense_laplacian().numpy(),
                                                    obs.accessible, 8.0, 10.0))[-1])
    sig = 1e-2 if rule == "discrepancy" else None
    lams = np.logspace(-7, 0, 22)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an unmet field: the same fallback
        for grid in (lams, None):  # on a given grid, and refined off the default one
            ex = choose_lam(obs, y, rule, sigma=sig, lams=grid, prior="consensus", route="exact")
            tri = choose_lam(obs, y, rule, sigma=sig, lams=grid, prior="consensus",
                             route="band")
            assert tri.info["route"] == "band" and ex.info["route"] == "exact"
            assert torch.equal(tri.index, ex.index)
            # Both are exact to rounding, which relative to lam is eps ||G|| / lam: the default
            # grid reaches 1e-14, where that is 1e-2
            rel = 1e-9 + 100 * EPS * gmax / ex.lams
            for name in ("curve", "rho"):
                a, b = getattr(tri, name), getattr(ex, name)
                ok = torch.isfinite(b)
                # the curvature: also to 1e-6 of its peak (it differences S3 and S4)
                peak = 1e-6 * float(b[ok].abs().max()) if rule == "lcurve" else 0.0
                bad = ((a - b).abs() > rel * b.abs() + peak + 1e-300) & ok
                assert not bad.any(), (name, int(bad.sum()))
            assert ((tri.dof - ex.dof).abs() <= rel * ex.dof).all()
            if grid is not None:
                torch.testing.assert_close(tri.lam, ex.lam, rtol=0, atol=0)
            else:
                _same_choice(obs, y, tri, ex, sigma=sig, prior="consensus")


def _same_choice(obs, y, a, b, **kw):
    """Two refined choices of one rule agree as optima: a minimum found by golden section (or a
    root by bisection) moves by ~(rounding / curvature)^(1/2) where the curve is flat, so the
    lams agree to 1e-4 and the exact route's curve at the two to 1e-8."""
    torch.testing.assert_close(a.lam, b.lam, rtol=1e-4, atol=0)
    for f in range(a.lam.numel()):
        both = torch.stack([a.lam.reshape(-1)[f], b.lam.reshape(-1)[f]])
        yf = y.reshape(-1, *y.shape[-2:])[f]
        rule, args = a.rule, kw
        if rule == "discrepancy" and bool(a.info["unmet"].reshape(-1)[f]):
            rule, args = "gcv", {k: v for k, v in kw.items() if k != "sigma"}  # its fallback
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tf.ModelWarning)  # two candidates: "the smallest"
            c = choose_lam(obs, yf, rule, lams=both, route="exact", **args).curve
        assert float(c[0]) == pytest.approx(float(c[1]), rel=1e-8, abs=1e-14), (rule, f)


def test_lost_samples_and_a_rank_deficient_gramian(reduction):
    """One mask shared by the fields (the masked modal form); and a G with N - rank eigenvalues
    that are 0 up to rounding (a single sensor on a short series): the solves stay positive."""
    net = tf.grid(5)
    obs, y = _case(net, [0, 12, 24], T=4.0, fields=2)
    mask = torch.rand(obs.M + 1, 3, generator=torch.Generator().manual_seed(5)) > 0.3
    y = torch.where(mask, y, torch.full_like(y, float("nan")))
    ex = choose_lam(obs, y, "gcv", route="exact")
    tri = choose_lam(obs, y, "gcv", route="band")
    _same_choice(obs.masked(mask), y, tri, ex)
    thin = tf.Observer(tf.chain(30), [0], T=0.5, rate=10.0)
    yt = thin.observe(torch.linspace(0, 1, 30, dtype=F64))
    lams = np.logspace(-14, -2, 13)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tf.ModelWarning)  # noiseless: the grid's low end
        ex = choose_lam(thin, yt, "gcv", lams=lams, route="exact")
        tri = choose_lam(thin, yt, "gcv", lams=lams, route="band")
    # the two treat the rounding-sized eigenvalues differently (clamped / shifted): agreement
    # to that rounding relative to lam, eps ||G|| / lam of the data's ||r0||^2
    gmax = float(np.linalg.eigvalsh(sampled_gramian(tf.chain(30).dense_laplacian().numpy(), [0],
                                                    0.5, 10.0))[-1])
    r0sq = float(ex.rho.max())
    tol = 1e-9 * ex.rho + 100 * EPS * gmax / torch.as_tensor(lams) * r0sq
    assert ((tri.rho - ex.rho).abs() <= tol).all()


def test_auto_takes_it_beyond_the_matrix_limit_where_kernel_svd_does_not_apply(monkeypatch):
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 16)
    many, y = _case(tf.grid(6), list(range(0, 36, 2)), T=8.0, fields=1)  # r k >= N
    few, _ = _case(tf.grid(6), [0], T=8.0, fields=1)
    r = many.normal_equations(0.0, "kernel").rank
    assert r * many.k >= many.n and r * few.k < few.n
    assert resolve_route(many, "auto", rules_only=True) == "band"
    assert "band form" in route_reason(many, "auto", rules_only=True)
    assert resolve_route(many, "auto") == "lowrank"  # the posterior needs eigenvectors
    assert resolve_route(few, "auto", rules_only=True) == "kernel-svd"
    choice = choose_lam(many, y, "gcv")
    assert choice.info["route"] == "band" and "r k" in choice.info["route_reason"]
    _same_choice(many, y, choice, choose_lam(many, y, "gcv", route="exact"))
    monkeypatch.setattr(tfplan, "_fits", lambda nbytes, device=None: False)  # the modal G does not fit
    assert resolve_route(many, "auto", rules_only=True) == "lowrank"


def test_the_posterior_refuses_it_by_name():
    obs, y = _case(tf.grid(4), [0, 5], T=3.0, fields=1)
    with pytest.raises(ValueError, match="band.*lam rules.*eigenvectors"):
        tf.posterior(obs, y, lam=1e-3, sigma=1e-2, route="band")
    with pytest.raises(ValueError, match="band"):
        noise.spectral_data(obs, y, route="band")
    ne = obs.normal_equations(0.0, "kernel")
    with pytest.raises(ValueError, match="needs G as a matrix"):
        BandSpectrum(ne, torch.zeros(1, 1, obs.n, dtype=F64))


def test_auto_leaves_it_where_the_memory_limit_refuses_the_modal_form(monkeypatch):
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 16)
    obs, y = _case(tf.grid(6), list(range(0, 36, 2)), T=8.0, fields=1)
    square = 8 * obs.n * obs.n
    monkeypatch.setenv("TORCHFIELD_MEMORY_LIMIT", str(int(2.5 * square)))  # under the form's 3 N^2
    assert resolve_route(obs, "auto", rules_only=True) == "lowrank"
    monkeypatch.setenv("TORCHFIELD_MEMORY_LIMIT", str(int(3.5 * square)))
    assert resolve_route(obs, "auto", rules_only=True) == "band"
    assert choose_lam(obs, y, "gcv").info["route"] == "band"  # and the route then runs


def test_reconstruct_with_a_rule_solves_without_an_eigendecomposition(monkeypatch):
    """Beyond the matrix limit the rule takes the band route; each field is then solved by a
    Cholesky factorisation of G + lam I at its own lam, certified, no eigendecomposition."""
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 16)
    obs, y = _case(tf.grid(6), list(range(0, 36, 2)), T=8.0, fields=3)
    res = tf.reconstruct(obs, y, lam="gcv")
    assert res.info["route"] == "direct/modal" and bool(res.converged.all())
    assert "eigh" not in obs.astype(F64).normal_equations(0.0, "matrix")._cache
    L = tf.grid(6).dense_laplacian().numpy()
    G = sampled_gramian(L, obs.accessible, obs.T, obs.rate)
    for f in range(3):
        lam = float(res.lam[f])
        ref = np.linalg.solve(G + lam * np.eye(obs.n), sampled_rhs(L, obs.accessible, obs.T,
                                                                   obs.rate, y[f].numpy()))
        err = np.linalg.norm(res.x0[f].numpy() - ref) / np.linalg.norm(ref)
        assert err <= float(res.error_bound[f]) + 1e-12 and float(res.error_bound[f]) < 1e-6
