"""Property-based: on random small problems a reconstruction either refuses with a clear error
or returns fields whose ``converged`` and ``error_bound`` are true statements.

The default run tries a few dozen examples in seconds; ``HYPOTHESIS_PROFILE=slow`` tries more.
"""

import os
import warnings

import numpy as np
import pytest
import torch
from conftest import dense_gramian, trapezoid
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchfield as tf

settings.register_profile("default", max_examples=30, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("slow", max_examples=400, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@st.composite
def problems(draw):
    n = draw(st.integers(3, 9))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    edges = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=len(pairs)))
    weighted = draw(st.booleans())
    weights = [draw(st.floats(0.3, 3.0)) for _ in edges] if weighted else None
    k = draw(st.integers(1, n))
    acc = draw(st.permutations(range(n)))[:k]
    T = draw(st.sampled_from([0.5, 1.0, 2.0, 3.0]))
    rate = draw(st.sampled_from([2.0, 5.0, 10.0]))
    lam = draw(st.one_of(st.just(0.0), st.floats(-10, 0).map(lambda e: 10.0 ** e)))
    method = draw(st.sampled_from(["auto", "direct", "cg", "adam"]))
    dtype = draw(st.sampled_from([torch.float64, torch.float32]))
    prop = draw(st.sampled_from(["auto", "expm", "eigh", "chebyshev"]))
    unobs = draw(st.sampled_from(["error", "prior"]))
    seed = draw(st.integers(0, 2**16))
    return {"n": n, "edges": edges, "weights": weights, "acc": sorted(acc), "T": T, "rate": rate, "lam": lam,
                "method": method, "dtype": dtype, "prop": prop, "unobs": unobs, "seed": seed}


def _reference(net, acc, T, rate, y, lam):
    """x* by a dense float64 numpy solve, and the size of its own rounding error."""
    import scipy.linalg

    L = net.dense_laplacian().numpy()
    G = dense_gramian(L, acc, T, rate)
    M = round(T * rate)
    w = trapezoid(M, rate)
    b = sum(w[m] * scipy.linalg.expm(-L * m / rate)[acc].T @ y[m] for m in range(M + 1))
    A = G + lam * np.eye(net.n)
    ev = np.linalg.eigvalsh(A)
    if ev[0] <= 1e3 * np.finfo(float).eps * ev[-1]:
        return None, np.inf
    x = np.linalg.solve(A, b)
    return x, 50 * np.finfo(float).eps * ev[-1] / ev[0]


@given(problems())
def test_a_reconstruction_is_refused_or_tells_the_truth(p):
    torch.manual_seed(p["seed"])
    try:
        net = tf.from_edges(p["edges"], p["n"], weights=p["weights"])
        obs = tf.Observer(net, p["acc"], T=p["T"], rate=p["rate"], propagator=p["prop"], dtype=p["dtype"])
        x = torch.rand(p["n"], dtype=torch.float64)
        y = obs.observe(x.to(p["dtype"]))
        opts = {"max_iter": 300} if p["method"] == "adam" else {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tf.AccuracyWarning)
            res = tf.reconstruct(obs, y, p["lam"], method=p["method"], unobservable=p["unobs"], **opts)
    except (ValueError, TypeError, tf.DivergenceError) as e:
        assert str(e)  # a message, never a bare exception from inside torch
        return
    xhat = res.x0.double().numpy()
    assert np.isfinite(xhat).all()
    xstar, ref_err = _reference(net, p["acc"], p["T"], p["rate"], y.double().numpy(), p["lam"])
    bound = float(res.error_bound)
    if xstar is None:  # singular to float64: x* is not resolved, nothing may claim to reach it
        assert not res.converged.item()
        return
    if res.unobservable is not None:
        xstar = np.where(res.unobservable.numpy(), 0.0, xstar)  # the prior (zero) there
    dist = np.linalg.norm(xhat - xstar) / max(np.linalg.norm(xstar), 1e-300)
    if ref_err < 1e-6:  # the reference itself is trustworthy to ref_err
        assert bound >= dist - 2 * ref_err, (bound, dist, ref_err)
        if res.converged.item():
            assert dist <= 1e-3 + 2 * ref_err
    assert res.converged.item() == (bound <= 1e-3 and res.converged.item())


def _extreme_case(rng):
    """A random small problem at the extremes: data 1e-200..1e200, link weights spanning
    1e0..1e14, T * rate from 1 to 2000 samples, lam from 1e-10 to 1."""
    n = int(rng.integers(3, 7))
    edges = [(i, int(rng.integers(0, i))) for i in range(1, n)]  # a random tree: connected
    spread = 10.0 ** rng.uniform(0, 14)
    weights = (10.0 ** rng.uniform(0, np.log10(spread), len(edges))).tolist()
    k = int(rng.integers(1, n))
    acc = sorted(rng.permutation(n)[:k].tolist())
    rate = float(rng.choice([1.0, 10.0, 100.0]))
    T = float(rng.choice([1.0, 5.0, 20.0])) if rate < 100 else float(rng.choice([0.01, 0.1, 20.0]))
    return {"edges": edges, "n": n, "weights": weights, "acc": acc, "T": T, "rate": rate,
            "scale": 10.0 ** rng.uniform(-200, 200), "lam": 10.0 ** rng.uniform(-10, 0),
            "method": str(rng.choice(["auto", "cg", "direct"])),
            "prop": str(rng.choice(["auto", "expm"])), "seed": int(rng.integers(2**16))}


@pytest.mark.slow
def test_extremes_never_certify_a_wrong_answer():
    """120 problems at the extremes of scale, stiffness and sampling: a result is refused with a
    message, or its error_bound holds against the exact minimiser (mpmath, 60 digits), and
    converged=True only within max_error_bound."""
    from conftest import mp_minimiser

    rng = np.random.default_rng(20261217)
    certified = 0
    for case in range(120):
        p = _extreme_case(rng)
        gen = torch.Generator().manual_seed(p["seed"])
        x = (torch.rand(p["n"], generator=gen, dtype=torch.float64) - 0.3) * p["scale"]
        try:
            net = tf.from_edges(p["edges"], p["n"], weights=p["weights"])
            obs = tf.Observer(net, p["acc"], T=p["T"], rate=p["rate"], propagator=p["prop"])
            y = obs.observe(x)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", tf.AccuracyWarning)
                res = tf.reconstruct(obs, y, p["lam"], method=p["method"])
        except (ValueError, TypeError, tf.DivergenceError) as e:
            assert str(e), p  # a message, never a bare exception from inside torch
            continue
        xstar = mp_minimiser(net.dense_laplacian().numpy(), p["acc"], p["T"], p["rate"],
                             y.numpy(), p["lam"])
        s = np.abs(xstar).max()  # norms of 1e200-sized vectors overflow: compare scaled
        dist = np.linalg.norm((res.x0.numpy() - xstar) / s) / np.linalg.norm(xstar / s)
        bound = float(res.error_bound)
        assert dist <= bound, (case, p, dist, bound)
        if res.converged.item():
            certified += 1
            assert bound <= 1e-3, (case, p, bound)
    assert certified >= 30  # the test also sees certified answers, not only refusals
