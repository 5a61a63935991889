"""Switching networks (SPEC §9): the links change at given times, as when robots move.

:func:`switching` makes a :class:`Schedule`, usable where a network is (``Observer(schedule,
...)``): ``networks[i]`` acts on ``[times[i], times[i+1])``. The flow from 0 to ``t`` is the
product of the intervals' exponentials, ``Phi(t) = exp(-L_j (t - tau_j)) ... exp(-L_0 tau_1)``,
and its transpose the reversed product; the sampled Gramian is the sum over the intervals'
samples. :class:`SchedulePropagator` composes the fastest exact propagator of each network
(``auto``: ``eigh`` or the lattice transforms), so each interval keeps its closed-form time
sums; a switch between two samples costs one exact fractional step.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import torch

from .networks import Network, from_edges
from .propagators import (
    Propagator,
    build_propagator,
    check_work,
    resolve_propagator,
    sweep_reads,
    sweep_sums,
    warn_spectral_fallback,
)
from .threads import SMALL_ELEMENTS, single_threaded
from .timekernel import sampled_kernel

__all__ = ["Schedule", "SchedulePropagator", "switching"]

# A switch within this fraction of a step of a sample time is at that sample (rounding of
# times such as 0.1 * 37).
_ON_SAMPLE = 1e-9
#: Distinct networks of a schedule are factored in batches of at most this many matrix entries.
_BATCH_ELEMENTS = 1 << 24


class Schedule:
    """Networks on ``N`` robots that switch at ``times`` (s): ``networks[i]`` on ``[times[i],
    times[i+1])``, the last one to the end of the observation (SPEC §9).

    Attributes
    ----------
    networks : list of Network
        One per interval (the same object may recur: its propagator is then built once).
    times : tuple of float
        ``times[0] == 0``, strictly increasing.
    n : int
        Number of robots.
    positions : (N, 2) tensor
        The first network's positions (where the field is sampled at t = 0).

    The union graph (:meth:`union`) holds every interval's links, whatever the horizon. Which
    robots a sensor hears by the last sample is a question of time order, not of the union:
    :func:`~torchfield.observability.unobservable_robots` follows the intervals up to the last
    received sample (a link that acts only after ``T`` carries nothing), so a swarm observable
    only through switching is reconstructed and one linked only after ``T`` is refused.
    """

    #: A schedule of switching links (:attr:`torchfield.Network.switching` is False).
    switching = True


    kind = "switching"
    is_lattice = False

    def __init__(self, networks, times):
        nets = list(networks)
        if not nets or not all(isinstance(n, Network) for n in nets):
            raise TypeError("switching needs a non-empty list of Networks")
        n = nets[0].n
        if any(net.n != n for net in nets):
            raise ValueError(f"all networks of a schedule need the same N; got {[net.n for net in nets]}")
        try:
            t = [float(v) for v in times]
        except (TypeError, ValueError):
            raise TypeError(f"times must be a sequence of numbers, got {times!r}") from None
        if len(t) != len(nets):
            raise ValueError(f"times has {len(t)} entries for {len(nets)} networks: one start time per network")
        if not all(math.isfinite(v) for v in t):
            raise ValueError(f"times must be finite, got {t}")
        if t[0] != 0.0:
            raise ValueError(f"times[0] must be 0 (the first network acts from t = 0), got {t[0]:g}")
        bad = [i for i in range(1, len(t)) if not t[i] > t[i - 1]]
        if bad:
            i = bad[0]
            raise ValueError(f"times must be strictly increasing: times[{i}] = {t[i]:g} follows "
                             f"times[{i - 1}] = {t[i - 1]:g}")
        self.networks, self.times, self.n = nets, tuple(t), n
        self.positions = nets[0].positions
        self._cache: dict = {}

    # ----------------------------------------------------------- network-like
    @property
    def name(self) -> str:
        names = [net.name for net in self.networks[:3]]
        return f"switching({' -> '.join(names)}{' -> ...' if len(self.networks) > 3 else ''})"

    @property
    def switches(self) -> int:
        """The number of times the links change (intervals whose network differs from the last)."""
        return sum(1 for a, b in zip(self.networks, self.networks[1:]) if a is not b)

    def union(self) -> Network:
        """The union graph: an edge wherever some interval has one (weights summed), over every
        interval, including those that start after an observer's last sample."""
        if "union" not in self._cache:
            edges = torch.cat([net.edges for net in self.networks]).sort(dim=1).values
            weights = torch.cat([net.weights.double() for net in self.networks])
            pairs, where = torch.unique(edges, dim=0, return_inverse=True)  # a link in many intervals
            summed = torch.zeros(len(pairs), dtype=torch.float64).index_add_(0, where, weights)
            self._cache["union"] = from_edges(pairs, self.n, summed, name=f"union of {self.name}",
                                              positions=self.positions, allow_empty=True)
        return self._cache["union"]

    @property
    def num_edges(self) -> int:
        return self.union().num_edges

    @property
    def is_weighted(self) -> bool:
        return True

    @property
    def is_connected(self) -> bool:
        return self.union().is_connected

    def component_labels(self) -> torch.Tensor:
        """(N,) long: each robot's component of the union graph."""
        return self.union().component_labels()

    def at(self, t: float) -> Network:
        """The network acting at time ``t`` (s, >= 0)."""
        if not t >= 0:
            raise ValueError(f"t = {t}: a schedule starts at t = 0")
        i = max(j for j, tau in enumerate(self.times) if tau <= t)
        return self.networks[i]

    def segments(self, M: int, h: float, t=None) -> list[Segment]:
        """The intervals against the samples ``t_m = m h`` (m = 0..M), or at the sorted times
        ``t`` (M+1,) (per-robot sample times on their union grid, SPEC §13; ``h`` their mean
        interval): which network reads which samples, and the fractional steps from the switch
        to its first sample and on to the next switch. The last interval ends at ``t_M``;
        intervals starting after it are dropped."""
        tt = None if t is None else [float(v) for v in t]
        t_end = M * h if tt is None else tt[-1]

        def first_at_or_after(tau):  # a sample within _ON_SAMPLE steps of tau counts as at it
            if tt is None:
                return math.ceil(tau / h - _ON_SAMPLE)
            return bisect.bisect_left(tt, tau - _ON_SAMPLE * h)

        ends = [*self.times[1:], t_end]
        out = []
        for i, (net, t0, t1) in enumerate(zip(self.networks, self.times, ends)):
            if t0 >= t_end and i:
                break
            last = i == len(self.networks) - 1 or self.times[i + 1] >= t_end
            t1 = min(t1, t_end)
            a = first_at_or_after(t0)
            b = M if last else first_at_or_after(t1) - 1
            out.append(Segment(net, t0, t1, a, b))
            if last:
                break
        return out

    def __repr__(self):
        return f"Schedule({self.name}, N={self.n}, times={list(self.times)})"


@dataclass(frozen=True)
class Segment:
    """One interval of a schedule on the sample grid: ``net`` acts on ``[t0, t1)`` and reads
    samples ``a..b`` (none when ``b < a``)."""

    net: Network
    t0: float
    t1: float
    a: int
    b: int

    @property
    def count(self) -> int:
        return max(0, self.b - self.a + 1)


def switching(networks, times) -> Schedule:
    """A schedule of networks: ``networks[i]`` acts on ``[times[i], times[i+1])`` (SPEC §9).

    Parameters
    ----------
    networks : list of Network
        All on the same N robots. A robot that fails is one whose links are removed from
        its failure on.
    times : sequence of float
        Start time of each network in seconds: ``times[0] == 0``, strictly increasing.

    Returns
    -------
    Schedule
        Pass it to :class:`~torchfield.observer.Observer` in place of a network.

    Raises
    ------
    TypeError, ValueError
        On networks of different N, times that do not start at 0 or do not increase, or a
        length mismatch.

    Examples
    --------
    >>> import torchfield as tf
    >>> a = tf.from_edges([(0, 1)], 3)   # robot 2 alone at first
    >>> b = tf.from_edges([(0, 1), (1, 2)], 3)   # then 1 meets 2
    >>> sched = tf.switching([a, b], [0.0, 2.0])
    >>> obs = tf.Observer(sched, [0], T=5.0, rate=10.0)
    >>> bool(tf.unobservable_robots(obs).any())  # 2 reaches 0 only through the switch
    False
    >>> gone = tf.switching([a, tf.from_edges([(1, 2)], 3)], [0.0, 2.0])  # 1 leaves 0 as it meets 2
    >>> tf.unobservable_robots(tf.Observer(gone, [0], T=5.0, rate=10.0)).tolist()
    [[False, False, True]]
    """
    return Schedule(networks, times)


class _StillPropagator(Propagator):
    """A network without links: nothing moves, ``exp(-0 t) = I`` exactly."""

    name = "still"

    def step(self, s):
        return s

    def product_error(self, T: float) -> float:
        return 0.0

    def time_reads(self, s, M):
        return self.read(s)[:, :, None, :].expand(-1, -1, M + 1, -1).clone()

    def weighted_time_sum(self, y3, weights):
        return self.scatter((y3 * weights[:, None]).sum(2))


class SchedulePropagator(Propagator):
    """Propagation through a :class:`Schedule` (SPEC §9): the product of the intervals' exact
    propagators, in robot coordinates.

    It has no single step (the step changes with the interval): the observer's sweeps take the
    whole-series routes :meth:`time_reads` and :meth:`weighted_time_sum`, which walk the
    intervals forward (reads) and backward (the adjoint, the reversed product)."""

    name = "switching"
    has_step = False

    def __init__(self, schedule: Schedule, acc, h, M, dtype, device, propagator="auto", times=None,
                 **options):
        super().__init__([schedule], acc, h, dtype, device)
        self.schedule, self.M = schedule, int(M)
        # the sample times: t_m = m h, or per-robot times' union grid (SPEC §13; h their mean step)
        self.t = None if times is None else [float(v) for v in times]
        self.segments = schedule.segments(M, h, self.t)
        self._options = options
        self._props: dict = {}  # one propagator per distinct network
        with single_threaded(self._one_thread()):
            self._build_batched(propagator)
            for seg in self.segments:
                self._prop(seg.net, propagator)
        names = sorted({p.name for p in self._props.values()})
        self.name = f"switching/{'+'.join(names)}"
        self.requested = propagator
        self.exact = all(p.exact for p in self._props.values())
        self.allow_slow = bool(options.get("allow_slow", False))
        if propagator == "spectral" and "spectral" not in names:
            warn_spectral_fallback(f"no interval of {schedule.name}")
        check_work(self, 1, "one sweep (observe, or one product with G)")

    def _one_thread(self, B: int = 1) -> bool:
        """Whether the per-interval work runs on one thread (torchfield.threads): on the CPU,
        where an interval's matrices (N x N) and states (B x N) are small. A swarm in motion
        has hundreds of intervals, each a few tiny products, exponentials and (batched)
        eigendecompositions of N x N: more threads than one only wait for each other there,
        and far longer where the cores are busy (docs/benchmarks.md, "Threads")."""
        n = self.n
        return torch.device(self.device or "cpu").type == "cpu" and n * n <= SMALL_ELEMENTS \
            and self.topologies * B * n <= SMALL_ELEMENTS

    def _build_batched(self, request):
        """Networks that resolve to ``eigh`` are factored as topology batches (one batched
        eigendecomposition per chunk instead of one call per network: a swarm in motion has
        hundreds of distinct graphs), then selected one by one (shared tensors)."""
        nets = list({id(s.net): s.net for s in self.segments if s.net.num_edges}.values())
        group = [net for net in nets if resolve_propagator(request, [net]) == "eigh"]
        if len(group) < 2:
            return
        per = max(1, _BATCH_ELEMENTS // (self.n * self.n))
        for lo in range(0, len(group), per):
            chunk = group[lo:lo + per]
            P = build_propagator("eigh", chunk, self.acc.expand(len(chunk), -1), self.h,
                                 self.dtype, self.device)
            for g, net in enumerate(chunk):
                self._props[id(net)] = P.select(g)

    def _prop(self, net, request="auto"):
        key = id(net)
        if key not in self._props:
            if net.num_edges == 0:
                self._props[key] = _StillPropagator([net], self.acc, self.h, self.dtype, self.device)
            else:
                name = resolve_propagator(request, [net])
                opts = dict(self._options)
                if name in ("rk4", "chebyshev"):
                    opts.setdefault("T", self.M * self.h)
                # "lattice" is the registry's name for what "spectral" gives a lattice
                self._props[key] = build_propagator("spectral" if name == "lattice" else name, [net],
                                                    self.acc, self.h, self.dtype, self.device, **opts)
        return self._props[key]

    def _advance(self, net, x, t):
        """``exp(-L t) x`` for fields x (G, B, N) in robot coordinates, exactly (t >= 0)."""
        if t <= 0:
            return x
        P = self._props[id(net)]
        if P.modal:  # a modal propagator: the exponent is elementwise
            return P.decode(P.encode(x) * torch.exp(-t * P.mu)[:, None, :])
        if isinstance(P, _StillPropagator):
            return x
        key = ("advance", id(net), round(t / self.h, 12))
        twin = self._props.get(key)
        if twin is None:  # the same propagator with the step t (expm: matrix_exp(-L t))
            opts = dict(self._options)
            if P.name in ("rk4", "chebyshev"):
                opts["T"] = t
            twin = self._props[key] = build_propagator(P.name, [net], self.acc, t, self.dtype,
                                                       self.device, **opts)  # expm, rk4, chebyshev
        return twin.decode(twin.step(twin.encode(x)))

    def sample_time(self, m: int) -> float:
        """The time of sample m (s)."""
        return m * self.h if self.t is None else self.t[m]

    def _offsets(self, seg):
        """Sample times of a segment from its first sample, (count,) tensor; None on the grid.
        Formed once per segment (every sweep walks them)."""
        if self.t is None:
            return None
        cache = self.__dict__.setdefault("_segment_offsets", {})
        if id(seg) not in cache:
            t = torch.tensor(self.t[seg.a:seg.b + 1], dtype=torch.float64)
            cache[id(seg)] = t - t[0]
        return cache[id(seg)]

    def gramian(self, M: int) -> torch.Tensor | None:
        """The sampled Gramian in closed form (1, N, N) where every interval's propagator is
        spectral and that is cheaper than probing: ``G = sum_i Phi_i^T G_i Phi_i``, with ``G_i``
        the interval's own samples in closed form (``(V_S^T V_S) o K_i``, the geometric sums of
        :func:`~torchfield.timekernel.sampled_kernel`) and ``Phi_i`` the flow to its first
        sample. O(S N^3) against the probe's O(N^2 k M); None where the probe is cheaper."""
        n, k = self.n, self.k
        if self.t is not None:  # per-robot times: no closed-form time sums
            return None
        if M != self.M or not all(p.modal or isinstance(p, _StillPropagator)
                                  for p in self._props.values() if isinstance(p, Propagator)):
            return None
        if len(self.segments) * (6 * n + k) >= 2 * k * (M + 1):
            return None
        with torch.inference_mode(False), torch.no_grad(), single_threaded(self._one_thread(n)):
            eye = torch.eye(n, dtype=self.dtype, device=self.device)[None]
            G = torch.zeros(1, n, n, dtype=self.dtype, device=self.device)
            for seg, P, Psi in self._walk(eye):  # Psi: rows Phi(t)^T at the first sample
                ends = (0.5 if seg.a == 0 else 0.0, 0.5 if seg.b == M else 0.0)
                if isinstance(P, _StillPropagator):  # Phi = I: sum of the weights, at the sensors
                    w = self.h * (seg.count - ends[0] - ends[1])
                    Gi = torch.zeros(1, n, n, dtype=self.dtype, device=self.device)
                    Gi[0, self.acc[0], self.acc[0]] = w
                else:
                    lam = P.mu
                    Vc = P.accessible_modes()
                    Gm = sampled_kernel(lam, lam, seg.count - 1, self.h, ends) * (Vc.transpose(1, 2) @ Vc)
                    Gi = P.decode(P.decode(Gm).transpose(1, 2)).transpose(1, 2)
                G = G + Psi @ Gi @ Psi.transpose(1, 2)
            return 0.5 * (G + G.transpose(1, 2))

    def step(self, s):
        raise NotImplementedError("a switching schedule has no single step exp(-L h): its operator "
                                  "changes with the interval")

    def sweep_seconds(self, B: int = 1) -> float:
        """The intervals' propagators, each over its own samples plus two fractional steps."""
        return sum((seg.count + 2) * self._props[id(seg.net)].sample_seconds(B) for seg in self.segments)

    def work_description(self) -> str:
        slow = {id(p): p for p in self._props.values()
                if isinstance(p, Propagator) and p.sample_seconds() > 0}
        parts = [p.work_description() for p in list(slow.values())[:2]]
        more = f" and {len(slow) - 2} more" if len(slow) > 2 else ""
        return (f"{len(self.segments)} intervals; per interval network over the whole horizon: "
                + "; ".join(parts) + more)

    def _norm_L(self) -> float:
        return max(p._norm_L() for p in self._props.values() if isinstance(p, Propagator)
                   and not isinstance(p, _StillPropagator)) if self._props else 0.0

    def product_error(self, T: float) -> float:
        """The intervals' errors added: ``||prod A_i - prod B_i|| <= sum ||A_i - B_i||`` for
        contractions, each over its interval plus one step; the fractional steps of expm, rk4
        and chebyshev are their own propagators, so each adds its one-step bound."""
        total = 0.0
        for seg in self.segments:
            P = self._props[id(seg.net)]
            total += P.product_error(seg.t1 - seg.t0 + self.h)
            if not P.modal:  # up to two fractional steps by twins with their own tol
                total += 2 * P.product_error(self.h)
        return total

    def time_reads(self, s, M, times=None):
        """Reads (G, B, M+1, k) of the fields ``s`` at every sample: interval by interval (at
        the times it was laid out for: ``times`` only confirms them)."""
        if M != self.M:
            raise ValueError(f"this schedule was laid out for M = {self.M} samples, not {M}")
        with single_threaded(self._one_thread(s.shape[1])):
            out = [sweep_reads(P, P.encode(z), seg.count - 1, self._offsets(seg))
                   for seg, P, z in self._walk(s)]
            return torch.cat(out, dim=2)

    def _walk(self, x):
        """Carry states ``x`` forward through the schedule: yields ``(segment, its propagator,
        x at the segment's first sample)`` for each interval that holds samples, advancing by
        the fractional steps to it and on to the next switch (intervals without samples are
        crossed whole)."""
        for seg in self.segments:
            if not seg.count:
                x = self._advance(seg.net, x, seg.t1 - seg.t0)
                continue
            x = self._advance(seg.net, x, self.sample_time(seg.a) - seg.t0)
            yield seg, self._props[id(seg.net)], x
            if seg is not self.segments[-1]:
                x = self._advance(seg.net, x, seg.t1 - self.sample_time(seg.a))

    def weighted_time_sum(self, y3, weights, times=None):
        """``sum_m w_m Phi(t_m)^T C^T y_m`` (G, B, N): the reversed product, interval by interval
        (at the times it was laid out for: ``times`` only confirms them)."""
        with single_threaded(self._one_thread(y3.shape[1])):
            return self._reversed_sum(y3, weights)

    def _reversed_sum(self, y3, weights):
        p = None
        for i in range(len(self.segments) - 1, -1, -1):
            seg = self.segments[i]
            P = self._props[id(seg.net)]
            start = self.sample_time(seg.a) if seg.count else seg.t0
            if p is not None:
                p = self._advance(seg.net, p, seg.t1 - start)
            if seg.count:
                q = P.decode(sweep_sums(P, y3[:, :, seg.a:seg.b + 1], weights[seg.a:seg.b + 1],
                                        self._offsets(seg)))
                p = q if p is None else p + q
            if p is not None:
                p = self._advance(seg.net, p, start - seg.t0)
        return p

    def select(self, g):
        if range(self.topologies)[g] != 0:
            raise IndexError(g)
        return self

    def __repr__(self):
        return (f"SchedulePropagator({self.schedule.name}, N={self.n}, k={self.k}, "
                f"intervals={len(self.segments)}, {self.name})")
