"""Sensor placement on lossy links and switching networks (SPEC §8, §9).

References are independent of torchfield: per-robot Gramians from scipy ``expm`` per interval
(tests/dense_reference.py), summed over the received samples with numpy, the best k-set by
enumerating all of them.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from dense_reference import flows

import torchfield as tf
from torchfield.placement import place_sensors, placement_criterion

T, RATE, LAM = 5.0, 10.0, 1e-6
M = round(T * RATE)
EPS = np.finfo(float).eps


def _schedule():
    """Eight robots: a chain, then a ring-like rewiring, then the chain again."""
    a = tf.chain(8)
    b = tf.from_edges([(0, 4), (1, 5), (2, 6), (3, 7), (0, 7), (2, 3)], 8, name="rewired")
    return tf.switching([a, b, a], [0.0, 1.5, 3.2])


def _mask(n, seed=0, loss=0.35):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(M + 1, n, generator=g) >= loss


def _shares(sched_or_net, mask=None, scale=1.0):
    """Per-robot Gramians G_i (N, N, N): numpy sums of scipy expm flows over received samples."""
    nets = sched_or_net.networks if hasattr(sched_or_net, "networks") else [sched_or_net]
    times = sched_or_net.times if hasattr(sched_or_net, "times") else [0.0]
    Ls = [net.dense_laplacian().numpy() for net in nets]
    Phi = flows(Ls, list(times), M, 1.0 / RATE)  # (M+1, N, N)
    w = np.full(M + 1, 1.0 / RATE)
    w[0] = w[-1] = 0.5 / RATE
    W = np.repeat(w[:, None], Phi.shape[1], 1) * scale
    if mask is not None:
        W = W * np.asarray(mask, dtype=float)
    return np.einsum("mia,mi,mib->iab", Phi, W, Phi)


def _values(Gi, sets, criterion, lam=LAM):
    A = Gi[np.asarray(sets)].sum(1) + lam * np.eye(Gi.shape[1])
    ev = np.linalg.eigvalsh(A)
    return {"dopt": np.log(ev).sum(-1), "aopt": (1 / ev).sum(-1), "eopt": ev[:, 0]}[criterion]


def _best(Gi, k, criterion):
    sets = np.array(list(itertools.combinations(range(Gi.shape[0]), k)))
    v = _values(Gi, sets, criterion)
    j = int(np.argmin(v) if criterion == "aopt" else np.argmax(v))
    return v[j], v


def _tol(value, criterion):
    """Rounding of two float64 evaluations (scipy against torchfield) of a criterion whose
    Gramian is ~1 and whose ``lam`` is 1e-6: 1e-9 relative for dopt/eopt, 1e-7 for aopt
    (tr A^-1 ~ N / lam amplifies the Gramian's rounding by 1/lam)."""
    return (1e-7 if criterion == "aopt" else 1e-9) * max(1.0, abs(value))


# ------------------------------------------------------------------ the criterion itself
@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
@pytest.mark.parametrize("case", ["schedule", "mask", "schedule+mask", "loss", "schedule+loss",
                                  "mask+loss"])
def test_the_criterion_on_swarms_matches_scipy(case, criterion):
    sched, net = _schedule(), tf.chain(8)
    mask = _mask(8) if "mask" in case else None
    src = sched if case.startswith("schedule") else net
    loss = 0.3 if "loss" in case else None
    Gi = _shares(src, mask, 1.0 - (loss or 0.0))
    sets = [[0, 3, 6], [1, 2, 7], [4, 5, 6]]
    got = placement_criterion(src, sets, criterion, T=T, rate=RATE, lam=LAM, mask=mask, loss=loss)
    want = _values(Gi, sets, criterion)
    for g, w in zip(got.tolist(), want):
        assert abs(g - w) <= _tol(w, criterion), (g, w)


def test_iid_loss_scales_the_gramian():
    """E[G_S] = (1 - p) G_S: D-optimality moves by N log(1 - p) at lam -> (1 - p) lam."""
    net, S, p = tf.grid(3), [0, 4, 8], 0.25
    full = placement_criterion(net, S, "dopt", T=T, rate=RATE, lam=LAM / (1 - p))
    lossy = placement_criterion(net, S, "dopt", T=T, rate=RATE, lam=LAM, loss=p)
    assert abs(float(lossy) - (float(full) + 9 * np.log(1 - p))) < 1e-9 * abs(float(full))


def _robot_times(n, seed=0):
    """Each robot's own sorted sample times in [0, T] (SPEC §13): irregular, of its own count."""
    rng = np.random.default_rng(seed)
    return [np.sort(rng.uniform(0.0, T, size=int(rng.integers(3, 12)))) for _ in range(n)]


def _time_shares(net, times):
    """Per-robot Gramians G_i = sum_s w_is phi phi^T, scipy expm at each of robot i's own times,
    with its own trapezoid weights (one-sided at the ends)."""
    import scipy.linalg

    L = net.dense_laplacian().numpy()
    out = np.zeros((net.n, net.n, net.n))
    for i, t in enumerate(times):
        w = np.zeros_like(t)
        w[1:] += 0.5 * np.diff(t)
        w[:-1] += 0.5 * np.diff(t)
        for ts, ws in zip(t, w):
            phi = scipy.linalg.expm(-L * ts)[i]
            out[i] += ws * np.outer(phi, phi)
    return out


@pytest.mark.parametrize("criterion", ["dopt", "aopt", "eopt"])
@pytest.mark.parametrize("case", ["network", "schedule"])
def test_the_criterion_with_per_robot_times_matches_scipy(criterion, case):
    # one network (scipy expm at each robot's times) or a schedule (expm per interval)
    if case == "network":
        net, times = tf.grid(2, 4), _robot_times(8)
        Gi = _time_shares(net, times)
    else:
        net, times = _schedule(), _robot_times(8, seed=5)
        Gi = _schedule_time_shares(net, times)
    sets = [[0, 3, 6], [1, 2, 7], [4, 5, 6]]
    got = placement_criterion(net, sets, criterion, lam=LAM, times=times)
    for g, w in zip(got.tolist(), _values(Gi, sets, criterion)):
        assert abs(g - w) <= _tol(w, criterion), (g, w)


def test_placement_with_per_robot_times_reaches_the_exhaustive_optimum():
    net = tf.grid(2, 4)
    times = _robot_times(net.n, seed=2)
    best, _ = _best(_time_shares(net, times), 3, "dopt")
    p = place_sensors(net, 3, "dopt", lam=LAM, times=times)
    assert p.info["model"] == "per-robot"
    assert abs(p.value - best) <= _tol(best, "dopt") and p.bound >= best - _tol(best, "dopt")
    assert p.T == max(float(t[-1]) for t in times)  # the horizon is the last sample, not T


def _schedule_time_shares(sched, times):
    """:func:`_time_shares` on a schedule: Phi(t) the product of scipy expm over the intervals
    up to t (each link set acting from its start time to the next)."""
    import scipy.linalg

    Ls = [net.dense_laplacian().numpy() for net in sched.networks]
    starts = list(sched.times) + [np.inf]
    n = Ls[0].shape[0]
    out = np.zeros((n, n, n))
    for i, t in enumerate(times):
        w = np.zeros_like(t)
        w[1:] += 0.5 * np.diff(t)
        w[:-1] += 0.5 * np.diff(t)
        for ts, ws in zip(t, w):
            Phi = np.eye(n)
            for L, a, b in zip(Ls, starts[:-1], starts[1:]):
                if ts > a:
                    Phi = scipy.linalg.expm(-L * (min(ts, b) - a)) @ Phi
            out[i] += ws * np.outer(Phi[i], Phi[i])
    return out


def test_placement_on_a_schedule_with_per_robot_times_reaches_the_exhaustive_optimum():
    sched, times = _schedule(), _robot_times(8, seed=6)
    best, _ = _best(_schedule_time_shares(sched, times), 3, "dopt")
    p = place_sensors(sched, 3, "dopt", lam=LAM, times=times)
    assert p.info["model"] == "per-robot"
    assert abs(p.value - best) <= _tol(best, "dopt") and p.bound >= best - _tol(best, "dopt")


def test_per_robot_times_are_refused_with_a_mask_or_trace():
    net, times = tf.chain(8), _robot_times(8)
    with pytest.raises(ValueError, match="not with mask="):
        place_sensors(net, 2, times=times, mask=_mask(8))
    with pytest.raises(ValueError, match="not with mask="):
        place_sensors(_schedule(), 2, times=times, mask=_mask(8))
    with pytest.raises(ValueError, match="criterion 'trace'"):
        place_sensors(net, 2, "trace", times=times)
    with pytest.raises(ValueError, match="times holds 3 series"):
        place_sensors(net, 2, times=times[:3])


# ------------------------------------------------------------------ the search
@pytest.mark.parametrize("criterion", ["dopt", "aopt"])
@pytest.mark.parametrize("case", ["schedule", "mask"])
def test_placement_on_swarms_reaches_the_exhaustive_optimum_and_bounds_it(case, criterion):
    mask = _mask(8, seed=3) if case == "mask" else None
    src = _schedule() if case == "schedule" else tf.chain(8)
    Gi = _shares(src, mask)
    best, _ = _best(Gi, 3, criterion)
    p = place_sensors(src, 3, criterion, T=T, rate=RATE, lam=LAM, mask=mask)
    assert p.info["model"] == "per-robot"
    assert abs(p.value - best) <= _tol(best, criterion)
    mine = _values(Gi, [p.accessible.tolist()], criterion)[0]
    assert abs(p.value - mine) <= _tol(mine, criterion)  # value is the set's exact criterion
    if criterion == "dopt":
        assert p.bound >= best - _tol(best, criterion)
    else:
        assert p.bound <= best + _tol(best, criterion)


@pytest.mark.parametrize("seed", range(4))
def test_the_bound_holds_on_random_reception_patterns(seed):
    """The relaxation runs on G_i <= Z_i Z_i^T + truncation I, so it bounds the true optimum
    whatever was truncated; with rank_rtol = 1e-7 a real truncation is in play."""
    mask = _mask(8, seed=10 + seed, loss=0.6)
    Gi = _shares(_schedule(), mask)
    best, _ = _best(Gi, 4, "dopt")
    p = place_sensors(_schedule(), 4, "dopt", T=T, rate=RATE, lam=LAM, mask=mask,
                      rank_rtol=1e-7, refine=None)
    assert p.truncation > 0
    assert p.bound >= best - _tol(best, "dopt")
    assert p.value <= best + _tol(best, "dopt")


def test_a_schedule_of_one_network_is_the_network():
    """The per-robot model (robot coordinates) and the modal model agree on a fixed network
    (one without symmetries, so that no two sets tie)."""
    net = tf.random_geometric(12, 0.5, seed=2)
    a = place_sensors(net, 4, "dopt", T=T, rate=RATE, restarts=0)
    b = place_sensors(tf.switching([net], [0.0]), 4, "dopt", T=T, rate=RATE, restarts=0)
    assert a.accessible.tolist() == b.accessible.tolist()
    assert abs(a.value - b.value) <= 1e-9 * abs(a.value)
    assert a.info["model"] == "modal" and b.info["model"] == "per-robot"


def test_robots_whose_samples_never_arrive_are_not_chosen():
    mask = torch.ones(M + 1, 10, dtype=torch.bool)
    dead = [2, 5, 7]
    mask[:, dead] = False
    mask[25:, 3] = False  # robot 3's battery dies at t = 2.5 s
    for method in ("greedy", "relaxation"):
        p = place_sensors(tf.chain(10), 4, "dopt", T=T, rate=RATE, mask=mask, method=method)
        assert not set(p.accessible.tolist()) & set(dead)


def test_constraints_and_priors_on_a_schedule():
    sched = _schedule()
    pos = sched.positions
    p = place_sensors(sched, 3, "aopt", T=T, rate=RATE, min_distance=0.3)
    S = p.accessible.tolist()
    d = min(float((pos[i] - pos[j]).norm()) for i, j in itertools.combinations(S, 2))
    assert d >= 0.3
    q = place_sensors(sched, 3, "aopt", T=T, rate=RATE, sigma=0.01, prior_length=0.3)
    C = tf.prior_covariance(sched.union(), 0.3, 1.0).numpy()
    Gi = _shares(sched) / (0.01**2 / RATE)
    A = Gi[q.accessible.numpy()].sum(0) + np.linalg.inv(C)
    assert abs(q.value - np.trace(np.linalg.inv(A))) <= 1e-9 * q.value


@pytest.mark.parametrize("case", ["schedule", "mask"])
def test_placement_with_loss_on_swarms_reaches_the_exhaustive_optimum(case):
    """The per-robot model with i.i.d. loss: its value is the set's criterion on the expected
    Gramian (1 - loss) G_S, from scipy."""
    mask = _mask(8, seed=3) if case == "mask" else None
    src = _schedule() if case == "schedule" else tf.chain(8)
    Gi = _shares(src, mask, 1.0 - 0.4)
    best, _ = _best(Gi, 3, "dopt")
    p = place_sensors(src, 3, "dopt", T=T, rate=RATE, lam=LAM, mask=mask, loss=0.4)
    assert p.info["model"] == "per-robot" and p.info["loss"] == 0.4
    assert abs(p.value - best) <= _tol(best, "dopt")


def test_loss_keeps_the_modal_model_and_its_set_value():
    p = place_sensors(tf.grid(4), 4, "dopt", T=T, rate=RATE, loss=0.4)
    assert p.info["model"] == "modal" and p.info["loss"] == 0.4
    assert abs(p.value - float(placement_criterion(tf.grid(4), p.accessible, T=T, rate=RATE,
                                                   loss=0.4))) <= 1e-9 * abs(p.value)


# ------------------------------------------------------------------ bad input
def test_bad_swarm_input_is_refused_by_name():
    net = tf.chain(8)
    with pytest.raises(ValueError, match=r"\(M\+1, N\)"):
        place_sensors(net, 2, T=T, rate=RATE, mask=torch.ones(M + 1, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"\(M\+1, N\)"):  # a per-field stack is not a pattern
        place_sensors(net, 2, T=T, rate=RATE, mask=np.ones((2, M + 1, 8), dtype=bool))
    with pytest.raises(TypeError, match="bool"):
        place_sensors(net, 2, T=T, rate=RATE, mask=torch.ones(M + 1, 8))
    with pytest.raises(ValueError, match="every sample is lost"):
        place_sensors(net, 2, T=T, rate=RATE, mask=torch.zeros(M + 1, 8, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"loss must be in \[0, 1\)"):
        place_sensors(net, 2, T=T, rate=RATE, loss=1.0)
    with pytest.raises(TypeError, match="loss must be a number"):
        placement_criterion(net, [0, 1], T=T, rate=RATE, loss="0.3")
    with pytest.raises(ValueError, match="'trace'"):
        place_sensors(_schedule(), 2, "trace", T=T, rate=RATE)
    with pytest.raises(ValueError, match="topology batch"):
        place_sensors([net, net], 2, T=T, rate=RATE, mask=_mask(8))
