"""Switching networks (SPEC §9) against the product of scipy expm per interval."""

import numpy as np
import pytest
import torch
from dense_reference import flows, gramian, minimiser, model
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import torchfield as tf

F64 = torch.float64
A = tf.from_edges([(0, 1), (1, 2)], 5)
B = tf.from_edges([(2, 3), (3, 4), (0, 4)], 5)
C = tf.chain(5)


def _dense(nets):
    return [n.dense_laplacian(F64).numpy() for n in nets]


# ------------------------------------------------------------------------- validation
@pytest.mark.parametrize("nets, times, err, match", [
    ([A, B], [0.0], ValueError, "one start time per network"),
    ([A, B], [0.5, 1.0], ValueError, r"times\[0\] must be 0"),
    ([A, B, C], [0.0, 2.0, 2.0], ValueError, "strictly increasing"),
    ([A, B], [0.0, float("nan")], ValueError, "finite"),
    ([A, tf.chain(6)], [0.0, 1.0], ValueError, "same N"),
    ([], [], TypeError, "non-empty list"),
    ([A, "B"], [0.0, 1.0], TypeError, "list of Networks"),
])
def test_bad_schedules_are_refused_by_name(nets, times, err, match):
    with pytest.raises(err, match=match):
        tf.switching(nets, times)


def test_a_schedule_is_not_batched_with_other_topologies():
    s = tf.switching([A, B], [0.0, 1.0])
    with pytest.raises(ValueError, match="one Observer per schedule"):
        tf.Observer([s, s], [0], T=2.0, rate=10.0)


def test_segments_follow_the_sample_grid():
    s = tf.switching([A, B, A], [0.0, 0.3, 0.75])  # 0.3 on a sample (rounding), 0.75 between
    segs = s.segments(10, 0.1)
    assert [(seg.a, seg.b) for seg in segs] == [(0, 2), (3, 7), (8, 10)]
    assert s.switches == 2 and tf.switching([A, A], [0.0, 1.0]).switches == 0


# ------------------------------------------------------------------ propagation and G
@pytest.mark.parametrize("propagator", ["auto", "expm", "rk4", "chebyshev"])
def test_reads_are_the_product_of_interval_exponentials(propagator):
    times = [0.0, 1.03, 2.5, 3.77]
    sched = tf.switching([A, B, C, A], times)
    obs = tf.Observer(sched, [0, 3], T=5.0, rate=10.0, propagator=propagator)
    x = torch.tensor([1.0, -2.0, 3.0, 0.5, -1.0], dtype=F64)
    Phi = flows(_dense([A, B, C, A]), times, 50, 0.1)
    ref = Phi[:, [0, 3], :] @ x.numpy()
    tol = 1e-10 if propagator == "rk4" else 1e-13
    np.testing.assert_allclose(obs.observe(x).numpy(), ref, atol=tol)
    R, W = model(_dense([A, B, C, A]), times, [0, 3], 50, 0.1)
    np.testing.assert_allclose(obs.gramian().numpy(), gramian(R, W), atol=10 * tol)


def test_adjoint_is_the_reversed_product_and_matches_autograd():
    sched = tf.switching([A, B, C], [0.0, 0.55, 1.2])
    obs = tf.Observer(sched, [1], T=2.0, rate=10.0)
    y = torch.randn(21, 1, dtype=F64, generator=torch.Generator().manual_seed(0))
    x0 = torch.randn(5, dtype=F64, generator=torch.Generator().manual_seed(1), requires_grad=True)
    J = obs.objective(x0, y, lam=0.3, adjoint=False)
    J.backward()
    np.testing.assert_allclose(obs.gradient(x0.detach(), y, lam=0.3).numpy(), x0.grad.numpy(),
                               atol=1e-13)
    # <C Phi x, r> = <x, Phi^T C^T r> for random x, r
    r = torch.randn(1, 1, 21, 1, dtype=F64, generator=torch.Generator().manual_seed(2))
    x = torch.randn(1, 1, 5, dtype=F64, generator=torch.Generator().manual_seed(3))
    lhs = float((obs.forward(x) * r).sum())
    rhs = float((x * obs.adjoint(r)).sum())
    assert lhs == pytest.approx(rhs, rel=1e-13)


def test_reconstruction_on_a_schedule_is_certified_against_the_dense_minimiser():
    times = [0.0, 1.0, 2.2]
    sched = tf.switching([A, B, C], times)
    obs = tf.Observer(sched, [0], T=4.0, rate=10.0)
    x = torch.tensor([0.3, -1.0, 2.0, 0.1, 1.5], dtype=F64)
    y = obs.observe(x, noise=0.01, generator=torch.Generator().manual_seed(4))
    R, W = model(_dense([A, B, C]), times, [0], 40, 0.1)
    for lam in (1e-3, 1e-6):
        ref = minimiser(R, W, y.numpy(), lam)
        for method in ("auto", "cg"):
            res = tf.reconstruct(obs, y, lam=lam, method=method)
            dist = np.linalg.norm(res.x0.numpy() - ref) / np.linalg.norm(ref)
            assert bool(res.converged) and dist <= float(res.error_bound) < 1e-3


def test_observable_only_through_switching_is_reconstructed_not_refused():
    # robot 0 is read; 3 and 4 reach it only after the switch: each network alone leaves
    # {3, 4} without a read robot, the union does not
    sched = tf.switching([A, B], [0.0, 2.0])
    obs = tf.Observer(sched, [0], T=6.0, rate=10.0)
    assert not bool(tf.unobservable_robots(obs).any())
    with pytest.raises(ValueError, match="no accessible"):
        tf.reconstruct(tf.Observer(A, [0], T=6.0, rate=10.0), torch.zeros(61, 1, dtype=F64))
    x = torch.tensor([1.0, 2.0, -1.0, 0.5, -0.5], dtype=F64)
    res = tf.reconstruct(obs, obs.observe(x), lam=1e-9)
    assert bool(res.converged)
    assert float((res.x0 - x).norm() / x.norm()) < 1e-3


def test_an_unread_component_of_the_union_is_refused():
    lone = tf.from_edges([(0, 1), (2, 3)], 5)  # robot 4 never linked
    sched = tf.switching([A, lone], [0.0, 1.0])
    obs = tf.Observer(sched, [0], T=3.0, rate=10.0)
    with pytest.raises(ValueError, match="no accessible"):
        tf.reconstruct(obs, torch.zeros(31, 1, dtype=F64))


def test_links_that_act_only_after_the_last_sample_do_not_make_robots_observable():
    # robots 3 and 4 meet the others only at t = 10, after the last sample at T = 6: the union
    # graph over every interval is connected, yet nothing they hold reaches robot 0 by T
    early = tf.from_edges([(0, 1), (1, 2), (3, 4)], 5)
    late = tf.from_edges([(0, 1), (1, 2), (2, 3), (3, 4)], 5)
    sched = tf.switching([early, late], [0.0, 10.0])
    assert sched.union().is_connected
    obs = tf.Observer(sched, [0], T=6.0, rate=10.0)
    assert tf.unobservable_robots(obs).tolist() == [[False, False, False, True, True]]
    x = torch.tensor([1.0, 2.0, -1.0, 0.5, -0.5], dtype=F64)
    y = obs.observe(x)
    with pytest.raises(ValueError, match=r"2 robot\(s\) \(first: \[3, 4\]\)"):
        tf.reconstruct(obs, y, lam=1e-6)
    res = tf.reconstruct(obs, y, lam=1e-6, unobservable="prior", prior=torch.full((5,), 7.0, dtype=F64))
    assert res.unobservable.tolist() == [False, False, False, True, True]
    assert res.x0[3:].tolist() == [7.0, 7.0]
    # G is exactly zero on them (the dense reference, the links up to T only)
    R, W = model(_dense([early]), [0.0], [0], 60, 0.1)
    assert np.abs(gramian(R, W)[3:]).max() == 0.0
    # read long enough, the late links count
    assert not tf.unobservable_robots(tf.Observer(sched, [0], T=12.0, rate=10.0)).any()


def test_links_in_the_wrong_time_order_carry_nothing_to_the_sensor():
    # 0-4 linked first, 3-4 later: robot 3's value reaches robot 4 only after 4 has left 0
    first = tf.from_edges([(0, 4), (1, 2)], 5)
    then = tf.from_edges([(3, 4), (0, 1), (1, 2)], 5)
    sched = tf.switching([first, then], [0.0, 1.0])
    assert sched.union().is_connected
    assert tf.unobservable_robots(tf.Observer(sched, [0], T=3.0, rate=10.0)).tolist() == \
        [[False, False, False, True, False]]
    # the other order carries it: 3-4 first, then 4-0
    back = tf.switching([then, first], [0.0, 1.0])
    assert not tf.unobservable_robots(tf.Observer(back, [0], T=3.0, rate=10.0)).any()


def _heard_by_reachability(nets, times, acc, M, h, got):
    """Independent of torchfield: Phi(t_m)'s support is the product of each interval's
    reachability (boolean powers of A + I) over the intervals that act before t_m; a robot is
    heard where some received sample's row of that support holds it."""
    n = nets[0].n
    def reach(net):
        R = np.eye(n, dtype=bool)
        for i, j in net.edges.tolist():
            R[i, j] = R[j, i] = True
        for _ in range(n):
            R = (R.astype(int) @ R.astype(int)) > 0
        return R
    ends = [*times[1:], np.inf]
    heard = np.zeros(n, dtype=bool)
    for m in range(M + 1):
        t, S = m * h, np.eye(n, dtype=bool)
        for net, t0, t1 in zip(nets, times, ends):
            if t > t0:  # the interval acts for a positive time before t_m
                S = (reach(net).astype(int) @ S.astype(int)) > 0
        for a, robot in enumerate(acc):
            if got[m, a]:
                heard |= S[robot]
    return heard


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), switches=st.integers(1, 4), n=st.integers(3, 7))
def test_unobservable_robots_match_the_reachability_of_a_time_ordered_walk(seed, switches, n):
    rng = np.random.default_rng(seed)
    nets = [tf.random_geometric(n, 0.5, seed=int(rng.integers(1 << 30)), connected=False)
            for _ in range(switches + 1)]
    # switches on the grid (h = 1/8 is exact) and between samples, some after T
    times = [0.0, *np.sort(rng.choice(np.arange(1, 40) / 16, switches, replace=False))]
    acc = sorted(rng.choice(n, size=int(rng.integers(1, 3)), replace=False).tolist())
    assume(any(net.num_edges for net in nets))  # an observer needs some link
    M, h = 16, 0.125
    got = rng.random((M + 1, len(acc))) < 0.6
    got[rng.integers(M + 1), 0] = True  # something is received
    obs = tf.Observer(tf.switching(nets, times), acc, T=M * h, rate=1 / h, mask=torch.from_numpy(got))
    ref = _heard_by_reachability(nets, times, acc, M, h, got)
    assert tf.unobservable_robots(obs)[0].numpy().tolist() == (~ref).tolist()


def test_schedules_with_lost_samples_and_an_edgeless_interval():
    empty = tf.from_edges(np.zeros((0, 2), dtype=int), 5, allow_empty=True)
    times = [0.0, 0.8, 1.5]
    sched = tf.switching([C, empty, B], times)
    obs = tf.Observer(sched, [0, 2], T=3.0, rate=10.0)
    lost = torch.rand(31, 2, generator=torch.Generator().manual_seed(5)) < 0.3
    x = torch.linspace(-1, 1, 5, dtype=F64)
    y = obs.observe(x)
    y[lost] = float("nan")
    R, W = model(_dense([C, empty, B]), times, [0, 2], 30, 0.1, (~lost).numpy())
    ref = minimiser(R, W, y.numpy(), 1e-4)
    res = tf.reconstruct(obs, y, lam=1e-4)
    np.testing.assert_allclose(res.x0.numpy(), ref, rtol=1e-9, atol=1e-12)
    post = tf.posterior(obs, y, lam=1e-4, sigma=0.1, noise="iid")
    Ainv = np.linalg.inv(gramian(R, W) + 1e-4 * np.eye(5))
    cov = 0.01 * Ainv @ (gramian(R, W * W) + 1e-4 * 0.1 * np.eye(5)) @ Ainv
    np.testing.assert_allclose(post.std.numpy(), np.sqrt(np.diag(cov)), rtol=1e-8)


def test_product_error_adds_the_intervals():
    sched = tf.switching([A, B], [0.0, 1.0])
    obs = tf.Observer(sched, [0], T=3.0, rate=10.0, propagator="expm")
    P = obs.propagator
    parts = [p.product_error(seg.t1 - seg.t0 + 0.1) for seg, p in
             zip(P.segments, [P._props[id(A)], P._props[id(B)]])]
    assert P.product_error(3.0) == pytest.approx(sum(parts)) and sum(parts) > 0


def test_lam_rules_on_a_schedule_match_the_dense_curve():
    times = [0.0, 1.0]
    sched = tf.switching([A, B], times)
    obs = tf.Observer(sched, [0, 2], T=3.0, rate=10.0)
    y = obs.observe(torch.tensor([1.0, 0.0, -1.0, 2.0, 0.5], dtype=F64), noise=0.05,
                    generator=torch.Generator().manual_seed(6))
    lams = torch.logspace(-6, 0, 13, dtype=F64)
    choice = tf.choose_lam(obs, y, rule="discrepancy", sigma=0.05, lams=lams)
    R, W = model(_dense([A, B]), times, [0, 2], 30, 0.1)
    target = 0.05 ** 2 * W.sum()
    rho = []
    for lam in lams.numpy():
        r = np.einsum("mak,k->ma", R, minimiser(R, W, y.numpy(), lam)) - y.numpy()
        rho.append(float((W * r * r).sum()))
    ok = [lam for lam, v in zip(lams.numpy(), rho) if v <= target]
    assert float(choice.lam) == pytest.approx(max(ok))


# ------------------------------------------------------------------------ property test
@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), switches=st.integers(1, 4), n=st.integers(3, 7))
def test_random_schedules_agree_with_the_dense_reference(seed, switches, n):
    rng = np.random.default_rng(seed)
    nets = [tf.random_geometric(n, 0.7, seed=int(rng.integers(1 << 30)), connected=False)
            for _ in range(switches + 1)]
    times = [0.0, *np.sort(rng.uniform(0.05, 1.9, switches)).round(6)]
    if len(set(times)) < len(times):
        return
    sched = tf.switching(nets, times)
    acc = [0]
    obs = tf.Observer(sched, acc, T=2.0, rate=10.0)
    R, W = model(_dense(nets), times, acc, 20, 0.1)
    x = rng.normal(size=n)
    np.testing.assert_allclose(obs.observe(torch.tensor(x)).numpy(), R @ x, atol=1e-12)
    np.testing.assert_allclose(obs.gramian().numpy(), gramian(R, W), atol=1e-12)


def test_closed_form_schedule_gramian_matches_the_probe_and_the_reference():
    empty = tf.from_edges([], 5, allow_empty=True)
    times = [0.0, 0.85, 1.5, 2.0]
    nets = [C, empty, B, A]
    obs = tf.Observer(tf.switching(nets, times), [0, 2], T=6.0, rate=10.0)
    closed = obs.propagator.gramian(obs.M)
    assert closed is not None  # few intervals: the closed form is the cheaper route
    R, W = model(_dense(nets), times, [0, 2], 60, 0.1)
    np.testing.assert_allclose(closed[0].numpy(), gramian(R, W), atol=1e-13)
    masked = obs.masked(torch.ones(61, 2, dtype=torch.bool))  # the probe: every sample, masked
    np.testing.assert_allclose(masked.gramian().numpy(), gramian(R, W), atol=1e-13)


def test_lattice_intervals_take_the_lattice_transforms():
    g = tf.grid(5)
    cut = tf.from_edges(g.edges[g.edges[:, 0] != 12], 25, positions=g.positions)  # robot 12 fails
    times = [0.0, 1.55]
    a = tf.Observer(tf.switching([g, cut], times), [0, 24], T=3.0, rate=10.0, propagator="spectral")
    assert "spectral" in a.propagator_name
    x = torch.linspace(-1, 1, 25, dtype=F64)
    R, _ = model(_dense([g, cut]), times, [0, 24], 30, 0.1)
    np.testing.assert_allclose(a.observe(x).numpy(), R @ x.numpy(), atol=1e-12)
