"""torchfield.plan: one place decides every route. The plan described from parts (what the app
knows before building anything) is the plan of the observer built from them, over networks x
propagators x lost samples x switching x sizes on both sides of the limits; the decisions
follow the declared capabilities."""

from __future__ import annotations

import itertools

import pytest
import torch

import torchfield as tf
import torchfield.plan as tfplan
import torchfield.propagators as propagators
from torchfield.plan import NetworkTraits, Plan

NETS = {
    "grid": lambda: tf.grid(4),
    "chain": lambda: tf.chain(16),
    "ring": lambda: tf.ring(16),
    "weighted": lambda: tf.from_edges([[i, i + 1] for i in range(15)], 16, weights=[1.0 + i for i in range(15)]),
    "rgg": lambda: tf.random_geometric(16, 0.5, seed=1),
}
PROPS = ("auto", "eigh", "spectral", "expm", "rk4", "chebyshev")
SENSORS = {"rows": lambda n: list(range(8)), "scattered": lambda n: [0, 5, 9, 14]}


def _decisions(plan: Plan):
    out = {"propagator": plan.propagator, "closed_form_time": plan.closed_form_time, "modal": plan.modal,
           "exact": plan.exact}
    for asked in ("auto", "matrix", "sweep", "dense", "modal", "kernel", "rows"):
        try:
            out[asked] = plan.form(asked)
        except ValueError as e:
            out[asked] = f"refused: {e}"
    out["prior"] = plan.form("auto", prior=True)
    out["svd"] = plan.svd_refusal()
    return out


@pytest.mark.parametrize("limits", ["default", "small"])
@pytest.mark.parametrize("net, prop, sensors, lost", list(itertools.product(NETS, PROPS, SENSORS, (False, True))))
def test_a_described_plan_is_the_plan_of_the_observer(monkeypatch, limits, net, prop, sensors, lost):
    if limits == "small":  # both sides of the matrix and eigh limits with 16 robots
        monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 8)
        monkeypatch.setattr(propagators, "EIGH_MAX_N", 8)
    network = NETS[net]()
    acc = SENSORS[sensors](network.n)
    kw = {"T": 1.0, "rate": 5.0, "propagator": prop}
    if prop in ("rk4", "chebyshev"):
        kw["allow_slow"] = True
    if prop == "spectral" and not network.is_lattice:
        pytest.skip("spectral off a lattice warns and runs eigh (tested in test_propagators)")
    obs = tf.Observer(network, acc, **kw)
    if lost:
        mask = torch.ones(obs.M + 1, obs.k, dtype=torch.bool)
        mask[2, 1] = False
        obs = obs.masked(mask)
    described = Plan.describe([network], acc, prop, lost_samples=lost)
    assert _decisions(described) == _decisions(obs.plan)
    # a network that is not built yet is described by its traits alone, off the lattices
    if not network.is_lattice:
        traits = NetworkTraits(network.kind, network.n, network.shape, network.is_weighted)
        assert _decisions(Plan.describe([traits], len(acc), prop, lost_samples=lost)) == \
            _decisions(Plan.describe([network], [0, 5, 9, 14, 1, 2, 3, 4][:len(acc)], prop, lost_samples=lost))


@pytest.mark.parametrize("prop", ["auto", "eigh", "expm"])
def test_a_switching_plan_is_the_plan_of_the_schedule_observer(prop):
    sched = tf.switching([tf.chain(6), tf.ring(6)], [0.0, 0.5])
    obs = tf.Observer(sched, [0, 3], T=1.0, rate=10.0, propagator=prop)
    described = Plan.describe(list(sched.networks), [0, 3], prop, switching=True)
    assert _decisions(described) == _decisions(obs.plan)
    assert not obs.plan.closed_form_time and obs.plan.form("auto") == "dense"


def test_the_decisions_follow_the_capabilities():
    # a whole-row grid read by an exact propagator: the rows form at any N; a polynomial
    # propagator never gets it, and lost samples take the closed form away
    grid = tf.grid(4)
    rows = Plan.describe([grid], grid.first(8), "eigh")
    assert rows.form("auto") == "rows" and rows.closed_form_time and rows.svd_refusal() is None
    assert Plan.describe([grid], grid.first(8), "chebyshev").form("auto") == "sweep"
    lossy = Plan.describe([grid], grid.first(8), "eigh", lost_samples=True)
    assert not lossy.closed_form_time and lossy.form("auto") == "modal"
    assert "lost samples" in lossy.svd_refusal()
    with pytest.raises(ValueError, match="rows form sums the full time series"):
        lossy.form("rows")
    assert propagators.capabilities("lattice") == {"exact": True, "modal": True}
    assert propagators.capabilities("rk4") == {"exact": False, "modal": False}
    with pytest.raises(ValueError, match="unknown propagator"):
        propagators.capabilities("magic")


def test_the_lam_route_beyond_the_matrix_limit(monkeypatch):
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 8)
    chain = tf.chain(16)
    plan = Plan.describe([chain], [0, 7], "eigh")
    assert plan.lam_route("auto", kernel_rank=lambda: 3)[0] == "kernel-svd"  # r k = 6 < N
    monkeypatch.setattr(tfplan, "_fits", lambda nbytes, device=None: True)
    assert plan.lam_route("auto", rules_only=True, kernel_rank=lambda: 8)[0] == "band"
    assert plan.lam_route("auto", rules_only=False, kernel_rank=lambda: 8)[0] == "lowrank"
    with pytest.raises(ValueError, match="serves the lam rules"):
        plan.lam_route("band")
    lossy = Plan.describe([chain], [0, 7], "eigh", lost_samples=True)
    with pytest.raises(ValueError, match="does not apply here: lost samples"):
        lossy.lam_route("kernel-svd")


def test_each_refusal_names_its_own_reason():
    lossy_expm = Plan.describe([tf.grid(4)], [0, 5], "expm", lost_samples=True)
    with pytest.raises(ValueError, match="modal form needs a spectral propagator"):
        lossy_expm.form("modal")
    switching = Plan.describe([tf.chain(6), tf.ring(6)], [0], "eigh", switching=True)
    with pytest.raises(ValueError, match="with a switching schedule use"):
        switching.form("kernel")
    with pytest.raises(ValueError, match="read on whole rows by an exact propagator"):
        Plan.describe([tf.grid(4)], [0, 5], "expm").form("rows")


def test_the_propagator_is_reported_by_the_name_asked_for():
    net = tf.grid(4)
    obs = tf.Observer(net, [0, 1], T=1.0, rate=5.0, propagator="spectral")
    # the registry runs its lattice entry; users read the name they asked for
    assert obs.propagator_name == "spectral" and obs.plan.propagator == "lattice"
    assert obs.plan.propagator_name == "spectral"
    assert tf.Observer(net, [0, 1], T=1.0, rate=5.0, propagator="eigh").propagator_name == "eigh"
    assert propagators.reported_name("switching/lattice") == "switching/spectral"
    assert propagators.reported_name("chebyshev") == "chebyshev"
