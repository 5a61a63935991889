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

``prior=`` (a :class:`~torchfield.normal.prior.PriorPrecision`) adds the precision
``Lam = sigma^2 h C^-1`` of a Gaussian prior covariance ``C`` to ``lam I`` (SPEC §8, "Smooth
priors"). Solves need ``Lam`` in the form's coordinates as one block: ``dense`` and ``modal``
(``Lam_modal = V^T Lam V``); ``auto``/``matrix`` then hold G in one of those instead of ``rows``.
The matrix-free forms apply ``Lam`` as a product (``C^-1 v`` by ``cholesky_solve``).
"""

from __future__ import annotations

import torch

from ..propagators import _ModalPropagator, whole_rows
from . import forms
from .base import DivergenceError, NormalEquations, check_lam
from .forms import BlockForm, KernelForm, RowsForm, SweepForm
from .kernel import sampled_kernel
from .prior import PriorPrecision

__all__ = ["FORMS", "MATRIX_MAX_N", "DivergenceError", "NormalEquations", "PriorPrecision",
           "check_lam", "normal_equations", "resolve_form", "sampled_kernel"]

FORMS = ("auto", "sweep", "kernel", "dense", "modal", "rows", "matrix")

#: ``auto`` holds G as one N x N matrix (modal form) up to this many robots (512 MiB in
#: float64). Beyond it, products are sweeps.
MATRIX_MAX_N = 8192


def _rows(obs):
    """The accessible rows of each topology when all are the same unweighted grid read on
    whole rows and the propagator is exact (G itself is diagonalised by the 2-D DCT,
    whichever exact propagator runs the sweeps), else None."""
    first = obs.networks[0]
    if not obs.propagator.exact:  # rk4/chebyshev: G is that of their polynomial (probed)
        return None
    if first.kind != "grid" or first.is_weighted or any(
            net.kind != "grid" or net.shape != first.shape or net.is_weighted for net in obs.networks):
        return None
    l1, l2 = first.shape
    return whole_rows(obs.propagator.acc, l1, l2)


def resolve_form(obs, form: str = "auto") -> str:
    """The concrete form ``form`` means for this observer."""
    if form == "gramian":
        form = "matrix"
    if form not in FORMS:
        raise ValueError(f"unknown form {form!r}; choose from {list(FORMS)}")
    modal = isinstance(obs.propagator, _ModalPropagator)
    sampling = obs.sampling
    if sampling.mask is not None or not obs.propagator.has_step:
        # Lost samples: G = sum_m C^T W_m C in time, not the closed-form time kernel of the
        # modal/kernel/rows forms. Dense G (probed through the exact time reads) where one
        # mask serves every field; per-field masks give each field its own G: sweeps only.
        if sampling.per_field:
            if form not in ("auto", "sweep"):
                raise ValueError(f"per-field masks give every field its own Gramian: the {form} "
                                 "form holds one per topology; use form='sweep' (method='cg'), or "
                                 "one mask shared by the fields")
            return "sweep"
        # One mask on a spectral propagator: the modal form, the full closed form less the
        # lost samples' terms (_ModalPropagator.masked_modal_gramian).
        masked_modal = modal and sampling.mask is not None
        if form in ("kernel", "rows") or (form == "modal" and not masked_modal):
            raise ValueError(f"the {form} form sums the full time series of one network in closed "
                             "form; with lost samples or switching networks use 'dense', 'sweep' "
                             "or 'auto'" + (" ('modal' too, with lost samples)" if modal else ""))
        if form == "matrix" or (form == "auto" and obs.n <= MATRIX_MAX_N):
            return "modal" if masked_modal else "dense"
        return "sweep" if form == "auto" else form
    if form in ("auto", "matrix"):
        if _rows(obs) is not None:
            return "rows"
        if modal and (form == "matrix" or obs.n <= MATRIX_MAX_N):
            return "modal"
        if form == "matrix":
            return "dense"
        return "kernel" if modal else "sweep"
    if form in ("modal", "kernel") and not modal:
        raise ValueError(f"the {form} form needs a spectral propagator (eigh or spectral), not "
                         f"{obs.propagator_name!r}")
    if form == "rows" and _rows(obs) is None:
        raise ValueError("the rows form needs a grid with the spectral propagator whose accessible "
                         "robots are whole rows")
    return form


def _check_matrix(obs, nb: int, bs: int, form: str, chunked: bool = False):
    elements = obs.G * nb * bs * bs
    if chunked and elements > forms.CACHE_ELEMENTS:  # formed and factored a chunk at a time
        elements = forms.CHUNK_ELEMENTS
    item = torch.finfo(obs.dtype).bits // 8
    nbytes = 3 * elements * item
    if form == "modal" and obs.sampling.mask is not None:
        # masked_modal_gramian: the (M+1, N) decay table and a chunk of sample rows with its copy
        nbytes += ((obs.M + 1) * obs.n + 2 * (1 << 22)) * item
    from ..memory import check_memory

    check_memory(nbytes, f"the {form} form of the sampled Gramian (G = {obs.G}, N = {obs.n})",
                 hint="use form='sweep' (matrix-free) or a smaller network", device=obs.device)


def _dense_builder(obs):
    P = obs.propagator

    def build(lo, hi):
        # closed form for the spectral propagators (every sample received), else None
        Gm = P.gramian(obs.M) if obs.sampling.mask is None else None
        if Gm is None and obs.n * (obs.M + 1) * obs.k * obs.G <= forms.CHUNK_ELEMENTS \
                and (obs.sampling.mask is not None or not P.has_step):
            # Lost samples, switching networks: G = Y^T W Y from the exact reads Y of the unit
            # fields (N, (M+1) k), one forward pass and one GEMM instead of N adjoint sums
            eye = torch.eye(obs.n, dtype=obs.dtype, device=obs.device).expand(obs.G, -1, -1)
            Y = obs.forward(eye)  # (G, N, M+1, k)
            Gm = torch.matmul(obs.weighted(Y).flatten(2), Y.flatten(2).transpose(1, 2))
        elif Gm is None:
            cols, chunk = [], 256
            eye = torch.eye(obs.n, dtype=obs.dtype, device=obs.device)
            for start in range(0, obs.n, chunk):
                e = eye[start:start + chunk].expand(obs.G, -1, -1)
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
    concrete = resolve_form(obs, form)
    if prior is not None and concrete == "rows" and form in ("auto", "matrix", "gramian"):
        concrete = "modal" if isinstance(obs.propagator, _ModalPropagator) else "dense"
    forms = obs.__dict__.setdefault("_forms", {})
    if concrete not in forms:
        if concrete == "sweep":
            ne = SweepForm(obs, 0.0)
        elif concrete == "kernel":
            ne = KernelForm(obs, 0.0)
        elif concrete == "rows":
            l1, l2 = obs.network.shape
            _check_matrix(obs, l1, l2, "rows", chunked=True)
            ne = RowsForm(obs, 0.0, _rows(obs))
        elif concrete == "modal":
            _check_matrix(obs, 1, obs.n, "modal")
            P, M, mask = obs.propagator, obs.M, obs.sampling.mask
            if mask is None:
                build = lambda lo, hi: P.modal_gramian(M)[:, None]
            else:  # lost samples: built once here (the propagator keeps the full one)
                build = lambda lo, hi: P.masked_modal_gramian(M, mask, obs.weights)[:, None]
            ne = BlockForm(obs, 0.0, "modal", build, 1, obs.n, encode=P.encode, decode=P.decode,
                           cache_blocks=mask is not None)
        else:
            _check_matrix(obs, 1, obs.n, "dense")
            ne = BlockForm(obs, 0.0, "dense", _dense_builder(obs), 1, obs.n)
        forms[concrete] = ne
    return forms[concrete].shift(lam).with_prior(prior)
