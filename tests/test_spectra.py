"""The Laplacian eigenbasis with its kernel put in exactly (torchfield.spectra), against numpy."""

from __future__ import annotations

import numpy as np
import torch

import torchfield as tf
from torchfield.spectra import component_labels, laplacian_eigh

F64 = torch.float64


def _two_components():
    """A random geometric graph and a ring, side by side, one link of the graph at weight 0."""
    a = tf.random_geometric(12, 0.45, seed=1).dense_laplacian(F64)
    b = tf.ring(5).dense_laplacian(F64)
    L = torch.block_diag(a, b)
    i, j = map(int, torch.nonzero(torch.triu(a, 1))[0])
    L[i, j] = L[j, i] = 0.0  # a cut link: no link (it may split the graph further)
    L.diagonal().copy_(-(L - torch.diag(L.diagonal())).sum(1))
    return L


def test_the_eigenbasis_matches_numpy_and_its_kernel_is_exact():
    L = _two_components()
    lam, V, c = laplacian_eigh(L)
    A = L.numpy()
    labels = component_labels(L).numpy()
    import scipy.sparse.csgraph as cg
    from scipy.sparse import csr_matrix
    ncomp, ref_labels = cg.connected_components(csr_matrix(np.abs(A - np.diag(np.diag(A))) > 0))
    assert int(c) == ncomp >= 2 and len(set(labels)) == ncomp
    assert (lam[:ncomp] == 0).all()  # exactly
    np.testing.assert_allclose(np.sort(lam.numpy()), np.clip(np.linalg.eigvalsh(A), 0, None),
                               atol=1e-12 * np.abs(A).max())
    Vn = V.numpy()
    np.testing.assert_allclose(Vn.T @ Vn, np.eye(len(A)), atol=1e-13)
    np.testing.assert_allclose(A @ Vn, Vn * lam.numpy(), atol=1e-12 * np.abs(A).max())
    # the kernel columns are the normalised indicators of the components, exactly constant
    for col in range(ncomp):
        v = Vn[:, col]
        on = v != 0
        assert len(set(labels[on])) == 1 and np.ptp(v[on]) == 0.0
        assert abs(np.linalg.norm(v) - 1) < 1e-15


def test_a_batch_equals_each_alone_and_labels_may_be_given():
    nets = [tf.random_geometric(10, 0.5, seed=s) for s in range(3)]
    L = torch.stack([n.dense_laplacian(F64) for n in nets])
    lam, V, c = laplacian_eigh(L, [n.component_labels() for n in nets])
    for g, net in enumerate(nets):
        lg, Vg, cg_ = laplacian_eigh(L[g])
        assert int(c[g]) == int(cg_) == int(net.component_labels().max()) + 1
        torch.testing.assert_close(lam[g], lg, atol=1e-12, rtol=0)
        # eigenvectors agree up to sign where eigenvalues are simple
        dots = (V[g] * Vg).sum(0).abs()
        simple = torch.cat([torch.tensor([True]), (lg[1:] - lg[:-1]) > 1e-8])
        simple = simple & torch.cat([(lg[1:] - lg[:-1]) > 1e-8, torch.tensor([True])])
        assert bool((dots[simple] > 1 - 1e-10).all())
