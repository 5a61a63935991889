"""The plan: which route an observer's computations take, decided in one place (SPEC §3, §4, §7,
§9, §13).

Every consumer asks the plan instead of deciding for itself: the normal-equations form
(:mod:`torchfield.normal`), the spectral route of the lam rules and the posterior
(:mod:`torchfield.noise`, :mod:`torchfield.posterior`), whether the time sums have a closed
form (the modal, kernel and rows forms, the kernel-SVD route, the link-weight gradient), and the
app's memory estimates (:mod:`torchfield.app.build`), which build the same plan from a config
with :meth:`Plan.describe` before anything large is built.

The decisions rest on declared capabilities, never on classes: a propagator says whether it is
``exact`` (eigh, spectral, expm; rk4 and chebyshev are polynomials), whether it has a ``modal``
basis (eigh, spectral) and whether one step ``exp(-L h)`` serves the whole series
(``has_step``: False for a switching schedule); the sampling says whether every sample of a
uniform grid arrived (no mask, no per-robot times).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .memory import check_memory
from .propagators import capabilities, reported_name, resolve_propagator, whole_rows

__all__ = ["BAND_COPIES", "CACHE_ELEMENTS", "CHUNK_ELEMENTS", "EIGH_COPIES", "FORMS", "LAM_ROUTES",
           "MATRIX_MAX_N", "NetworkTraits", "Plan"]

FORMS = ("auto", "sweep", "kernel", "dense", "modal", "rows", "matrix")

#: ``auto`` holds G as one N x N matrix (modal form) up to this many robots (512 MiB in
#: float64). Beyond it, products are sweeps.
MATRIX_MAX_N = 8192
#: Elements of blocks formed at once (one chunk): 128 MiB in float64.
CHUNK_ELEMENTS = 1 << 24
#: Blocks (and their factors) are kept between calls while they hold at most this many elements
#: (beyond: formed and factored a chunk at a time).
CACHE_ELEMENTS = 1 << 28
#: The spectral routes of the lam rules and the posterior (SPEC §7; ``"svd"`` = ``"kernel-svd"``).
LAM_ROUTES = ("auto", "exact", "band", "lowrank", "kernel-svd", "svd")
#: N x N float64 matrices the band route's auto choice allows for: the modal G it reduces in
#: place and the matrix form's own allowance (which the form checks for when it is made).
BAND_COPIES = 3
#: ... and the exact route's on a GPU (G, its eigenvectors and the solver's workspace).
EIGH_COPIES = 5


@dataclass(frozen=True)
class NetworkTraits:
    """What a plan reads of a network that is not built yet (the attributes of the same names of
    :class:`~torchfield.networks.Network`): its kind, size, lattice shape and whether its links
    carry weights other than 1."""

    kind: str
    n: int
    shape: tuple | None = None
    is_weighted: bool = False

    @property
    def is_lattice(self) -> bool:
        return self.kind in ("chain", "grid", "ring", "torus")


@dataclass(frozen=True)
class Plan:
    """What the computations on one observer take (module docstring).

    Attributes
    ----------
    propagator : the registry's entry (``"lattice"``, ``"eigh"``, ``"expm"``, ``"rk4"``,
        ``"chebyshev"``; ``"switching/<name>"`` on a schedule); :attr:`propagator_name` is the
        name users read (``"spectral"`` for ``"lattice"``).
    exact, modal, has_step : the propagator's capabilities (module docstring).
    masked : some samples are missing from the uniform grid (lost samples, SPEC §9, or
        per-robot times, SPEC §13); ``per_field``: fields or topologies have masks of their own;
        ``irregular``: per-robot sample times.
    n, k, topologies : robots, read robots, topologies in the batch.
    rows : the accessible rows of a grid read on whole rows (one tensor per topology), or None.
    """

    propagator: str
    exact: bool
    modal: bool
    has_step: bool
    masked: bool
    per_field: bool
    irregular: bool
    n: int
    k: int
    topologies: int
    rows: tuple | None
    device: torch.device

    # ------------------------------------------------------------------ building
    @classmethod
    def of(cls, obs) -> Plan:
        """The plan of a built observer."""
        P, sampling = obs.propagator, obs.sampling
        rows = _whole_rows(obs.networks, P.acc, P.exact)
        return cls(propagator=obs.propagator_entry, exact=bool(P.exact), modal=bool(P.modal),
                   has_step=bool(P.has_step), masked=sampling.mask is not None,
                   per_field=sampling.per_field, irregular=sampling.irregular, n=obs.n, k=obs.k,
                   topologies=obs.topologies, rows=None if rows is None else tuple(rows),
                   device=torch.device(obs.device))

    @classmethod
    def describe(cls, networks, accessible=None, propagator: str = "auto", *, switching: bool = False,
                 lost_samples: bool = False, device="cpu") -> Plan:
        """The plan an observer of ``networks`` (a list of the same N: networks, or
        :class:`NetworkTraits` where building one would cost) read at ``accessible`` ((k,) or
        (G, k) robot indices; an int k where the set is not known yet: never whole rows) would
        have, without building it: the app's memory estimates ask this before anything large
        exists. ``switching``: the networks are the intervals of a schedule (a moving swarm);
        ``lost_samples``: one mask shared by the fields."""
        if isinstance(accessible, int):
            k, acc = accessible, None
        else:
            acc = torch.as_tensor(accessible, dtype=torch.long)
            acc = acc.expand(len(networks), -1) if acc.dim() == 1 else acc
            k = int(acc.shape[-1])
        name = resolve_propagator(propagator, _distinct(networks))
        caps = capabilities(name)
        if switching:
            return cls(propagator=f"switching/{name}", exact=caps["exact"], modal=False,
                       has_step=False, masked=lost_samples, per_field=False, irregular=False,
                       n=int(networks[0].n), k=k, topologies=1, rows=None, device=torch.device(device))
        rows = None if acc is None else _whole_rows(networks, acc, caps["exact"])
        return cls(propagator=name, exact=caps["exact"], modal=caps["modal"], has_step=True,
                   masked=lost_samples, per_field=False, irregular=False, n=int(networks[0].n),
                   k=k, topologies=len(networks), rows=None if rows is None else tuple(rows),
                   device=torch.device(device))

    # ------------------------------------------------------------------ decisions
    @property
    def closed_form_time(self) -> bool:
        """The time sums ``sum_m w_m exp(-(a + b) t_m)`` have a closed form: one step
        ``exp(-L h)`` for the whole series and every sample of the uniform grid received."""
        return self.has_step and not self.masked

    @property
    def propagator_name(self) -> str:
        """The name the propagator is reported by (``Observer.propagator_name``)."""
        return reported_name(self.propagator)

    def form(self, asked: str = "auto", prior: bool = False) -> str:
        """The concrete normal-equations form ``asked`` means here (:mod:`torchfield.normal`);
        ``prior``: a prior precision ``Lam`` must be added (the rows form cannot hold it)."""
        concrete = self._form(asked)
        if prior and concrete == "rows" and asked in ("auto", "matrix", "gramian"):
            return "modal" if self.modal else "dense"
        return concrete

    def _form(self, form: str) -> str:
        if form == "gramian":
            form = "matrix"
        if form not in FORMS:
            raise ValueError(f"unknown form {form!r}; choose from {list(FORMS)}")
        if not self.closed_form_time:
            # Lost samples, per-robot times, switching: G = sum_m C^T W_m C in time, not the
            # closed-form time kernel. Per-field masks give each field its own G: sweeps only.
            if self.per_field:
                if form not in ("auto", "sweep"):
                    raise ValueError(f"per-field masks give every field its own Gramian: the {form} "
                                     "form holds one per topology; use form='sweep' (method='cg'), or "
                                     "one mask shared by the fields")
                return "sweep"
            # a spectral propagator keeps its modal form: the full closed form less the lost terms
            masked_modal = self.modal and self.masked
            closed = ("kernel", "rows", "modal")
            if form in closed and not self.has_step:
                raise ValueError(f"the {form} form sums the full time series of one network in closed "
                                 "form; with a switching schedule use 'dense', 'sweep' or 'auto'")
            if form in ("modal", "kernel") and not self.modal:
                raise ValueError(f"the {form} form needs a spectral propagator (eigh or spectral), "
                                 f"not {self.propagator!r}")
            if form in ("kernel", "rows") or (form == "modal" and not masked_modal):
                what = "per-robot sample times" if self.irregular else "lost samples"
                raise ValueError(f"the {form} form sums the full time series of one network in closed "
                                 f"form on a grid; with {what} use 'dense', 'sweep' or 'auto'"
                                 + (" ('modal' too)" if self.modal else ""))
            if form == "matrix" or (form == "auto" and self.n <= MATRIX_MAX_N):
                return "modal" if masked_modal else "dense"
            return "sweep" if form == "auto" else form
        if form in ("auto", "matrix"):
            if self.rows is not None:
                return "rows"
            if self.modal and (form == "matrix" or self.n <= MATRIX_MAX_N):
                return "modal"
            if form == "matrix":
                return "dense"
            return "kernel" if self.modal else "sweep"
        if form in ("modal", "kernel") and not self.modal:
            raise ValueError(f"the {form} form needs a spectral propagator (eigh or spectral), not "
                             f"{self.propagator!r}")
        if form == "rows" and self.rows is None:
            raise ValueError("the rows form needs an unweighted grid read on whole rows by an exact "
                             "propagator (eigh, spectral or expm)")
        return form

    def svd_refusal(self) -> str | None:
        """Why the kernel-SVD route of the lam rules does not apply, or None where it does."""
        if not self.modal:
            return f"it needs a spectral propagator (eigh or spectral), not {self.propagator!r}"
        if self.masked:
            return "lost samples (a mask) need the time series, not the closed-form time kernel"
        if not self.has_step:
            return "a switching network has no single step exp(-L h)"
        return None

    def lam_route(self, route: str = "auto", rules_only: bool = False, kernel_rank=None):
        """``(route, reason)``: the spectral route of the lam rules (``rules_only``) or the
        posterior (SPEC §7): ``"exact"`` (G's eigendecomposition, the matrix forms), ``"band"``
        (G's eigenvalues and the data sums from its band form: the rules only), ``"kernel-svd"``
        (``G = B^T B`` from a thin factorisation of the kernel form's ``B``) or ``"lowrank"``
        (block Lanczos). ``kernel_rank()`` gives the kernel form's time terms r (asked only
        beyond :data:`MATRIX_MAX_N`, where the kernel-SVD route applies)."""
        if route not in LAM_ROUTES:
            raise ValueError(f"route must be one of {list(LAM_ROUTES)}, got {route!r}")
        if route == "svd":
            route = "kernel-svd"
        if route == "band" and not rules_only:
            raise ValueError("route='band' serves the lam rules (choose_lam) only: it gives G's "
                             "eigenvalues without its eigenvectors, which the posterior and "
                             "spectral_data need; use route='exact', 'kernel-svd' or 'lowrank'")
        if route == "kernel-svd":
            refusal = self.svd_refusal()
            if refusal is not None:
                raise ValueError(f"route='kernel-svd' does not apply here: {refusal}; use route="
                                 "'exact' or 'lowrank'")
            return route, "asked for (route='kernel-svd')"
        if route != "auto":
            return route, f"asked for (route={route!r})"
        n, k = self.n, self.k
        if self.form("auto") == "rows":
            return "exact", "G fits as a matrix at any N (a grid read on whole rows: the rows form)"
        if n <= MATRIX_MAX_N:
            return "exact", f"G fits as a matrix (N = {n} <= MATRIX_MAX_N = {MATRIX_MAX_N})"
        beyond = f"N = {n} > MATRIX_MAX_N = {MATRIX_MAX_N}"
        refusal = self.svd_refusal()
        if refusal is None:
            r = int(kernel_rank())
            if r * k < n:
                return "kernel-svd", (f"{beyond} and r k = {r} x {k} = {r * k} < N: G = B^T B with B "
                                      f"of {r * k} rows, from one thin factorisation of B")
            refusal = f"r k = {r} x {k} = {r * k} >= N: B has no fewer rows than G"
            square = 8 * self.topologies * n * n
            if rules_only and self.device.type != "cpu" and self.topologies * n * n <= CACHE_ELEMENTS \
                    and _fits(EIGH_COPIES * square, self.device):
                return "exact", (f"{beyond} and {refusal}; the modal G and its eigenvectors fit in "
                                 f"the {self.device.type} device's memory: its eigendecomposition there")
            if rules_only and _fits(BAND_COPIES * square, self.device):
                return "band", (f"{beyond} and {refusal}; the lam rules need G's eigenvalues and "
                                "the data sums only: the modal G reduced to band form by "
                                "Householder panels, no eigenvectors")
        return "lowrank", f"{beyond}; kernel-SVD does not apply ({refusal}): block Lanczos"


def _fits(nbytes: int, device=None) -> bool:
    """Whether ``nbytes`` pass :func:`~torchfield.memory.check_memory` on ``device``."""
    try:
        check_memory(nbytes, "", device=device)
    except MemoryError:
        return False
    return True


def _distinct(networks):
    return list({id(x): x for x in networks}.values())


def _whole_rows(networks, acc, exact: bool):
    """The accessible rows of each topology when all are the same unweighted grid read on whole
    rows and the propagator is exact (G is then diagonalised by the 2-D DCT, whichever exact
    propagator runs the sweeps), else None."""
    first = networks[0]
    if not exact or getattr(first, "kind", None) != "grid" or first.is_weighted or any(
            net.kind != "grid" or net.shape != first.shape or net.is_weighted for net in networks):
        return None
    l1, l2 = first.shape
    return whole_rows(acc, l1, l2)

