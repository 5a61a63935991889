"""The propagator interface (SPEC §2, §3): one step ``exp(-L h)`` on a state, its reads and
scatters, the blocked forward and adjoint sweeps, and the capability flags (``exact``,
``modal``, ``has_step``, ``irregular_times``) that :mod:`torchfield.plan` chooses routes by.

:class:`Propagator` defines the defaults (physical-space state, one :meth:`~Propagator.step`
per sample); :func:`sweep_reads` and :func:`sweep_sums` run a whole series through any
propagator, by its closed-form time products where it has them, else by its sweeps.
"""

from __future__ import annotations

import math

import torch

from ..networks import Network
from ..progress import progress_bar

__all__ = ["BLOCK_ELEMENTS", "RK4_WARN_WORK", "Propagator", "sweep_reads", "sweep_sums"]


def _acc_index(acc: torch.Tensor, shape) -> torch.Tensor:
    """acc (G, k) shaped to gather from / scatter into a tensor of ``shape`` (G, ..., N)."""
    G, k = acc.shape
    return acc.reshape(G, *([1] * (len(shape) - 2)), k).expand(*shape[:-1], k)


def _gather(x: torch.Tensor, acc: torch.Tensor) -> torch.Tensor:
    """x (G, ..., N), acc (G, k) -> x[g, ..., acc[g]] of shape (G, ..., k)."""
    return torch.gather(x, -1, _acc_index(acc, x.shape))


def _scatter(r: torch.Tensor, acc: torch.Tensor, n: int) -> torch.Tensor:
    """r (G, ..., k) -> C^T r of shape (G, ..., N)."""
    out = torch.zeros(*r.shape[:-1], n, dtype=r.dtype, device=r.device)
    return out.scatter_(-1, _acc_index(acc, out.shape), r)


#: Elements of the (G, B, c, N) block of states that a blocked sweep may hold at once.
BLOCK_ELEMENTS = 1 << 22

#: Cached operators (block powers, read columns, the modal Gramian) kept per propagator.
_CACHE_ENTRIES = 8

#: rk4 warns when one sweep of one field costs more multiply-adds than this.
RK4_WARN_WORK = 1e9


class Propagator:
    """Base class: ``exp(-L h)`` for ``G`` topologies on ``N`` robots with accessible sets ``acc``."""

    name = "base"
    #: the name it was asked for (``"auto"``, ``"spectral"``, ...), set by make_propagator
    requested: str | None = None
    exact = True
    #: True where the state lives in a modal basis L = V diag(mu) V^T (eigh, spectral): the modal
    #: and kernel forms of G and the kernel-SVD route of the lam rules apply
    modal = False
    #: False where no single step exp(-L h) exists (a switching schedule): whole-series routes only
    has_step = True
    #: multiply-adds of one sweep per field, where a sweep is long enough to show its progress
    sweep_work = 0.0
    _batched: tuple = ("acc",)  # tensors with a leading topology dimension, sliced by select()

    def __init__(self, networks: list[Network], acc: torch.Tensor, h: float, dtype, device):
        self.networks = list(networks)
        self.n = networks[0].n
        self.topologies = len(networks)
        self.acc = acc.to(device)
        self.k = acc.shape[1]
        self.h = float(h)
        self.dtype = dtype
        self.device = device

    # Physical-space defaults; modal propagators override encode/decode.
    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return x

    def decode(self, s: torch.Tensor) -> torch.Tensor:
        return s

    def read(self, s: torch.Tensor) -> torch.Tensor:
        return _gather(self.decode(s), self.acc)

    def scatter(self, r: torch.Tensor) -> torch.Tensor:
        return self.encode(_scatter(r, self.acc, self.n))

    def step(self, s: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def gramian(self, M: int) -> torch.Tensor | None:
        """The sampled Gramian in closed form, (G, N, N), or None when there is none."""
        return None

    def sweep_bar(self, samples: int, what: str):
        """A progress bar over the samples of a sweep long enough to watch (``sweep_work``
        above ``RK4_WARN_WORK``: rk4 with many sub-steps; or work above :data:`SLOW_SECONDS`
        run anyway, :func:`check_work`); shown as torchfield's other bars are (on a terminal,
        or with ``$TORCHFIELD_PROGRESS=1``), else a no-op."""
        if self.sweep_work <= RK4_WARN_WORK and not getattr(self, "_watched", False):
            return progress_bar(0, what, False)
        return progress_bar(samples, f"{self.name} {what} sweep")

    def sample_seconds(self, B: int = 1) -> float:
        """A lower estimate of the seconds that one sample of a sweep of ``B`` fields takes
        where that can be long (the polynomial propagators, :func:`check_work`); 0 for the
        exact propagators, whose steps are a few large tensor operations."""
        return 0.0

    def sweep_seconds(self, B: int = 1) -> float:
        """A lower estimate of the seconds of one sweep (M + 1 samples) of ``B`` fields."""
        return 0.0

    def work_description(self) -> str:
        """The work of a sweep in counts, for the messages of :func:`check_work`."""
        return f"{self.name}: a few tensor operations per sample"

    #: True where the user asked for work estimated above SLOW_SECONDS (``allow_slow=True``)
    allow_slow = False

    def _norm_L(self) -> float:
        """An upper bound on ``||L||_2`` over the batch (Gershgorin: twice the largest
        weighted degree)."""
        return 2.0 * max(float(net.degrees.max()) for net in self.networks)

    def product_error(self, T: float) -> float:
        """An absolute bound on ``||Phi(t) - exp(-L t)||_2`` over ``0 <= t <= T`` for the
        propagator as computed (docs/accuracy.md, "What the bound covers"), beyond the relative
        rounding of G that the certificate counts anyway.

        A spectrum computed in working precision (``eigh``, ``expm``'s Pade step, the
        polynomial steps) is exact only to about ``eps ||L||`` *absolute*, and over time ``t``
        that moves ``exp(-lam t)`` by up to ``t eps ||L||`` for the slowest modes: for stiff
        links (weights spanning many decades) this dominates every other error. A propagator
        that steps from sample to sample also rounds each step's product, by up to
        ``(8 + sqrt N) eps`` of the state, and the contractive flow carries every one of them
        on. The bound is ``(8 + sqrt N) eps (||L|| T + n_T)``, ``n_T`` the steps taken over
        ``[0, T]``: ``T / h``, or :attr:`sample_steps` where the sweeps step more often (the union
        grid of per-robot times). Exact closed-form spectra override it."""
        eps = torch.finfo(self.dtype).eps
        steps = max(float(T) / self.h if self.h > 0 else 0.0, float(self.sample_steps or 0))
        return (8 + math.sqrt(self.n)) * eps * (self._norm_L() * float(T) + steps)

    #: The steps a sweep takes over the observer's horizon where it is not ``T / h`` (the union
    #: grid of per-robot times, SPEC §13): set by the observer; None on a grid.
    sample_steps: int | None = None

    def modal_gramian(self, M: int) -> torch.Tensor | None:
        """The sampled Gramian in the coordinates of the state (``encode``), or None."""
        return None

    # Blocked sweeps: ``c`` samples per call. The defaults loop over ``step``; the exact
    # propagators override them with a few large tensor ops (same arithmetic, far fewer
    # kernel launches), holding at most ``c`` states per field whatever M is.
    def block_size(self, B: int) -> int:
        return 1

    def forward_block(self, s, c: int):
        """Reads of ``c`` consecutive samples starting at state ``s``: ((G, B, c, k), state c steps on)."""
        reads = []
        for j in range(c):
            if j:
                s = self.step(s)
            reads.append(self.read(s))
        return torch.stack(reads, dim=2), self.step(s)

    def adjoint_block(self, p, q):
        """``Phi^c p + sum_j Phi^j C^T q_j`` for ``q`` of shape (G, B, c, k): c steps of the recursion."""
        for j in range(q.shape[2] - 1, -1, -1):
            p = self.step(p) + self.scatter(q[:, :, j]) if p is not None else self.scatter(q[:, :, j])
        return p

    def weighted_time_sum(self, y3: torch.Tensor, weights: torch.Tensor,
                          times: torch.Tensor | None = None) -> torch.Tensor | None:
        """``sum_m w_m exp(-L t_m) C^T y_m`` in state coordinates (G, B, N), or None.

        ``y3`` (G, B, M+1, k) are series on ``t_m = m h`` (or on ``times`` (M+1,), sorted sample
        times of any spacing, SPEC §13) and ``weights`` (M+1,) the quadrature weights (SPEC §3).
        Propagators that know their spectrum contract time and sensors with matrix products
        instead of stepping one sample at a time; None means "no such route": the caller runs
        the adjoint sweep, which gives the same sum."""
        return None

    def time_reads(self, s: torch.Tensor, M: int, times: torch.Tensor | None = None
                   ) -> torch.Tensor | None:
        """The reads ``y_m = C exp(-L t_m) x`` (G, B, M+1, k) of the state ``s = encode(x)``, or None.

        The transpose of :meth:`weighted_time_sum` (with unit weights): the same routes and
        chunks, run the other way. None means "no such route": the caller runs the forward
        sweep (:meth:`forward_block`), which gives the same reads."""
        return None

    #: Propagators that step sample times of any spacing (:meth:`step_by`, SPEC §13).
    irregular_times = False

    def step_by(self, s: torch.Tensor, dt: float) -> torch.Tensor:
        """``exp(-L dt)`` applied once for a step ``dt`` (s) of its own: the sweeps over sample
        times of any spacing (SPEC §13). Refused by the propagators whose step is tied to
        ``h = 1/rate`` (rk4, chebyshev: their sub-steps and degree are chosen for it)."""
        raise ValueError(f"the {self.name!r} propagator steps a fixed interval h = 1/rate; per-robot "
                         "or irregular sample times need 'eigh', 'spectral' or 'expm'")

    def _cached(self, key, build):
        """``build()`` once per key: operators that depend only on the propagator, not on data.

        Built outside inference mode and autograd, so that a first call made under
        ``torch.inference_mode()`` does not leave tensors that a later taped call cannot save.
        At most ``_CACHE_ENTRIES`` block-length (int) keys are kept, as block lengths vary with
        the batch size; other keys (the modal Gramian) are not evicted."""
        cache = self.__dict__.setdefault("_ops", {})
        if key not in cache:
            blocks = [k for k in cache if isinstance(k, int)]
            if isinstance(key, int) and len(blocks) >= _CACHE_ENTRIES:
                for k in blocks:
                    del cache[k]
            with torch.inference_mode(False), torch.no_grad():
                cache[key] = build()
        return cache[key]

    def select(self, g: int) -> Propagator:
        """The same propagator restricted to topology ``g`` (shares its tensors)."""
        g = range(self.topologies)[g]  # negative indices; IndexError when out of range
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new.__dict__.pop("_ops", None)  # cached block operators of the whole batch
        for name in self._batched:
            setattr(new, name, getattr(self, name)[g : g + 1])
        new.networks = [self.networks[g]]
        new.topologies = 1
        return new

    def __repr__(self):
        return f"{type(self).__name__}(G={self.topologies}, N={self.n}, k={self.k}, h={self.h:g})"


def sweep_reads(P: Propagator, s: torch.Tensor, M: int, times: torch.Tensor | None = None
                ) -> torch.Tensor:
    """The reads (G, B, M+1, k) of samples 0..M from the state ``s``: the propagator's
    :meth:`~Propagator.time_reads` where it has one, else the forward sweep a block at a time
    (with ``times``, sample times of any spacing: one :meth:`~Propagator.step_by` per interval)."""
    y = P.time_reads(s, M) if times is None else P.time_reads(s, M, times=times)
    if y is not None:
        return y
    if times is not None:
        t = times.double().cpu().tolist()
        reads = []
        for m in range(M + 1):
            step = t[m] - (t[m - 1] if m else 0.0)
            if step > 0:
                s = P.step_by(s, step)
            reads.append(P.read(s))
        return torch.stack(reads, dim=2)
    c = P.block_size(s.shape[1])
    out, m = [], 0
    bar = P.sweep_bar(M + 1, "forward")
    while m <= M:
        reads, s = P.forward_block(s, min(c, M + 1 - m))
        out.append(reads)
        m += reads.shape[2]
        bar.update(reads.shape[2])
    bar.close()
    return torch.cat(out, dim=2)


def sweep_sums(P: Propagator, r3: torch.Tensor, weights: torch.Tensor,
               times: torch.Tensor | None = None) -> torch.Tensor:
    """``sum_m w_m exp(-L t_m) C^T r_m`` in state coordinates for series r3 (G, B, M+1, k): the
    propagator's :meth:`~Propagator.weighted_time_sum` where it has one, else the backward
    recursion ``p_m = exp(-L h) p_{m+1} + w_m C^T r_m`` a block of samples at a time, holding
    one state per field plus at most one block (with ``times``, sample times of any spacing:
    one :meth:`~Propagator.step_by` per interval)."""
    s = P.weighted_time_sum(r3, weights) if times is None else P.weighted_time_sum(r3, weights,
                                                                                  times=times)
    if s is not None:
        return s
    r3 = r3 * weights[:, None]
    if times is not None:  # the recursion p_m = exp(-L (t_{m+1} - t_m)) p_{m+1} + C^T r_m
        t = times.double().cpu().tolist()
        p = None
        for m in range(len(t) - 1, -1, -1):
            q = P.scatter(r3[:, :, m])
            p = q if p is None else P.step_by(p, t[m + 1] - t[m]) + q
        if t[0] > 0:
            p = P.step_by(p, t[0])
        return p
    c = P.block_size(r3.shape[1])
    p, end = None, r3.shape[2]
    bar = P.sweep_bar(end, "adjoint")
    while end > 0:
        start = max(0, end - c)
        p = P.adjoint_block(p, r3[:, :, start:end])
        bar.update(end - start)
        end = start
    bar.close()
    return p
