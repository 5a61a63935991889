"""Small-tensor loops on one thread (torchfield.threads) and where the library uses it."""

import pytest
import torch

import torchfield as tf
from torchfield.threads import SMALL_ELEMENTS, is_small, single_threaded, threads_per_job


def test_single_threaded_restores_the_count_also_on_error(two_threads):
    with single_threaded():
        assert torch.get_num_threads() == 1
        with single_threaded():  # nested
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with pytest.raises(RuntimeError, match="inside"):
        with single_threaded():
            raise RuntimeError("inside")
    assert torch.get_num_threads() == 2
    with single_threaded(enabled=False):
        assert torch.get_num_threads() == 2


def test_is_small_counts_elements_and_stored_values_on_the_cpu():
    assert is_small(torch.zeros(SMALL_ELEMENTS), torch.zeros(3, 3))
    assert not is_small(torch.zeros(SMALL_ELEMENTS + 1))
    sparse = tf.chain(SMALL_ELEMENTS).laplacian()  # 3N - 2 stored values
    assert not is_small(sparse) and is_small(tf.chain(1000).laplacian())
    assert is_small(torch.zeros(10), limit=10) and not is_small(torch.zeros(11), limit=10)


def test_threads_per_job_splits_the_cores():
    assert threads_per_job(2, cores=2) == 1 and threads_per_job(1, cores=16) == 16
    assert threads_per_job(3, cores=16) == 5 and threads_per_job(8, cores=2) == 1
    assert threads_per_job(1) >= 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="n_jobs must be an integer"):
            threads_per_job(bad, cores=2)
    with pytest.raises(ValueError, match="cores must be an integer"):
        threads_per_job(1, cores=0)


def _spy_threads(monkeypatch, cls, method):
    """Record torch.get_num_threads() inside cls.method."""
    seen = []
    original = getattr(cls, method)

    def spy(self, *args, **kwargs):
        seen.append(torch.get_num_threads())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cls, method, spy)
    return seen


def test_a_schedules_intervals_run_on_one_thread_and_give_the_same_numbers(two_threads, monkeypatch):
    from torchfield.propagators import EighPropagator, ExpmPropagator

    a = tf.from_edges([(0, 1), (1, 2), (3, 4)], 5)
    b = tf.from_edges([(0, 4), (1, 2), (2, 3)], 5)
    sched = tf.switching([a, b, a], [0.0, 0.75, 1.3])
    x = torch.randn(3, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    reads = _spy_threads(monkeypatch, EighPropagator, "time_reads")
    inits = _spy_threads(monkeypatch, EighPropagator, "__init__")
    obs = tf.Observer(sched, [0], T=2.0, rate=10.0)
    y = obs.observe(x)
    assert inits and set(inits) == {1} and reads and set(reads) == {1}
    assert torch.get_num_threads() == 2  # restored after each call
    # the same numbers as the dense reference, whatever the thread count
    ref = tf.Observer(sched, [0], T=2.0, rate=10.0, propagator="expm")
    steps = _spy_threads(monkeypatch, ExpmPropagator, "step")
    assert torch.allclose(ref.observe(x), y, rtol=0, atol=1e-12) and set(steps) == {1}
    # many fields: the states are no longer small, the thread count is left alone
    big = torch.randn(SMALL_ELEMENTS // 5 + 1, 5, dtype=torch.float64)
    reads.clear()
    obs.observe(big)
    assert set(reads) == {2}


def test_polynomial_steps_on_small_tensors_run_on_one_thread(two_threads, monkeypatch):
    from torchfield.propagators import ChebyshevPropagator, RK4Propagator

    seen = []
    original = torch.sparse.mm
    monkeypatch.setattr(torch.sparse, "mm", lambda *a: (seen.append(torch.get_num_threads()), original(*a))[1])
    net = tf.chain(8)
    x = torch.randn(8, dtype=torch.float64)
    ref = tf.Observer(net, [0], T=1.0, propagator="eigh").observe(x)
    for prop in ("rk4", "chebyshev"):
        seen.clear()
        y = tf.Observer(net, [0], T=1.0, propagator=prop).observe(x)
        assert seen and set(seen) == {1} and torch.allclose(y, ref, rtol=0, atol=1e-10)
    assert torch.get_num_threads() == 2
    assert RK4Propagator._ops_per_product == 3 and ChebyshevPropagator._ops_per_product == 7


def test_the_module_examples_run():
    import doctest

    import torchfield.threads as threads

    assert doctest.testmod(threads).failed == 0
