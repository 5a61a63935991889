"""Robot motion -> switching schedules (torchfield.motion): the mobility models against their
definitions, the proximity schedule against brute-force pairwise distances, an end-to-end
reconstruction through moving robots checked against an independent scipy expm solve, the bad
inputs, the figures and the docstring examples. Tiny cases: a few seconds in all."""

import doctest
import itertools
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
import scipy.linalg
import torch

import torchfield as tf
from torchfield import motion
from torchfield.memory import MemoryLimitError
from torchfield.motion import (
    Trajectories,
    lawnmower,
    plot_tracks,
    proximity_schedule,
    random_waypoint,
    tracks_figure,
)

F64 = torch.float64


# --------------------------------------------------------------------------- helpers
def brute_adjacency(p, radius):
    """(N, N) bool: i != j within radius, by every pairwise distance (numpy, no KD-tree)."""
    d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    a = d <= radius
    np.fill_diagonal(a, False)
    return a, d


def edge_set(net):
    return {tuple(e) for e in net.edges.tolist()}


def waypoint_reference(seed, n, speed, pause, area, t, robot):
    """Robot ``robot``'s random-waypoint track at times t, walked leg by leg in plain Python
    from the documented stream: starts (N, 2), then (N, 2) waypoints per leg, uniform * area."""
    rng = np.random.default_rng(seed)
    scale = np.asarray(area)
    here = rng.random((n, 2))[robot] * scale
    depart, out, s = 0.0, [], 0
    while s < len(t):
        there = rng.random((n, 2))[robot] * scale
        arrive = depart + math.dist(here, there) / speed
        while s < len(t) and t[s] <= arrive:  # moving along the leg
            f = (t[s] - depart) / (arrive - depart)
            out.append(here + f * (there - here))
            s += 1
        while s < len(t) and t[s] <= arrive + pause:  # waiting at the waypoint
            out.append(there.copy())
            s += 1
        here, depart = there, arrive + pause
    return np.array(out)


def step_speeds(tr):
    p = tr.positions.numpy()
    return np.linalg.norm(np.diff(p, axis=0), axis=-1) / np.diff(tr.times.numpy())[:, None]


# --------------------------------------------------------------------------- random waypoint
@pytest.mark.parametrize("pause", [0.0, 0.7])
def test_random_waypoint_matches_a_leg_by_leg_walk(pause):
    area = (2.0, 0.5)
    tr = random_waypoint(6, speed=0.4, T=8.0, seed=3, pause=pause, area=area, rate=10.0)
    t = np.arange(81) / 10.0
    assert tr.positions.shape == (81, 6, 2) and tr.positions.dtype == F64
    np.testing.assert_array_equal(tr.times.numpy(), t)
    assert tr.area == area
    for robot in (0, 5):
        ref = waypoint_reference(3, 6, 0.4, pause, area, t, robot)
        np.testing.assert_allclose(tr.positions[:, robot].numpy(), ref, rtol=0, atol=1e-12)


def test_random_waypoint_moves_at_speed_between_turns_and_stays_in_the_area():
    speed, area = 0.3, (1.5, 1.0)
    tr = random_waypoint(8, speed=speed, T=20.0, seed=0, area=area)
    v = step_speeds(tr)
    assert v.max() <= speed * (1 + 1e-9)  # a chord across a turn is shorter than the path
    at_speed = np.isclose(v, speed, rtol=1e-9, atol=0)
    assert at_speed.mean() > 0.85  # only the few steps across a waypoint are slower
    p = tr.positions.numpy()
    assert (p >= 0).all() and (p[..., 0] <= area[0]).all() and (p[..., 1] <= area[1]).all()
    # Straight legs: three consecutive samples at full speed on one leg are collinear.
    d = np.diff(p, axis=0)
    cross = d[1:, :, 0] * d[:-1, :, 1] - d[1:, :, 1] * d[:-1, :, 0]
    same_leg = at_speed[1:] & at_speed[:-1]
    assert (np.abs(cross[same_leg]) < 1e-12).mean() > 0.9


def test_random_waypoint_pauses_stand_still():
    tr = random_waypoint(4, speed=0.5, T=20.0, seed=2, pause=1.0)
    still = step_speeds(tr) < 1e-12
    assert still.any(axis=0).all()  # every robot reached a waypoint and waited
    # A pause of 1 s at 10 Hz holds at least 9 consecutive still steps somewhere.
    for i in range(4):
        runs = np.diff(np.flatnonzero(np.diff(np.r_[0, still[:, i].astype(int), 0])))[::2]
        assert runs.max() >= 9


def test_random_waypoint_is_deterministic_for_a_seed_and_differs_across_seeds():
    a = random_waypoint(5, 0.2, 3.0, seed=7)
    b = random_waypoint(5, 0.2, 3.0, seed=7)
    c = random_waypoint(5, 0.2, 3.0, seed=8)
    g = random_waypoint(5, 0.2, 3.0, seed=np.random.default_rng(7))
    assert torch.equal(a.positions, b.positions) and torch.equal(a.positions, g.positions)
    assert (a.positions[0] - c.positions[0]).abs().min() > 0  # every start differs


# --------------------------------------------------------------------------- lawnmower
def test_lawnmower_visits_every_lane_of_the_area_from_edge_to_edge():
    n, lanes, speed, rate = 3, 2, 0.5, 10.0
    W, H = 1.2, 0.9
    dx = W / (n * lanes)
    one_pass = (lanes * H + (lanes - 1) * dx) / speed
    tr = lawnmower(n, speed, T=one_pass + 0.5, lanes=lanes, area=(W, H), rate=rate)
    p = tr.positions.numpy()
    tol = speed / rate
    for m in range(n * lanes):  # the lane centres of the whole area, whoever sweeps them
        on = np.abs(p[..., 0] - (m + 0.5) * dx) < 1e-9
        ys = p[..., 1][on]
        assert ys.size and ys.min() <= tol and ys.max() >= H - tol, f"lane {m} not swept"
    np.testing.assert_allclose(p[0, :, 1], 0.0)  # all start on the bottom edge
    for i in range(n):  # each robot stays in its own strip
        assert (p[:, i, 0] >= i * W / n - 1e-12).all() and (p[:, i, 0] <= (i + 1) * W / n + 1e-12).all()
    v = step_speeds(tr)
    assert v.max() <= speed * (1 + 1e-9) and np.isclose(v, speed, rtol=1e-9).mean() > 0.8


def test_lawnmower_neighbours_meet_at_their_shared_boundary():
    # one pass = 2 lanes of height 1 + one turn of dx = 0.25 -> 2.25 at 0.5 per s = 4.5 s
    tr = lawnmower(2, 0.5, T=9.0, lanes=2)
    p = tr.positions.numpy()
    gap = np.abs(p[:, 1, 0] - p[:, 0, 0])
    np.testing.assert_allclose(gap[0], 0.75)  # apart at the start,
    np.testing.assert_allclose(gap[45], 0.25, atol=1e-12)  # side by side at the end of a pass,
    np.testing.assert_allclose(p[90], p[0], atol=1e-12)  # and back where they began
    np.testing.assert_allclose(p[:, 0, 1], p[:, 1, 1])  # in step


# --------------------------------------------------------------------------- proximity schedule
def intervals_by_hand(tr, radius):
    """Start indices where the brute-force adjacency differs from the previous sample's."""
    p = tr.positions.numpy()
    adj = [brute_adjacency(p[s], radius)[0] for s in range(len(p))]
    return [0] + [s for s in range(1, len(p)) if not np.array_equal(adj[s], adj[s - 1])], adj


@pytest.mark.parametrize("brute_max", [motion.BRUTE_FORCE_MAX, 0])  # all pairs, KD-tree
def test_proximity_schedule_matches_brute_force_distances_at_every_time(monkeypatch, brute_max):
    monkeypatch.setattr(motion, "BRUTE_FORCE_MAX", brute_max)
    tr = random_waypoint(9, speed=0.3, T=6.0, seed=4)
    radius = 0.35
    sched = proximity_schedule(tr, radius)
    starts, adj = intervals_by_hand(tr, radius)
    t = tr.times.tolist()
    assert sched.times == tuple(t[s] for s in starts)  # an interval exactly where links change
    assert len(sched.networks) == len(starts) and sched.switches == len(starts) - 1
    assert len(starts) > 5  # the case switches
    for s, time in enumerate(t):
        net = sched.at(time)
        i, j = np.nonzero(np.triu(adj[s]))
        assert edge_set(net) == set(zip(i.tolist(), j.tolist())), f"sample {s}"
        assert torch.equal(net.weights, torch.ones(net.num_edges, dtype=F64))
    first = {}
    for net, s in zip(sched.networks, starts):  # a network sits where its link set first began
        first.setdefault(id(net), s)
        assert torch.equal(net.positions, tr.positions[first[id(net)]])
    assert torch.equal(sched.positions, tr.positions[0])


def test_consecutive_equal_links_share_one_network_and_recurring_links_reuse_it():
    tr = lawnmower(4, speed=0.5, T=12.0, lanes=2)  # back and forth: the same graphs recur
    sched = proximity_schedule(tr, 0.3)
    nets = sched.networks
    assert all(a is not b for a, b in itertools.pairwise(nets))  # merged: no repeat in a row
    assert all(edge_set(a) != edge_set(b) for a, b in itertools.pairwise(nets))
    distinct = {frozenset(edge_set(n)) for n in nets}
    assert len({id(n) for n in nets}) == len(distinct) < len(nets)  # one object per link set
    assert sched.switches == len(nets) - 1


def test_robots_out_of_range_give_networks_without_edges():
    pos = torch.tensor([[[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [0.05, 0.0]],
                        [[0.0, 0.0], [1.0, 0.0]]], dtype=F64)
    sched = proximity_schedule(pos, 0.1, times=[0.0, 0.5, 1.0])
    assert [n.num_edges for n in sched.networks] == [0, 1, 0]
    assert sched.networks[0] is sched.networks[2]  # the empty graph recurs: one object
    alone = proximity_schedule(torch.zeros(2, 1, 2), 0.1, times=[0.0, 1.0])  # N = 1
    assert len(alone.networks) == 1 and alone.networks[0].num_edges == 0


@pytest.mark.parametrize("brute_max", [motion.BRUTE_FORCE_MAX, 0])  # all pairs, KD-tree
def test_robots_exactly_at_the_radius_are_linked_and_smooth_weights_leave_them_out(
        monkeypatch, brute_max):
    """Dyadic positions: the distances 0.25 are exact, so d = r is tested as it is."""
    monkeypatch.setattr(motion, "BRUTE_FORCE_MAX", brute_max)
    p = torch.tensor([[0.0, 0.0], [0.25, 0.0], [0.5, 0.0], [0.25, 0.25]], dtype=F64)
    pos, times = torch.stack([p, p]), [0.0, 1.0]
    unit = proximity_schedule(pos, 0.25, times=times)
    assert edge_set(unit.networks[0]) == {(0, 1), (1, 2), (1, 3)}
    smooth = proximity_schedule(pos, 0.25, times=times, weights="smooth")
    assert smooth.networks[0].num_edges == 0  # weight (1 - (d/r)^2)^2 = 0 at d = r
    below = proximity_schedule(pos, 0.25 * (1 - 1e-6), times=times)
    assert below.networks[0].num_edges == 0


@pytest.mark.parametrize("brute_max", [motion.BRUTE_FORCE_MAX, 0])
def test_a_lattice_formation_keeps_every_link_at_its_spacing(monkeypatch, brute_max):
    """grid(10).positions at radius 0.1 (the spacing): some differences round to
    0.10000000000000003; the relative tolerance links all 180 lattice pairs, the grid itself."""
    monkeypatch.setattr(motion, "BRUTE_FORCE_MAX", brute_max)
    net = tf.grid(10)
    tr = random_waypoint(100, 0.03, 0.5, seed=0, start=net.positions)
    sched = proximity_schedule(tr, 0.1)
    assert edge_set(sched.networks[0]) == edge_set(net)
    assert sched.networks[0].num_edges == 180


def test_smooth_weights_fall_continuously_to_zero_at_the_radius():
    r = 0.2
    d = np.linspace(0.0, 0.25, 251)  # robot 1 drifts away from robot 0 along x
    pos = np.zeros((len(d), 2, 2))
    pos[:, 1, 0] = d
    times = np.arange(len(d)) / 10.0
    sched = proximity_schedule(torch.from_numpy(pos), r, times=times, weights="smooth")
    w = np.array([sched.at(t).weights.sum().item() for t in times])
    inside = d < r
    np.testing.assert_allclose(w[inside], (1 - (d[inside] / r) ** 2) ** 2, rtol=1e-12)
    assert (w[~inside] == 0).all() and w[0] == 1.0
    # continuous: steps bounded by the formula's slope (max |dw/dd| = 8 / (3 sqrt 3) / r)
    assert np.abs(np.diff(w)).max() <= 8 / (3 * math.sqrt(3)) / r * (d[1] - d[0]) * 1.001
    assert w[np.searchsorted(d, r) - 1] < 1e-3  # just inside the radius: almost nothing
    # every changed weight is a new interval: all the samples inside, then one without links
    assert len(sched.networks) == inside.sum() + 1 and sched.switches == inside.sum()


def test_smooth_intervals_start_wherever_any_weight_changes():
    tr = random_waypoint(6, speed=0.3, T=3.0, seed=1)
    r = 0.4
    sched = proximity_schedule(tr, r, weights="smooth")
    p = tr.positions.numpy()
    keys = []
    for s in range(len(p)):
        a, d = brute_adjacency(p[s], r)
        a &= d < r
        keys.append(np.where(np.triu(a), (1 - (d / r) ** 2) ** 2, 0.0))
    changes = sum(not np.allclose(keys[s], keys[s - 1], rtol=0, atol=0) for s in range(1, len(p)))
    assert sched.switches == changes == len(sched.networks) - 1
    for s, t in enumerate(tr.times.tolist()):
        net = sched.at(t)
        W = np.zeros_like(keys[s])
        e = net.edges.numpy()
        W[e[:, 0], e[:, 1]] = net.weights.numpy()
        np.testing.assert_allclose(W, keys[s], rtol=1e-14, atol=0)


# --------------------------------------------------------------------------- end to end
def brute_weights(p, radius, smooth=False):
    """(N, N) symmetric link weights at positions p: 1 within the radius, or the smooth
    (1 - (d/r)^2)^2 strictly inside it."""
    a, d = brute_adjacency(p, radius)
    if not smooth:
        return a.astype(float)
    return np.where(a & (d < radius), (1 - (d / radius) ** 2) ** 2, 0.0)


def dense_solve(tr, radius, acc, T, rate, x0, lam, smooth=False):
    """Independently of torchfield's propagators: the series C Phi(t_m) x0 and the Tikhonov
    minimiser x* = (G + lam I)^-1 b, with Phi(t_{m+1}) = expm(-L(t_m) h) Phi(t_m) and L(t_m)
    the brute-force proximity Laplacian of the positions at t_m (samples on the motion grid)."""
    p = tr.positions.numpy()
    n, M, h = tr.n, round(T * rate), 1.0 / rate
    w = np.full(M + 1, h)
    w[0] = w[-1] = h / 2
    Phi, reads = np.eye(n), []
    for m in range(M + 1):
        reads.append(Phi[acc])  # C Phi(t_m)
        A = brute_weights(p[m], radius, smooth)
        Phi = scipy.linalg.expm(-(np.diag(A.sum(1)) - A) * h) @ Phi
    ys = np.array([R @ x0 for R in reads])
    G = sum(w[m] * R.T @ R for m, R in enumerate(reads))
    b = sum(w[m] * R.T @ ys[m] for m, R in enumerate(reads))
    return ys, np.linalg.solve(G + lam * np.eye(n), b)


def test_observer_on_a_proximity_schedule_reconstructs_the_field():
    tr = random_waypoint(10, speed=0.2, T=5.0, seed=1)
    radius, acc, lam = 0.4, [0, 1, 2], 1e-8
    sched = proximity_schedule(tr, radius)
    assert sched.switches > 10 and not sched.networks[0].is_connected
    obs = tf.Observer(sched, acc, T=5.0, rate=10.0)
    x0 = tf.gaussian_field(sched.positions)
    y = obs.observe(x0)
    ys, x_star = dense_solve(tr, radius, acc, 5.0, 10.0, x0.numpy(), lam)
    np.testing.assert_allclose(y.numpy(), ys, rtol=0, atol=1e-12)
    res = tf.reconstruct(obs, y, lam=lam)
    assert bool(res.converged)
    np.testing.assert_allclose(res.x0.numpy(), x_star, rtol=0, atol=1e-6 * np.abs(x_star).max())
    assert ((res.x0 - x0).norm() / x0.norm()).item() < 1e-3


@pytest.mark.parametrize("make,smooth", [
    (lambda: lawnmower(4, speed=0.5, T=10.0, lanes=2), False),  # graphs recur: objects reused
    (lambda: random_waypoint(5, speed=0.3, T=2.0, seed=5), True),  # a new graph every sample
])
def test_observed_series_through_the_schedule_match_a_dense_expm_walk(make, smooth):
    tr = make()
    sched = proximity_schedule(tr, 0.3, weights="smooth" if smooth else "unit")
    distinct = len({id(net) for net in sched.networks})
    assert distinct > 20 if smooth else 1 < distinct < len(sched.networks)
    T = tr.duration
    obs = tf.Observer(sched, [0], T=T, rate=10.0)
    x0 = torch.linspace(-1.0, 1.0, tr.n, dtype=F64)
    ys, _ = dense_solve(tr, 0.3, [0], T, 10.0, x0.numpy(), 1e-8, smooth)
    np.testing.assert_allclose(obs.observe(x0).numpy(), ys, rtol=0, atol=1e-12)


def test_a_swarm_observable_only_because_the_robots_move_is_not_refused():
    # Robot 0 (read) starts alone and drives past robots 1, 2, 3, parked out of each
    # other's range: the network at t = 0 has no edges at all, yet each robot is heard once.
    t = torch.arange(51, dtype=F64) / 10.0
    pos = torch.zeros(51, 4, 2, dtype=F64)
    pos[..., 1] = 0.5
    pos[:, 1:, 0] = torch.tensor([0.3, 0.6, 0.9], dtype=F64)
    pos[:, 0, 0] = 0.3 * t
    sched = proximity_schedule(pos, 0.1, times=t)
    assert sched.networks[0].num_edges == 0
    assert [sorted(edge_set(n)) for n in sched.networks if n.num_edges] == [[(0, 1)], [(0, 2)],
                                                                            [(0, 3)]]
    x0 = torch.tensor([1.0, -0.5, 2.0, 0.7], dtype=F64)
    still = tf.from_edges([(0, 1)], 4, positions=pos[0])  # the first meeting, held: refused
    obs_still = tf.Observer(still, [0], T=5.0, rate=10.0)
    with pytest.raises(ValueError, match="no accessible robot"):
        tf.reconstruct(obs_still, obs_still.observe(x0), lam=1e-8)
    obs = tf.Observer(sched, [0], T=5.0, rate=10.0)
    assert not tf.unobservable_robots(obs).any()
    res = tf.reconstruct(obs, obs.observe(x0), lam=1e-8)
    assert ((res.x0 - x0).norm() / x0.norm()).item() < 1e-5


# --------------------------------------------------------------------------- bad input
def _nan_positions():
    p = torch.zeros(5, 3, 2)
    p[3, 1, 0] = float("nan")
    p[4, 2, 1] = float("inf")
    return p


T3 = torch.tensor([0.0, 0.1, 0.2])
BAD = [
    (lambda: proximity_schedule(_nan_positions(), 0.1, times=torch.arange(5) / 10),
     ValueError, r"2 NaN or inf coordinate\(s\), the first at time index 3 \(robot 1\)"),
    (lambda: Trajectories(_nan_positions(), torch.arange(5) / 10), ValueError, "time index 3"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 3), 0.1, times=T3), ValueError, r"\(S, N, 2\)"),
    (lambda: proximity_schedule(torch.zeros(3, 4), 0.1, times=T3), ValueError, r"\(S, N, 2\)"),
    (lambda: proximity_schedule(torch.zeros(3, 0, 2), 0.1, times=T3), ValueError, r"N >= 1"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), 0.1, times=T3[:2]), ValueError,
     r"times must have shape \(S,\) = \(3,\)"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), 0.1, times=T3 + 1), ValueError,
     "times must start at 0"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), 0.1, times=[0.0, 0.2, 0.2]), ValueError,
     r"strictly increasing: times\[2\] = 0.2 s follows times\[1\] = 0.2 s"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), 0.1, times=[0.0, 0.2, 0.1]), ValueError,
     "strictly increasing"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), 0.1, times=[0.0, 0.2, float("nan")]),
     ValueError, "times must be finite"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), 0.1), ValueError, "times .* are needed"),
    (lambda: proximity_schedule(random_waypoint(2, 0.1, 1.0), 0.1, times=T3), ValueError,
     "times only with a raw positions"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), 0.0, times=T3), ValueError, "radius"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), -1.0, times=T3), ValueError, "radius"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), math.inf, times=T3), ValueError, "radius"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), math.nan, times=T3), ValueError, "radius"),
    (lambda: proximity_schedule(torch.zeros(3, 4, 2), 0.1, times=T3, weights="gauss"),
     ValueError, "unknown weights 'gauss'"),
    (lambda: random_waypoint(3, 0.0, 1.0), ValueError, "speed"),
    (lambda: random_waypoint(3, -0.1, 1.0), ValueError, "speed"),
    (lambda: random_waypoint(3, 0.1, 0.0), ValueError, "duration T"),
    (lambda: random_waypoint(3, 0.1, -2.0), ValueError, "duration T"),
    (lambda: random_waypoint(0, 0.1, 1.0), ValueError, "number of robots n"),
    (lambda: random_waypoint(2.5, 0.1, 1.0), ValueError, "number of robots n"),
    (lambda: random_waypoint(3, 0.1, 1.0, pause=-1.0), ValueError, "pause"),
    (lambda: random_waypoint(3, 0.1, 1.0, area=(1.0, 0.0)), ValueError, "area height"),
    (lambda: random_waypoint(3, 0.1, 1.0, rate=0.0), ValueError, "sampling rate"),
    (lambda: random_waypoint(3, 0.1, 1.0, seed="a"), TypeError, "seed"),
    (lambda: lawnmower(0, 0.1, 1.0), ValueError, "number of robots n"),
    (lambda: lawnmower(3, 0.0, 1.0), ValueError, "speed"),
    (lambda: lawnmower(3, 0.1, math.inf), ValueError, "duration T"),
    (lambda: lawnmower(3, 0.1, 1.0, lanes=0), ValueError, "lanes"),
]


@pytest.mark.parametrize("make,exc,match", BAD)
def test_bad_input_is_named(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_bad_input_is_refused_before_a_large_allocation(monkeypatch):
    monkeypatch.setenv("TORCHFIELD_MEMORY_LIMIT", "64M")
    with pytest.raises(ValueError, match="speed"):  # checked before the 10^9 robots are sized
        random_waypoint(10**9, 0.0, 1000.0)
    with pytest.raises(MemoryLimitError, match="random_waypoint"):
        random_waypoint(10**6, 0.1, 100.0)
    with pytest.raises(MemoryLimitError, match="lawnmower"):
        lawnmower(10**6, 0.1, 100.0)


@pytest.mark.parametrize("make", [random_waypoint, lawnmower])
def test_a_huge_duration_is_refused_before_its_sample_times_are_allocated(make, monkeypatch):
    """T = 1e9 s at 10 Hz: 10^10 sample times alone are 74.5 GiB; refused by the memory guard,
    with the size, before the times exist."""
    monkeypatch.setenv("TORCHFIELD_MEMORY_LIMIT", "64G")
    with pytest.raises(MemoryLimitError, match="10000000001 samples") as err:
        make(2, 0.1, 1e9)
    assert err.value.nbytes >= 8 * 10**10
    with pytest.raises(ValueError, match="more samples than a float can count"):
        make(2, 0.1, 1e308)


# --------------------------------------------------------------------------- figures
def test_tracks_figure_panels_and_png(tmp_path):
    tr = random_waypoint(5, speed=0.3, T=4.0, seed=0)
    sched = proximity_schedule(tr, 0.4)
    before = plt.get_fignums()
    fig = tracks_figure(tr, sched, accessible=[0, 3], title="moving swarm")
    assert plt.get_fignums() == before  # the object API: nothing registered with pyplot
    tracks, links = fig.axes
    assert len(tracks.lines) == 5 + 3  # a track per robot, starts, ends, accessible rings
    np.testing.assert_array_equal(tracks.lines[0].get_xydata(), tr.positions[:, 0].numpy())
    assert tracks.lines[0].get_linewidth() > tracks.lines[1].get_linewidth()  # robot 0 is read
    np.testing.assert_array_equal(tracks.lines[7].get_xdata(), tr.positions[0, [0, 3], 0].numpy())
    (step,) = links.lines
    np.testing.assert_array_equal(step.get_ydata()[:-1], [n.num_edges for n in sched.networks])
    (marks,) = links.collections
    assert len(marks.get_segments()) == sched.switches > 0
    assert f"{sched.switches} switches" in links.get_title()
    alone = tracks_figure(tr)
    assert len(alone.axes) == 1 and len(alone.axes[0].lines) == 5 + 2
    out = plot_tracks(tr, tmp_path / "sub" / "tracks.png", sched, accessible=[0])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plt.get_fignums() == before
    with pytest.raises(ValueError, match="N = 5"):
        tracks_figure(random_waypoint(3, 0.3, 1.0), sched)
    with pytest.raises(ValueError, match="0..4"):
        tracks_figure(tr, accessible=[7])


def test_docstring_examples_run():
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in doctest.DocTestFinder().find(motion):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0 and result.attempted > 0
    public = [getattr(motion, name) for name in motion.__all__]
    assert all((obj.__doc__ or "").strip() and "Examples" in obj.__doc__ for obj in public)


def test_random_waypoint_can_start_in_a_formation():
    import torchfield as tf

    net = tf.grid(4)
    tr = tf.random_waypoint(16, speed=0.1, T=2.0, seed=3, start=net.positions)
    assert torch.equal(tr.positions[0], net.positions.double())
    step = (tr.positions[1:] - tr.positions[:-1]).norm(dim=-1) * 10.0
    assert bool((step <= 0.1 + 1e-12).all()) and float(step.median()) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="shape"):
        tf.random_waypoint(15, speed=0.1, T=2.0, start=net.positions)
    with pytest.raises(ValueError, match="lie in the area"):
        tf.random_waypoint(16, speed=0.1, T=2.0, start=net.positions + 2.0)
