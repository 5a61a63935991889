"""The normal equations ``(G + lam I) x = b`` of an observer, in the form that suits it (SPEC §3, §4).

One entry point, :func:`normal_equations`, returns an object with the interface of
:class:`~torchfield.normal.base.NormalEquations` (products, right-hand side, shift to
another lam, spectrum, solve, diagonals). The forms (:data:`FORMS`):

``sweep``   matrix-free: a forward and an adjoint sweep per product; any N, any propagator.
``dense``   G as an N x N matrix in robot coordinates (closed form for spectral
            propagators, probed by N sweeps otherwise).
``kernel``  matrix-free for the spectral propagators: the time kernel in low rank, so a
            product costs ~2 x 25 transforms instead of the sweeps' 2 (M + 1).
``modal``   G in the spectral propagator's modal coordinates, ``(V_S^T V_S) o K``: closed
            form in O(N^2 k), no O(N^3) change of basis.
``rows``    a grid read on whole rows (any exact propagator): one ``l2 x l2`` block per column
            frequency, formed chunk by chunk (O(l1 l2^3) to factor; N = 10^6 fits in memory).
``matrix``  the cheapest of rows / modal / dense that applies (``"gramian"`` is an alias).
``auto``    rows where it applies; modal for spectral propagators up to
            :data:`MATRIX_MAX_N` robots and kernel above; sweeps otherwise.

Per-robot sample times (SPEC §13) have no closed-form time kernel: ``auto``/``matrix`` give
``modal`` (``R^T diag(w) R`` from the modal rows R of the samples held) for the spectral
propagators and ``dense`` otherwise; ``sweep`` and ``dense`` apply to every propagator that
takes such times, ``kernel`` and ``rows`` to none.

``prior=`` (a :class:`~torchfield.normal.prior.PriorPrecision`) adds the precision
``Lam = sigma^2 h C^-1`` of a Gaussian prior covariance ``C`` to ``lam I`` (SPEC §8, "Smooth
priors"). Solves need ``Lam`` in the form's coordinates as one block: ``dense`` and ``modal``
(``Lam_modal = V^T Lam V``); ``auto``/``matrix`` then hold G in one of those instead of ``rows``.
The matrix-free forms apply ``Lam`` as a product (``C^-1 v`` by ``cholesky_solve``).
"""

from __future__ import annotations

import torch

from ..memory import check_memory
from ..plan import CHUNK_ELEMENTS, FORMS, MATRIX_MAX_N
from ..timekernel import sampled_kernel
from . import forms
from .base import DivergenceError, NormalEquations, check_lam
from .forms import BlockForm, KernelForm, RowsForm, SweepForm
from .prior import PriorPrecision

__all__ = ["FORMS", "MATRIX_MAX_N", "DivergenceError", "NormalEquations", "PriorPrecision",
           "check_lam", "normal_equations", "resolve_form", "sampled_kernel"]

def resolve_form(obs, form: str = "auto") -> str:
    """The concrete form ``form`` means for this observer (its :attr:`~torchfield.observer.Observer.plan`)."""
    return obs.plan.form(form)


def _check_matrix(obs, nb: int, bs: int, form: str, chunked: bool = False):
    elements = obs.topologies * nb * bs * bs
    if chunked and elements > forms.CACHE_ELEMENTS:  # formed and factored a chunk at a time
        elements = forms.CHUNK_ELEMENTS
    item = torch.finfo(obs.dtype).bits // 8
    nbytes = 3 * elements * item
    if form == "modal" and obs.sampling.mask is not None:
        # masked_modal_gramian: the (M+1, N) decay table and a chunk of sample rows with its copy
        nbytes += ((obs.M + 1) * obs.n + 2 * (1 << 22)) * item

    check_memory(nbytes, f"the {form} form of the sampled Gramian (G = {obs.topologies}, N = {obs.n})",
                 hint="use form='sweep' (matrix-free) or a smaller network", device=obs.device)


def _dense_builder(obs):
    P = obs.propagator

    def build(lo, hi):
        # closed form for the spectral propagators (every sample received), else None
        Gm = P.gramian(obs.M) if obs.sampling.mask is None else None
        if Gm is None and obs.n * (obs.M + 1) * obs.k * obs.topologies <= CHUNK_ELEMENTS \
                and not obs.plan.closed_form_time:
            # Lost samples, switching networks: G = Y^T W Y from the exact reads Y of the unit
            # fields (N, (M+1) k), one forward pass and one GEMM instead of N adjoint sums
            eye = torch.eye(obs.n, dtype=obs.dtype, device=obs.device).expand(obs.topologies, -1, -1)
            Y = obs.forward(eye)  # (G, N, M+1, k)
            Gm = torch.matmul(obs.weighted(Y).flatten(2), Y.flatten(2).transpose(1, 2))
        elif Gm is None:
            cols, chunk = [], 256
            eye = torch.eye(obs.n, dtype=obs.dtype, device=obs.device)
            for start in range(0, obs.n, chunk):
                e = eye[start:start + chunk].expand(obs.topologies, -1, -1)
                cols.append(obs.adjoint(obs.weighted(obs.forward(e))))
            Gm = torch.cat(cols, dim=1)
        return (0.5 * (Gm + Gm.transpose(1, 2)))[:, None]

    return build


def normal_equations(obs, lam: float = 0.0, form: str = "auto",
                     prior: PriorPrecision | None = None) -> NormalEquations:
    """``G + lam I`` (``+ Lam`` with ``prior``) of ``obs`` in the form ``form`` (module docstring).

    Forms are built once per observer and cached on it; the returned object is a
    :meth:`~NormalEquations.shift` of the cached one, so its factorisations are shared
    between calls and between values of lam.

    Parameters
    ----------
    obs : Observer
        The measurement model whose sampled Gramian G is meant.
    lam : float
        The Tikhonov weight (>= 0, finite; units of G: s).
    form : str
        One of :data:`FORMS` (``"gramian"`` is an alias of ``"matrix"``); default ``"auto"``.
    prior : PriorPrecision, optional
        A prior precision ``Lam`` (N, N) added to ``lam I`` (``ne.prior``); with it ``auto`` and
        ``matrix`` resolve to ``modal``/``dense`` where they would be ``rows``.

    Returns
    -------
    NormalEquations
        Products ``(G + lam I) v``, the right-hand side, solves and diagonals, on (G, B, N) tensors.

    Raises
    ------
    ValueError
        On an invalid ``lam``, an unknown form, or a form that does not apply to ``obs``
        (``modal``/``kernel`` without a spectral propagator, ``rows`` off a whole-row grid).
    MemoryLimitError
        If a matrix form would not fit in memory.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> obs = tf.Observer(tf.chain(8), [0], T=5.0, rate=10.0)
    >>> ne = tf.normal_equations(obs, lam=1e-3, form="dense")
    >>> ne.form, ne.lam, ne.diagonal().shape
    ('dense', 0.001, torch.Size([1, 8]))
    >>> v = torch.ones(1, 1, 8, dtype=torch.float64)
    >>> torch.allclose(ne.solve(ne.matvec(v)), v)
    True
    """
    lam = check_lam(lam)
    concrete = obs.plan.form(form, prior=prior is not None)
    forms = obs.cache.forms
    if concrete not in forms:
        if concrete == "sweep":
            ne = SweepForm(obs, 0.0)
        elif concrete == "kernel":
            ne = KernelForm(obs, 0.0)
        elif concrete == "rows":
            l1, l2 = obs.network.shape
            _check_matrix(obs, l1, l2, "rows", chunked=True)
            ne = RowsForm(obs, 0.0, list(obs.plan.rows))
        elif concrete == "modal":
            _check_matrix(obs, 1, obs.n, "modal")
            P, M, mask = obs.propagator, obs.M, obs.sampling.mask
            if mask is None:
                build = lambda lo, hi: P.modal_gramian(M)[:, None]
            elif obs._sample_rows() is not None:  # per-robot times: sum_s w_s r_s r_s^T
                build = lambda lo, hi: obs._sample_rows()[0].gram()[:, None]
            elif obs.sampling.irregular:  # per-robot times: each sample's own weight W_ma
                build = lambda lo, hi: P.masked_modal_gramian(
                    M, mask, obs.sampling.sample_weights(), obs.times)[:, None]
            else:  # lost samples: built once here (the propagator keeps the full one)
                build = lambda lo, hi: P.masked_modal_gramian(M, mask, obs.weights)[:, None]
            ne = BlockForm(obs, 0.0, "modal", build, 1, obs.n, encode=P.encode, decode=P.decode,
                           cache_blocks=mask is not None)
        else:
            _check_matrix(obs, 1, obs.n, "dense")
            ne = BlockForm(obs, 0.0, "dense", _dense_builder(obs), 1, obs.n)
        forms[concrete] = ne
    return forms[concrete].shift(lam).with_prior(prior)
