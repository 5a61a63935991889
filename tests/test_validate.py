"""torchfield.validate: the keyword renamed in the public API (``net=`` -> ``network=``) still
works for one release with a DeprecationWarning, and every public signature spells the
network ``network`` and the read robots ``accessible``."""

import inspect
import warnings

import numpy as np
import pytest
import torch

import torchfield as tf
from torchfield.validate import renamed_keyword

#: The public functions whose network argument was ``net``.
RENAMED = ["calibrate", "gramian_diagonal", "gramian_trace", "laplacian_energy", "model_mismatch",
           "observability_radius", "place_sensors", "placement_criterion", "prior_covariance",
           "relaxation_bound", "series_derivative", "trace_bounds", "with_weights"]


@renamed_keyword("net", "network")
def _toy(network, k=1):
    return network, k


def test_positional_and_new_keyword_calls_are_untouched():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _toy("a", 2) == ("a", 2)
        assert _toy(network="a", k=2) == ("a", 2)


def test_old_keyword_reaches_the_new_parameter_with_a_warning_at_the_caller():
    with pytest.warns(DeprecationWarning, match=r"^net= is deprecated; use network=$") as rec:
        assert _toy(net="a", k=2) == ("a", 2)
    assert len(rec) == 1 and rec[0].filename == __file__


def test_old_and_new_keyword_together_are_refused():
    with pytest.raises(TypeError, match=r"_toy\(\) got both net= and network="):
        _toy(net="a", network="b")


def test_the_signature_shown_is_the_function_s():
    assert list(inspect.signature(_toy).parameters) == ["network", "k"]
    assert _toy.__name__ == "_toy"


@pytest.mark.parametrize("name", RENAMED)
def test_every_renamed_function_takes_network_and_refuses_both(name):
    f = getattr(tf, name)
    assert next(iter(inspect.signature(f).parameters)) == "network"
    g = tf.chain(6)
    with pytest.raises(TypeError, match="net=.*network="):  # refused before any work
        f(net=g, network=g)


@pytest.mark.parametrize("call", [
    lambda **kw: tf.gramian_trace(accessible=[0, 3], T=5.0, **kw),
    lambda **kw: torch.stack(tf.trace_bounds(k=[1, 2], T=5.0, **kw)),
    lambda **kw: tf.prior_covariance(length=0.3, std=0.5, **kw),
    lambda **kw: tf.with_weights(weights=torch.arange(5.0), **kw).weights,
    lambda **kw: tf.placement_criterion(accessible=[[0, 1], [2, 5]], T=5.0, **kw),
    lambda **kw: tf.place_sensors(k=2, T=5.0, **kw).accessible,
], ids=["gramian_trace", "trace_bounds", "prior_covariance", "with_weights",
        "placement_criterion", "place_sensors"])
def test_net_keyword_gives_the_result_of_network(call):
    g = tf.chain(6)
    new = call(network=g)
    with pytest.warns(DeprecationWarning, match="net= is deprecated; use network="):
        old = call(net=g)
    assert torch.equal(torch.as_tensor(old), torch.as_tensor(new))


def _public_signatures():
    """``(name, signature)`` of every function in ``torchfield.__all__`` and every public
    method (``__init__`` included) of its classes."""
    for name in tf.__all__:
        obj = getattr(tf, name)
        if inspect.isclass(obj):
            members = [(f"{name}.{m}", f) for m, f in inspect.getmembers(obj)
                       if callable(f) and (not m.startswith("_") or m == "__init__")]
        elif callable(obj):
            members = [(name, obj)]
        else:
            continue
        for label, f in members:
            try:
                yield label, inspect.signature(f)
            except (TypeError, ValueError):  # builtins without a signature
                continue


def test_public_signatures_spell_network_and_accessible_one_way():
    seen = list(_public_signatures())
    assert len(seen) > 100
    bad = [(label, p) for label, sig in seen for p in sig.parameters if p in ("net", "sensors")]
    assert not bad, f"use network= / accessible=: {bad}"


# ------------------------------------------------------------------ one rule per kind of number
def test_k_has_one_rule_wherever_it_is_given():
    from torchfield.validate import check_k

    net = tf.grid(4)
    for bad, err in ((3.0, TypeError), (True, TypeError), (0, ValueError), (17, ValueError)):
        with pytest.raises(err, match="number of accessible robots k"):
            check_k(bad, net.n)
        with pytest.raises(err, match="number of accessible robots k"):
            net.first(bad)
        with pytest.raises(err, match="number of accessible robots k"):
            tf.place_sensors(net, bad, T=1.0, rate=5.0)
    assert check_k(np.int64(3), 16) == 3 and net.first(np.int32(2)).tolist() == [0, 1]


def test_lam_and_index_lists_have_one_rule():
    from torchfield.validate import check_lam, index_list

    assert check_lam(np.float32(0.5)) == 0.5 and check_lam(torch.tensor(2.0)) == 2.0
    for bad, err in (("1e-3", TypeError), (True, TypeError), (-1.0, ValueError), (float("inf"), ValueError)):
        with pytest.raises(err, match="regularisation lam"):
            check_lam(bad)
        with pytest.raises(err, match="regularisation lam"):
            tf.Observer(tf.chain(5), [0], T=1.0, rate=5.0).normal_equations(bad)
    assert index_list([3, 1], 4, "fixed") == [3, 1]
    for bad, match in (([1, 1], "duplicate"), ([4], "out-of-range"), ([0.5], "integer"),
                       (torch.tensor([True, False]), "boolean")):
        with pytest.raises((TypeError, ValueError), match=match):
            index_list(bad, 4, "fixed")
