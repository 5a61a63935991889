"""The propagator ``eigh`` (SPEC §2, §4): exact through the eigendecomposition
``L = V diag(lambda) V^T`` of the dense Laplacian, with its kernel put in exactly (and, for
unweighted lattices, the analytic spectrum and basis); a modal state, O(N k) reads.
"""

from __future__ import annotations

import math

import torch

from ..spectra import laplacian_eigh
from .expm import _dense_laplacians
from .lattice import lattice_transform
from .modal import _ModalPropagator

__all__ = ["EighPropagator"]


class EighPropagator(_ModalPropagator):
    """Exact through ``torch.linalg.eigh`` of the dense Laplacian (no gradient flows through
    it), with the Laplacian's kernel put in exactly; for unweighted lattices, the analytic
    spectrum and the orthonormal DCT/Hartley basis as a dense matrix instead."""

    name = "eigh"
    _batched = ("acc", "mu", "decay", "V", "Vc", "kernel_dim")

    def __init__(self, networks, acc, h, dtype, device):
        super().__init__(networks, acc, h, dtype, device)
        n = self.n
        with torch.no_grad():
            # The kernel put in exactly (torchfield.spectra): the slowest modes, which never
            # decay, carry no eigensolver error (product_error needs no factor T for them). A
            # lattice's whole spectrum is known: its analytic eigenvalues (relative-accurate)
            # and orthonormal basis.
            G = len(networks)
            lam = torch.empty(G, n, dtype=dtype, device=device)
            V = torch.empty(G, n, n, dtype=dtype, device=device)
            self.kernel_dim = [0] * G  # 0: the whole spectrum is exact
            general = [g for g, net in enumerate(networks) if not (net.is_lattice and not net.is_weighted)]
            if general:  # a dense Laplacian only for these: a lattice needs none
                L = _dense_laplacians([networks[g] for g in general], dtype, device)
                lg, Vg, dims = laplacian_eigh(L, [networks[g].component_labels() for g in general])
                for j, g in enumerate(general):
                    lam[g], V[g], self.kernel_dim[g] = lg[j], Vg[j], int(dims[j])
            eye = torch.eye(n, dtype=dtype, device=device)
            for g, net in enumerate(networks):
                if g not in general:
                    V[g] = lattice_transform(eye, net.kind, net.shape)  # rows: encode(e_i)
                    lam[g] = net.analytic_eigenvalues(dtype, device)
        self.kernel_dim = torch.tensor(self.kernel_dim)  # (G,) components per topology (0: exact)
        self.V = V
        self._set_spectrum(lam)
        self.Vc = torch.gather(V, 1, self.acc[:, :, None].expand(self.topologies, self.k, self.n))

    def product_error(self, T: float) -> float:
        """The eigensolver's backward error ``delta = (8 + sqrt N) eps ||L||`` (twice: the exact
        kernel put in moves the rest by at most as much), carried through the flow on
        the complement of the kernel, where both the computed and the true propagator decay
        at least like ``exp(-mu t)``, ``mu = lam_c - 2 delta`` (``lam_c`` the smallest computed
        non-zero eigenvalue): ``2 delta max_{t <= T} t exp(-mu t)``."""
        eps = torch.finfo(self.dtype).eps
        # ||L - s K K^T|| = max(lambda_max, s) = lambda_max (s is 1e-3 of Gershgorin's bound)
        norm = max(float(self.mu.abs().amax()), 1e-3 * self._norm_L())
        delta = 2 * (8 + math.sqrt(self.n)) * eps * norm
        worst = 0.0
        for g, c in enumerate(self.kernel_dim.tolist()):
            if c == 0 or c >= self.n:  # an exact (lattice) spectrum, or nothing but the kernel
                continue
            mu = max(0.0, float(self.mu[g, c]) - delta)
            worst = max(worst, T * math.exp(-mu * T) if mu * T <= 1 else 1.0 / (math.e * mu))
        return delta * worst

    def encode(self, x):
        return torch.matmul(x, self.V)

    def decode(self, s):
        return torch.matmul(s, self.V.transpose(1, 2))

    def _Vc(self, dim):
        return self.Vc.reshape(self.topologies, *([1] * (dim - 3)), self.k, self.n)

    def read(self, s):
        return torch.matmul(s, self._Vc(s.dim()).transpose(-1, -2))

    def scatter(self, r):
        return torch.matmul(r, self._Vc(r.dim()))

    def accessible_modes(self):
        return self.Vc
