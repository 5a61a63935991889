"""Input layout (torchfield.layout): shapes broadcast as NumPy does, without torch.fx."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from torchfield.layout import broadcast_shapes

dims = st.lists(st.sampled_from([0, 1, 2, 3, 5]), max_size=4).map(tuple)


@given(dims, dims)
def test_broadcast_shapes_is_numpys_rule(a, b):
    try:
        want = tuple(np.broadcast_shapes(a, b))
    except ValueError:
        with pytest.raises(RuntimeError):
            broadcast_shapes(a, b)
        return
    assert broadcast_shapes(a, b) == want


def test_a_reconstruction_does_not_import_sympy():
    """torch.broadcast_shapes imports torch.fx and sympy on first use (~0.5-1 s per process)."""
    code = ("import sys, torchfield as tf\n"
            "net = tf.grid(4); obs = tf.Observer(net, net.first(4), T=2.0)\n"
            "tf.reconstruct(obs, obs.observe(tf.gaussian_field(net.positions)))\n"
            "print('sympy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "False"
