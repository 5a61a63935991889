"""How a lam rule has G's spectrum (:func:`resolve_route`): exactly (G as a matrix), or from the
kernel-SVD or rank-r Gramian cached on the observer."""

from __future__ import annotations

from ..normal.lowrank import LowRankGram
from ..normal.svd import KernelSVDGram
from ..observer import Observer, check_choice
from ..plan import LAM_ROUTES

#: How the spectrum is had: exactly (G as a matrix), from a rank-r Gramian (block Lanczos), or
#: from one thin factorisation of the kernel form's ``B`` (``"svd"`` is an alias of
#: ``"kernel-svd"``); see :func:`resolve_route`.
ROUTES = LAM_ROUTES
#: Low-rank and kernel-SVD routes: curves and variances are used only where
#: ``gap <= LOWRANK_TOL * lam`` (std within ~LOWRANK_TOL / 2 relative; torchfield.normal.lowrank).
LOWRANK_TOL = 1e-2
#: The kernel-SVD route's first factorisation keeps the time terms that resolve every
#: ``lam >= SVD_START * tr G`` at the route's tolerance (more are added where a choice needs them).
SVD_START = 1e-6


def _matrix_form(obs, eigh: bool = True):
    try:
        ne = obs.normal_equations(0.0, "matrix")
        if eigh:
            ne.eigh()
    except (MemoryError, ValueError, NotImplementedError) as e:
        what = "eigendecomposition" if eigh else "band reduction"
        raise ValueError(f"choosing lam needs the {what} of the sampled Gramian, which "
                         f"this observer cannot hold (N = {obs.n}): {e}") from e
    return ne


def resolve_route(obs: Observer, route: str = "auto", rules_only: bool = False) -> str:
    """The route ``route`` means for ``obs``: ``"exact"`` (G's eigendecomposition, the matrix
    forms), ``"band"`` (G's eigenvalues and the data sums from its reduction to band form, no
    eigenvectors, :mod:`torchfield.normal.band`; exact too, for the lam rules only),
    ``"kernel-svd"`` (``G_J = B_J^T B_J`` from one thin factorisation of the
    kernel form's ``B``, :mod:`torchfield.normal.svd`) or ``"lowrank"`` (a rank-r Gramian by
    block Lanczos, :mod:`torchfield.normal.lowrank`); the last two within a stated distance of G.

    ``"auto"``: exact where G fits as a matrix (a grid read on whole rows at any N, else up to
    :data:`~torchfield.normal.MATRIX_MAX_N` robots); beyond, kernel-SVD where it applies (a
    spectral propagator, every sample received, one step ``exp(-L h)``) and ``r k < N``
    (``r`` the kernel form's time terms: ``B`` has fewer rows than G); where it applies but
    ``r k >= N``, for the lam rules (``rules_only``: :func:`choose_lam`) the exact route on a GPU
    where G and its eigenvectors fit there, else the band route where the modal G fits in
    memory; low rank otherwise.
    :func:`route_reason` says why. ``"svd"`` is an alias of ``"kernel-svd"``; forcing a route
    where it does not apply (``"band"`` without ``rules_only``: the posterior needs
    eigenvectors) raises ValueError."""
    return _route(obs, route, rules_only)[0]


def route_reason(obs: Observer, route: str = "auto", rules_only: bool = False) -> str:
    """Why :func:`resolve_route` takes the route it takes, in words (``info["route_reason"]``)."""
    return _route(obs, route, rules_only)[1]


def _route(obs: Observer, route: str, rules_only: bool = False):
    route = check_choice(route, ROUTES, "route")
    return obs.plan.lam_route(route, rules_only,
                              kernel_rank=lambda: obs.normal_equations(0.0, "kernel").rank)


def lowrank_gram(obs: Observer) -> LowRankGram:
    """The observer's rank-r Gramian (float64 observers), cached on it and grown on demand:
    products from the kernel form for the spectral propagators, sweeps otherwise."""
    cache = obs.cache.lowrank
    if "gram" not in cache:
        form = "kernel" if obs.plan.modal and not obs.plan.masked else "sweep"
        lr = LowRankGram(obs.normal_equations(0.0, form))
        cache["gram"] = lr.grow(rank=min(lr.cap, 8 * lr.block))
    return cache["gram"]


def svd_gram(obs: Observer, factor: bool = True, tol: float = LOWRANK_TOL) -> KernelSVDGram:
    """The observer's kernel-SVD Gramian (float64 observers with a spectral propagator and
    every sample received), cached on it; ``factor``: factorised with the time terms that
    resolve ``lam >= SVD_START tr G`` at ``tol`` if it holds none yet (grown on demand)."""
    cache = obs.cache.lowrank
    if "svd" not in cache:
        cache["svd"] = KernelSVDGram(obs.normal_equations(0.0, "kernel"))
    lr = cache["svd"]
    if factor and not lr.rank:
        lr.grow(target_gap=tol * SVD_START * lr.trace)
    return lr


def _gram(obs: Observer, route: str, factor: bool = True, tol: float = LOWRANK_TOL):
    """The Gramian of a route that is not exact: kernel-SVD or low rank."""
    return svd_gram(obs, factor, tol) if route == "kernel-svd" else lowrank_gram(obs)
