"""The gradient's small elementwise passes on one thread (torchfield.propagators.serial): the
same gradient as with every pass on every thread and as autograd, and the caller's thread
count left as it was, also when the input checks refuse the data."""

import pytest
import torch

import torchfield as tf
import torchfield.propagators as propagators


@pytest.mark.parametrize("side, propagator", [(6, "eigh"), (8, "spectral")])
def test_gradient_with_serial_passes_matches_threaded_and_autograd(two_threads, monkeypatch, side,
                                                                   propagator):
    net = tf.grid(side)
    obs = tf.Observer(net, net.ratio(0.25), T=3.0, rate=10.0, propagator=propagator)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, net.n, generator=g, dtype=torch.float64)
    y = obs.observe(torch.randn(2, net.n, generator=g, dtype=torch.float64), noise=0.1, generator=g)
    J, grad = obs.objective_and_gradient(x, y, lam=1e-3)
    assert torch.get_num_threads() == 2
    monkeypatch.setattr(propagators, "SERIAL_ELEMENTS", 0)  # every pass on every thread
    J0, grad0 = obs.objective_and_gradient(x, y, lam=1e-3)
    torch.testing.assert_close(grad, grad0, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(J, J0, rtol=1e-12, atol=0)
    xr = x.clone().requires_grad_(True)  # autograd through the traced forward map
    obs.objective(xr, y, lam=1e-3, adjoint=False).sum().backward()
    torch.testing.assert_close(grad, xr.grad, rtol=1e-10, atol=1e-12)


def test_thread_count_restored_when_checks_refuse(two_threads):
    net = tf.grid(4)
    obs = tf.Observer(net, [0, 5], T=1.0, rate=10.0)
    y = obs.observe(torch.randn(net.n, dtype=torch.float64))
    y[3, 1] = float("inf")
    with pytest.raises(ValueError, match="NaN or inf"):
        obs.gradient(torch.zeros(net.n, dtype=torch.float64), y)
    assert torch.get_num_threads() == 2


def test_serial_means_small_and_on_the_cpu():
    t = torch.zeros(3)
    assert propagators.serial(t, propagators.SERIAL_ELEMENTS)
    assert not propagators.serial(t, propagators.SERIAL_ELEMENTS + 1)
    assert not propagators.serial(torch.zeros(3, device="meta"), 1)
