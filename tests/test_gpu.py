"""CUDA tests: every core path on a CUDA observer agrees with the same path on the CPU.

Run on a machine with a CUDA build of torch: ``python -m pytest -m gpu`` (or
``python scripts/gpu_check.py``). Without CUDA every test here is skipped. Every comparison
moves the CUDA result to the CPU first, in the dtype of the CPU reference.
"""

import warnings

import pytest
import torch
from conftest import requires_cuda

import torchfield as tf
from torchfield.observability import gramian, observability_metrics

DEV = "cuda"
pytestmark = [pytest.mark.gpu]


def _problem(prop="spectral", T=5.0, dtype=torch.float64, l=6, rows=2, device=DEV):
    net = tf.grid(l)
    return tf.Observer(net, net.first(rows * l), T=T, rate=10.0, propagator=prop, dtype=dtype,
                       device=device)


def _fields(n, B=3, dtype=torch.float64):
    g = torch.Generator().manual_seed(1)
    return torch.randn(B, n, generator=g, dtype=dtype)


def _on(t, device=DEV):
    return torch.device(device).type == t.device.type


def _rel(a, b):
    a, b = a.detach().cpu().double(), b.detach().cpu().double()
    return float(((a - b).norm(dim=-1) / b.norm(dim=-1)).max())


# ----------------------------------------------------------------------------- gradients
@requires_cuda
@pytest.mark.parametrize("prop", ["spectral", "eigh", "expm", "chebyshev"])
def test_gradient_adjoint_matches_autograd_and_cpu(prop):
    oc = _problem(prop)
    o = _problem(prop, device="cpu")
    x_true = _fields(oc.n)
    y = o.observe(x_true)
    x = (0.3 * _fields(oc.n, B=3)).to(DEV)
    yc = y.to(DEV)
    g_hand = oc.gradient(x, yc, lam=1e-3)
    assert _on(g_hand) and g_hand.dtype == torch.float64
    xa = x.clone().requires_grad_(True)
    J = oc.objective(xa, yc, lam=1e-3, adjoint=False).sum()  # autograd through the sweep
    (g_auto,) = torch.autograd.grad(J, xa)
    assert _on(g_auto)
    assert torch.allclose(g_hand, g_auto, rtol=1e-10, atol=1e-12 * float(g_auto.abs().max()))
    # the adjoint backward of objective() on CUDA is the same gradient
    xb = x.clone().requires_grad_(True)
    oc.objective(xb, yc, lam=1e-3).sum().backward()
    assert torch.allclose(xb.grad, g_hand, rtol=1e-12, atol=1e-14 * float(g_hand.abs().max()))
    g_cpu = o.gradient(x.cpu(), y, lam=1e-3)
    assert torch.allclose(g_hand.cpu(), g_cpu, rtol=1e-9, atol=1e-11 * float(g_cpu.abs().max()))


@requires_cuda
def test_gradient_float32_cuda_matches_float64_cpu():
    oc = _problem("spectral", dtype=torch.float32)
    o = _problem("spectral", device="cpu")
    x_true = _fields(o.n)
    y = o.observe(x_true)
    x = 0.3 * _fields(o.n)
    g32 = oc.gradient(x.float().to(DEV), y.float().to(DEV), lam=1e-3)
    assert _on(g32) and g32.dtype == torch.float32
    g64 = o.gradient(x, y, lam=1e-3)
    assert _rel(g32, g64) < 1e-5


# ------------------------------------------------------------------------------- solvers
SOLVER_CASES = {  # method -> (options, agreement CUDA vs CPU, distance to x* bound)
    "auto": ({}, 1e-9, 1e-8),
    "cg": ({}, 1e-8, 1e-8),
    "direct": ({}, 1e-9, 1e-8),
    "lbfgs": ({"max_iter": 300}, 1e-3, 1e-4),
    "adam": ({"max_iter": 200}, 1e-6, None),  # not converged in 200 steps: agreement only
}


@requires_cuda
@pytest.mark.parametrize("method", sorted(SOLVER_CASES))
def test_solver_on_cuda_matches_cpu(method):
    opts, agree, to_exact = SOLVER_CASES[method]
    oc = _problem("spectral", T=10.0)
    o = _problem("spectral", T=10.0, device="cpu")
    net = o.network
    x0 = torch.stack([tf.gaussian_field(net.positions), tf.gaussian_field(net.positions).flip(0)])
    y = o.observe(x0)
    lam = 1e-3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tf.AccuracyWarning)
        rc = tf.reconstruct(oc, y.to(DEV), lam, method=method, **opts)
        r = tf.reconstruct(o, y, lam, method=method, **opts)
    x_star = tf.reconstruct(o, y, lam, method="direct").x0
    assert _on(rc.x0) and rc.x0.dtype == torch.float64
    # diagnostics live on the observer's device
    for t in (rc.iterations, rc.converged, rc.residual, rc.error_bound, rc.objective):
        assert _on(t), t.device
    assert rc.route == r.route
    assert rc.iterations.shape == rc.converged.shape == (2,)
    assert _rel(rc.x0, r.x0) < agree
    if to_exact is not None:
        assert _rel(rc.x0, x_star) < to_exact
    if method in ("auto", "cg", "direct"):
        assert bool(rc.converged.all())
        assert bool((rc.error_bound.cpu() >= 0).all())
    # the certificate holds on CUDA too
    d = (rc.x0.cpu() - x_star).norm(dim=-1) / x_star.norm(dim=-1)
    assert bool((d <= rc.error_bound.cpu().double() + 1e-12).all())
    if method == "adam":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tf.AccuracyWarning)
            start = tf.reconstruct(o, y, lam, method="adam", max_iter=1).objective
        assert bool((rc.objective.cpu() < start).all())


@requires_cuda
def test_float32_refinement_on_cuda_paper_case():
    """grid(10), the first 30 robots, lam = 1e-6: float32 products, float64 residuals."""
    net = tf.grid(10)
    o64 = tf.Observer(net, net.first(30), T=50.0, rate=10.0)
    x0 = tf.gaussian_field(net.positions)
    y = o64.observe(x0)
    x_star = tf.reconstruct(o64, y, 1e-6, method="direct").x0
    o32 = tf.Observer(net, net.first(30), T=50.0, rate=10.0, dtype=torch.float32, device=DEV)
    for method in ("auto", "cg"):
        res = tf.reconstruct(o32, y.float().to(DEV), 1e-6, method=method)
        assert res.route.endswith("+refine")
        assert res.x0.dtype == torch.float32 and _on(res.x0)
        assert _on(res.iterations) and _on(res.converged)
        assert bool(res.converged.all())
        assert _rel(res.x0, x_star) < 1e-6
        assert float(res.error_bound) < 1e-6


# -------------------------------------------------------------------------- forms of G
@requires_cuda
@pytest.mark.parametrize("form", ["sweep", "kernel", "dense", "modal", "rows"])
def test_normal_equation_forms_on_cuda_match_cpu(form):
    oc = _problem("spectral", T=10.0)
    o = _problem("spectral", T=10.0, device="cpu")
    lam = 1e-4
    nec, ne = oc.normal_equations(lam, form), o.normal_equations(lam, form)
    assert nec.form == ne.form == form
    v = _fields(o.n, B=2)[None]  # (G=1, B=2, N)
    mc = nec.matvec(v.to(DEV))
    assert _on(mc)
    m = ne.matvec(v)
    scale = float(m.abs().max())
    assert torch.allclose(mc.cpu(), m, rtol=1e-10, atol=1e-12 * scale)
    # the right-hand side from data
    y = o.observe(_fields(o.n, B=2))[None]
    assert torch.allclose(nec.rhs(y.to(DEV)).cpu(), ne.rhs(y), rtol=1e-10, atol=1e-12)
    if form in ("sweep", "kernel"):
        with pytest.raises(NotImplementedError):
            nec.solve(v.to(DEV))
        return
    sc = nec.solve(mc)  # (G + lam I)^-1 (G + lam I) v = v
    assert _on(sc)
    assert _rel(sc[0], v[0]) < 1e-6
    assert _rel(sc[0], ne.solve(m)[0]) < 1e-8
    gc, Uc = nec.eigh()
    assert _on(gc) and _on(Uc)
    g = ne.eigvalsh()
    gmax = float(g.abs().max())
    assert torch.allclose(nec.eigvalsh().cpu(), g, atol=1e-10 * gmax)
    idc = nec.inverse_diagonal()
    assert _on(idc)
    assert torch.allclose(idc.cpu(), ne.inverse_diagonal(), rtol=1e-7)
    # project / unproject round trip in the CUDA eigenbasis
    assert _rel(nec.unproject(nec.project(v.to(DEV)))[0], v[0]) < 1e-12


# ------------------------------------------------------------------- topology batches
@requires_cuda
def test_select_on_cuda_topology_batch():
    nets = [tf.chain(36), tf.grid(6), tf.ring(36)]
    acc = torch.arange(12)
    oc = tf.Observer(nets, acc, T=10.0, device=DEV)
    x = _fields(36, B=2)
    yb = oc.observe(x.to(DEV)[None].expand(3, -1, -1))
    assert yb.shape == (3, 2, oc.M + 1, 12) and _on(yb)
    for g, net in enumerate(nets):
        og = oc.select(g)
        assert not og.batched and og.device.type == torch.device(DEV).type
        ref = tf.Observer(net, acc, T=10.0)
        y1 = og.observe(x.to(DEV))
        assert _on(y1)
        assert torch.allclose(y1.cpu(), ref.observe(x), atol=1e-11)
        assert torch.allclose(yb[g].cpu(), y1.cpu(), atol=1e-12)
        res = tf.reconstruct(og, y1, 1e-4)
        assert _on(res.x0) and _on(res.iterations) and _on(res.converged)
        assert bool(res.converged.all())
        x_star = tf.reconstruct(ref, ref.observe(x), 1e-4, method="direct").x0
        assert _rel(res.x0, x_star) < 1e-8
    # the batch solved at once agrees with the selected ones
    resb = tf.reconstruct(oc, yb, 1e-4)
    assert resb.x0.shape == (3, 2, 36) and _on(resb.converged)
    for g in range(3):
        assert _rel(resb.x0[g], tf.reconstruct(oc.select(g), yb[g], 1e-4).x0) < 1e-8


# -------------------------------------------------------------------------- observability
@requires_cuda
@pytest.mark.parametrize("prop", ["spectral", "chebyshev"])
def test_observability_on_cuda_matches_cpu(prop):
    oc = _problem(prop, T=10.0)
    o = _problem(prop, T=10.0, device="cpu")
    W, Wc = gramian(o), gramian(oc)
    assert _on(Wc)
    assert torch.allclose(Wc.cpu(), W, atol=1e-10 * float(W.abs().max()))
    G, Gc = gramian(o, sampled=True), gramian(oc, sampled=True)
    assert _on(Gc)
    assert torch.allclose(Gc.cpu(), G, atol=1e-10 * float(G.abs().max()))
    mc, m = observability_metrics(oc, lam=1e-4), observability_metrics(o, lam=1e-4)
    assert set(mc) == set(m)
    for key in ("W_trace", "W_lambda_max", "G_trace", "G_lambda_max", "G_lambda_min", "G_logdet"):
        assert mc[key] == pytest.approx(m[key], rel=1e-8), key
    for key in ("G_rank", "G_effective_rank", "G_resolved"):
        assert mc[key] == m[key], key


@requires_cuda
@pytest.mark.parametrize("rule", ["gcv", "discrepancy", "lcurve", "evidence"])
def test_lam_rules_and_posterior_on_cuda_match_cpu(rule):
    net = tf.grid(6)
    x = tf.gaussian_field(net.positions)
    res = {}
    for dev in ("cpu", DEV):
        obs = tf.Observer(net, net.first(12), T=5.0, device=dev)
        y = obs.observe(x.to(dev), noise=0.01, generator=torch.Generator().manual_seed(1))
        choice = tf.choose_lam(obs, y, rule=rule, sigma=0.01)
        post = tf.posterior(obs, y, choice.lam, 0.01)
        assert post.std.device.type == torch.device(dev).type
        res[dev] = (float(choice.lam), post.std.cpu(), post.mean.cpu())
    assert res[DEV][0] == pytest.approx(res["cpu"][0], rel=1e-6)
    assert _rel(res[DEV][1], res["cpu"][1]) <= 1e-8 and _rel(res[DEV][2], res["cpu"][2]) <= 1e-8


@requires_cuda
def test_lowrank_route_on_cuda_matches_cpu():
    net = tf.grid(8)
    x = tf.gaussian_field(net.positions)
    res = {}
    for dev in ("cpu", DEV):
        obs = tf.Observer(net, [0, 9, 21, 38, 50, 63], T=10.0, device=dev)
        y = obs.observe(x.to(dev), noise=0.01, generator=torch.Generator().manual_seed(2))
        choice = tf.choose_lam(obs, y, rule="gcv", route="lowrank")
        post = tf.posterior(obs, y, 1e-3, 0.01, route="lowrank")
        assert post.std.device.type == torch.device(dev).type and choice.info["route"] == "lowrank"
        res[dev] = (float(choice.lam), post.std.cpu(), post.mean.cpu(), float(post.std_error.max()))
    assert res[DEV][0] == pytest.approx(res["cpu"][0], rel=1e-4)
    assert _rel(res[DEV][1], res["cpu"][1]) <= 2 * max(res["cpu"][3], res[DEV][3])
    assert _rel(res[DEV][2], res["cpu"][2]) <= 1e-8


@requires_cuda
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_lost_samples_on_cuda_match_the_cpu(dtype):
    net = tf.grid(6)
    acc = net.first(12)
    X = _fields(36, B=2)
    y = tf.Observer(net, acc, T=5.0, rate=10.0).observe(X)
    lost = torch.rand(y.shape, generator=torch.Generator().manual_seed(3)) < 0.3
    y[lost] = float("nan")
    ref = tf.reconstruct(tf.Observer(net, acc, T=5.0, rate=10.0), y[0], lam=1e-4)
    obs = tf.Observer(net, acc, T=5.0, rate=10.0, dtype=dtype, device=DEV)
    got = tf.reconstruct(obs, y[0].to(DEV, dtype), lam=1e-4)  # one mask: the dense route
    assert _on(got.x0) and bool(got.converged)
    assert _rel(got.x0, ref.x0) < (1e-10 if dtype == torch.float64 else 1e-5)
    both = tf.reconstruct(obs, y.to(DEV, dtype), lam=1e-4, method="cg")  # per-field masks
    for b in range(2):
        one = tf.reconstruct(tf.Observer(net, acc, T=5.0, rate=10.0), y[b], lam=1e-4)
        assert _rel(both.x0[b], one.x0) < (1e-9 if dtype == torch.float64 else 1e-4)


@requires_cuda
def test_switching_networks_on_cuda_match_the_cpu():
    a, b = tf.grid(5), tf.watts_strogatz(tf.grid(5), 0.3, seed=2)
    sched = tf.switching([a, b, a], [0.0, 1.25, 3.0])
    x = _fields(25, B=2)
    cpu = tf.Observer(sched, a.first(5), T=5.0, rate=10.0)
    gpu = tf.Observer(sched, a.first(5), T=5.0, rate=10.0, device=DEV)
    y = cpu.observe(x)
    assert _rel(gpu.observe(x.to(DEV)).flatten(1), y.flatten(1)) < 1e-12
    ref = tf.reconstruct(cpu, y, lam=1e-4)
    got = tf.reconstruct(gpu, y.to(DEV), lam=1e-4)
    assert _on(got.x0) and bool(got.converged.all()) and _rel(got.x0, ref.x0) < 1e-10
