"""What is sampled when (SPEC §3, §9, §13): the sample times, their trapezoid weights, and which
samples exist.

One :class:`Sampling` per observer holds the per-sample weights ``W_ma`` of every sample time
``t_m`` and sensor ``a``; everything that sums over samples (the objective, the adjoint, every form
of ``G + lam I``, the lam rules, the posterior) takes them from it. Two models:

- **a grid** ``t_m = m h`` with the trapezoid weights ``w_m`` and a mask of received samples:
  ``W_ma = w_m [received]`` (SPEC §3, §9: a lost sample drops, its neighbours keep their weights);
- **per-robot times** (SPEC §13): robot a is read at its own sorted times ``t_{a,i}``; the times
  of all robots, merged, are the *union grid* ``t_m`` (:func:`union_grid`), and ``W_ma`` is robot
  a's trapezoid weight on its own times, ``(t_{a,i+1} - t_{a,i-1}) / 2`` (one-sided at the ends),
  where ``t_m = t_{a,i}``, and 0 where robot a has no sample at ``t_m``.

A switching network changes *which* Laplacian acts when; its sample-aligned segments are
:meth:`torchfield.schedule.Schedule.segments`.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["Sampling", "check_times", "lossy_channel", "robot_weights", "trapezoid_weights",
           "union_grid"]


def trapezoid_weights(M: int, h: float, dtype=torch.float64, device=None) -> torch.Tensor:
    """Trapezoid weights on ``t_m = m h``, m = 0..M: ``h/2`` at both ends, ``h`` inside (SPEC §3).
    Shape (M+1,), units of time (s)."""
    w = torch.full((M + 1,), h, dtype=dtype, device=device)
    if M == 0:
        return w * 0.0  # a single sample spans no time
    w[0] = w[-1] = h / 2
    return w


def _as_times(t, what: str) -> np.ndarray:
    """One robot's sample times as a float64 numpy vector, validated (finite, >= 0, increasing)."""
    a = _as_array(t, what)
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(f"{what}[{bad[0]}] = {float(a[bad[0]])}: sample times must be finite")
    bad = np.flatnonzero(a < 0)
    if bad.size:
        raise ValueError(f"{what}[{bad[0]}] = {a[bad[0]]:g} s: sample times are seconds after the "
                         "robots sampled the field (t = 0) and cannot be negative")
    bad = np.flatnonzero(np.diff(a) <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ValueError(f"{what}[{i}] = {float(a[i])!r} s follows {what}[{i - 1}] = "
                         f"{float(a[i - 1])!r} s: "
                         "a robot's sample times must be strictly increasing (sorted, no repeats)")
    return a


class _CheckedTimes(list):
    """Per-robot times that :func:`check_times` has validated (float64 vectors): passed again,
    they are not checked twice (an observer validates them, its :class:`Sampling` reuses them)."""


def _all_valid(ts: list) -> bool:
    """True where every robot's times are finite, >= 0 and strictly increasing: one vectorised
    pass over all robots' times (the per-robot checks name the first bad one otherwise)."""
    if len(ts) == 1:
        cat = ts[0]
    else:
        cat = np.concatenate(ts)
    if cat.size == 0:
        return True
    if not (np.isfinite(cat).all() and bool((cat >= 0).all())):
        return False
    step = np.diff(cat) > 0
    if len(ts) > 1:  # a robot's first time need not follow the previous robot's last
        ends = np.cumsum([a.size for a in ts])[:-1]
        ends = ends[(ends > 0) & (ends < cat.size)]
        step[ends - 1] = True
    return bool(step.all())


def _as_array(t, what: str) -> np.ndarray:
    """One robot's sample times as a 1-D float64 numpy vector (not yet validated)."""
    if isinstance(t, torch.Tensor):
        t = t.detach().cpu().double().numpy()
    try:
        a = np.asarray(t, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a 1-D array of sample times in seconds, got "
                        f"{type(t).__name__}") from None
    if a.ndim != 1:
        raise ValueError(f"{what} must be a 1-D array of sample times in seconds, got shape {a.shape}")
    return a


def check_times(times, k: int | None = None) -> list[np.ndarray]:
    """Per-robot sample times, validated: a list of ``k`` float64 vectors (SPEC §13).

    ``times`` is a list (or tuple) of k 1-D arrays or tensors, robot a's sorted sample times in
    seconds (>= 0, strictly increasing; an empty one means robot a has no sample), or a single
    1-D array or tensor of times shared by every robot (then ``k`` must be given). ValueError
    names the robot and the index of the first bad time."""
    if isinstance(times, _CheckedTimes) and (k is None or len(times) == k):
        return times
    if isinstance(times, (torch.Tensor, np.ndarray)) and np.ndim(times) == 1:
        if k is None:
            raise ValueError("one shared vector of sample times needs the number k of robots")
        shared = _as_times(times, "times")
        return _CheckedTimes([shared] * int(k))
    if not isinstance(times, (list, tuple)):
        raise TypeError("times must be a list of k 1-D arrays of sample times (one per accessible "
                        f"robot, seconds) or one 1-D array shared by every robot, got "
                        f"{type(times).__name__}")
    if k is not None and len(times) != k:
        raise ValueError(f"times holds {len(times)} series of sample times for k = {k} accessible "
                         "robots: give one (possibly empty) array per robot, in the accessible order")
    out = [_as_array(t, f"times[{a}] (robot {a})") for a, t in enumerate(times)]
    if not out:
        raise ValueError("times is empty: give one array of sample times per accessible robot")
    if not _all_valid(out):  # name the first bad time, robot by robot
        out = [_as_times(t, f"times[{a}] (robot {a})") for a, t in enumerate(out)]
    return _CheckedTimes(out)


def _union(cat: np.ndarray):
    """``(t, m)``: the sorted distinct values ``t`` of the robots' times concatenated robot by
    robot, and each time's index ``m`` in ``t`` (``np.unique(cat, return_inverse=True)``). A
    stable sort merges the robots' already sorted runs (2-3x faster than ``np.unique``'s)."""
    order = np.argsort(cat, kind="stable")
    ordered = cat[order]
    new = np.empty(cat.size, dtype=bool)
    new[:1] = True
    np.not_equal(ordered[1:], ordered[:-1], out=new[1:])
    m = np.empty(cat.size, dtype=np.int64)
    m[order] = np.cumsum(new) - 1
    return ordered[new], m


def union_grid(times, values=None):
    """The union grid of per-robot sample times and the series on it (SPEC §13).

    Parameters
    ----------
    times : list of k 1-D arrays or tensors
        Robot a's sample times in seconds (>= 0, strictly increasing; an empty array means no
        sample).
    values : list of k 1-D arrays or tensors, optional
        Robot a's values at its times (field units), each as long as ``times[a]``.

    Returns
    -------
    (t, y)
        ``t`` (M+1,) float64 tensor: the sorted union of every robot's times; ``y`` (M+1, k)
        float64 tensor with ``y[m, a]`` robot a's value at ``t[m]`` and NaN where robot a has no
        sample at ``t[m]`` (None without ``values``). ``tf.Observer(net, acc, times=times)``
        takes ``y`` as it is.

    Raises
    ------
    ValueError
        On unsorted, repeated, negative or non-finite times (naming the robot and the index), a
        ``values`` list of another length, a robot whose values and times differ in length, or a
        non-finite value; TypeError on what is not a list of arrays.

    Examples
    --------
    >>> from torchfield.sampling import union_grid
    >>> t, y = union_grid([[0.0, 0.2], [0.1, 0.2]], [[1.0, 2.0], [3.0, 4.0]])
    >>> t.tolist(), y.tolist()
    ([0.0, 0.1, 0.2], [[1.0, nan], [nan, 3.0], [2.0, 4.0]])
    """
    if isinstance(times, (torch.Tensor, np.ndarray)):
        raise TypeError("union_grid takes a list of k per-robot arrays of sample times, not one "
                        "array")
    ts = check_times(times)
    k = len(ts)
    t = _union(np.concatenate(ts))[0] if any(a.size for a in ts) else np.zeros(0)
    if t.size == 0:
        raise ValueError("no robot has a sample: every array in times is empty")
    if values is None:
        return torch.from_numpy(t), None
    if not isinstance(values, (list, tuple)):
        raise TypeError(f"values must be a list of k 1-D arrays (one per robot), got {type(values).__name__}")
    if len(values) != k:
        raise ValueError(f"values holds {len(values)} series for {k} robots' times")
    y = np.full((t.size, k), np.nan)
    for a, (ta, va) in enumerate(zip(ts, values)):
        if isinstance(va, torch.Tensor):
            va = va.detach().cpu().double().numpy()
        v = np.asarray(va, dtype=np.float64)
        if v.ndim != 1 or v.size != ta.size:
            raise ValueError(f"values[{a}] (robot {a}) has shape {v.shape}, its times {ta.shape}: "
                             "one value per sample time")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ValueError(f"values[{a}][{bad[0]}] (robot {a}, t = {ta[bad[0]]:g} s) = {v[bad[0]]}: "
                             "a sample's value must be finite (leave a sample that was not "
                             "received out of times)")
        y[np.searchsorted(t, ta), a] = v
    return torch.from_numpy(t), torch.from_numpy(y)


def robot_weights(t: np.ndarray) -> np.ndarray:
    """Trapezoid weights of one robot on its own sorted times (SPEC §13), seconds:
    ``(t_{i+1} - t_{i-1}) / 2`` inside, ``(t_1 - t_0) / 2`` and ``(t_n - t_{n-1}) / 2`` at the
    ends, 0 for a single sample (it spans no time)."""
    w = np.zeros(t.size)
    if t.size > 1:
        d = np.diff(t) / 2
        w[:-1] += d
        w[1:] += d
    return w


def as_mask(mask, M: int, k: int, G: int = 1) -> torch.Tensor:
    """A received-samples mask as a (Gm, Bm, M+1, k) bool tensor (Gm in {1, G}), validated.

    Accepts (M+1, k) (every field), (B, M+1, k) (one mask per field) or, for a batch of G
    topologies, (G, B, M+1, k). True = the sample arrived."""
    if isinstance(mask, np.ndarray):
        mask = torch.from_numpy(mask)
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"mask must be a bool tensor or array of shape (M+1, k) = ({M + 1}, {k}) "
                        f"(True = received), got {type(mask).__name__}")
    if mask.dtype != torch.bool:
        raise TypeError(f"mask must have dtype bool (True = received), got {mask.dtype}")
    if mask.dim() < 2 or tuple(mask.shape[-2:]) != (M + 1, k) or mask.dim() > 4 \
            or (mask.dim() == 4 and mask.shape[0] not in (1, G)):
        raise ValueError(f"mask must be (M+1, k) = ({M + 1}, {k}), (B, M+1, k)"
                         f"{f' or (G, B, M+1, k) with G = {G}' if G > 1 else ''}, got "
                         f"{tuple(mask.shape)}")
    if mask.numel() == 0:
        raise ValueError("mask is empty: give (M+1, k) received flags")
    m = mask.reshape((1,) * (4 - mask.dim()) + tuple(mask.shape)).cpu()
    lost = ~m.any(-1).any(-1)
    if bool(lost.any()):
        raise ValueError(f"every sample is lost for {int(lost.sum())} field(s): nothing was "
                         "received, nothing can be reconstructed")
    return m


def lossy_channel(M: int, k: int, loss: float, burst: float = 1.0, seed=0, fields: int | None = None
                  ) -> torch.Tensor:
    """A received-samples mask (M+1, k) (or (fields, M+1, k)) of a lossy link (SPEC §9).

    Each sensor's samples pass a two-state (Gilbert-Elliott) channel: in the bad state a
    sample is lost. The stationary loss fraction is ``loss`` and a run of lost samples lasts
    ``burst`` samples on average: ``P(bad -> good) = 1 / burst``, ``P(good -> bad) = loss /
    (burst (1 - loss))``, the first sample drawn from the stationary law. ``burst = 1`` is
    i.i.d. loss (each sample lost with probability ``loss``, independently).

    Parameters
    ----------
    M, k : int
        Samples 0..M of k sensors.
    loss : float
        Fraction of samples lost, in [0, 1).
    burst : float
        Mean length of a run of lost samples (>= 1; default 1, i.i.d.).
    seed : int or numpy.random.Generator
        The channel's randomness (default 0).
    fields : int, optional
        One mask per field: (fields, M+1, k).

    Returns
    -------
    BoolTensor
        True where the sample arrived.

    Examples
    --------
    >>> from torchfield.sampling import lossy_channel
    >>> mask = lossy_channel(999, 50, loss=0.3, burst=5.0, seed=1)
    >>> mask.shape, abs(1 - mask.double().mean().item() - 0.3) < 0.02
    (torch.Size([1000, 50]), True)
    """
    loss, burst = float(loss), float(burst)
    if not 0.0 <= loss < 1.0:
        raise ValueError(f"loss = {loss}: the fraction of lost samples must be in [0, 1)")
    if not (burst >= 1.0 and np.isfinite(burst)):
        raise ValueError(f"burst = {burst}: the mean run of lost samples must be >= 1 sample")
    if burst > 1.0 and loss / (burst * (1.0 - loss)) > 1.0:
        raise ValueError(f"loss = {loss} with runs of {burst:g} samples needs a channel that goes bad "
                         f"more often than every sample: the runs must last at least "
                         f"loss / (1 - loss) = {loss / (1 - loss):.3g} samples")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    shape = (1 if fields is None else int(fields), int(k))
    u = rng.random((int(M) + 1, *shape))
    if burst == 1.0 or loss == 0.0:
        lost = u < loss
    else:
        to_good, to_bad = 1.0 / burst, loss / (burst * (1.0 - loss))
        lost = np.empty(u.shape, dtype=bool)
        lost[0] = u[0] < loss
        for m in range(1, len(u)):  # sequential in time, vectorised over sensors and fields
            lost[m] = np.where(lost[m - 1], u[m] >= to_good, u[m] < to_bad)
    mask = torch.from_numpy(~lost).permute(1, 0, 2)  # (fields, M+1, k)
    return mask[0].contiguous() if fields is None else mask.contiguous()


class Sampling:
    """The samples of one observer: times ``t_m`` (m = 0..M), weights, which samples exist.

    On a grid (``times=None``): ``t_m = m h``, ``weights`` (M+1,) the trapezoid weights of SPEC §3,
    ``mask`` None (every sample received) or a (Gm, Bm, M+1, k) bool tensor (:func:`as_mask`); the
    per-sample weights are ``W_ma = w_m`` where sample m of sensor a arrived and 0 where it was lost
    (SPEC §9).

    With per-robot times (``times``: k validated vectors, :func:`check_times`): ``t`` (M+1,) is
    their union, ``mask`` (1, 1, M+1, k) says which robot has a sample at which ``t_m``, and the
    per-sample weights ``W_ma`` are each robot's trapezoid weights on its own times (SPEC §13).
    ``h`` is then the mean interval between a robot's consecutive samples (the grid's ``1/rate``
    when the times are a grid), the nominal step of SPEC §7's ``s^2 = sigma^2 h``, and ``weights``
    (M+1,) is ``max_a W_ma``, whose sum bounds ``||G||_2`` as on a grid.
    """

    def __init__(self, M: int, h: float, k: int, dtype, device, mask=None, G: int = 1, times=None):
        self.M, self.h, self.k = int(M), float(h), int(k)
        self.robot_times = None
        if times is not None:
            self._per_robot(times, dtype, device)
            return
        self.t = None  # t_m = m h: the observer's own grid
        self.weights = trapezoid_weights(M, h, dtype, device)
        self.mask = None if mask is None else as_mask(mask, M, k, G).to(device)

    def _per_robot(self, times, dtype, device):
        ts = check_times(times, self.k)
        sizes = np.array([a.size for a in ts], dtype=np.int64)
        cat = np.concatenate(ts) if len(ts) > 1 else ts[0]
        t, m = _union(cat)  # m: each sample's union index
        if t.size == 0:
            raise ValueError("no accessible robot has a sample time: nothing was received")
        # The samples held, robot by robot (robot-major): union index m, robot a, weight w.
        # Each robot's trapezoid weights (robot_weights), for all robots at once: the half
        # intervals between a robot's consecutive times, none across two robots.
        robot = np.repeat(np.arange(self.k), sizes)
        half = np.diff(cat) / 2
        half[robot[1:] != robot[:-1]] = 0.0
        w = np.zeros(cat.size)
        w[:-1] += half
        w[1:] += half
        got = np.zeros((t.size, self.k), dtype=bool)
        got[m, robot] = True
        top = np.zeros(t.size)  # max_a W_ma, from the samples held (0 where none is)
        np.maximum.at(top, m, w)
        self.robot_times = ts
        self.M = t.size - 1
        self.t = torch.from_numpy(t).to(dtype=dtype, device=device)
        self.weights = torch.from_numpy(top).to(dtype=dtype, device=device)
        self.mask = torch.from_numpy(got)[None, None].to(device)
        self._held = (m, robot, w, cat, np.concatenate([[0], np.cumsum(sizes)]))
        self._table = (dtype, device)  # W (M+1, k): built on first use (sample_weights)
        # the nominal step: mean interval between a robot's consecutive samples
        steps = int(np.maximum(sizes - 1, 0).sum())
        span = sum(float(a[-1] - a[0]) for a in ts if a.size > 1)
        self.h = span / steps if steps and span > 0 else float("nan")

    def held(self):
        """The samples held with per-robot times (SPEC §13), robot by robot: ``(m, a, w, t,
        offsets)``, numpy vectors of length n_s (union index, robot, trapezoid weight in s, time
        in s) and the (k+1,) offsets of each robot's run (robot a's samples are
        ``offsets[a]:offsets[a+1]``, in time order); None on a grid."""
        return self.__dict__.get("_held")

    def held_index(self, device) -> torch.Tensor:
        """The samples held as flat indices ``m k + a`` into an (M+1, k) series, on ``device``."""
        kept = self.__dict__.get("_held_index")
        if kept is None or kept[0] != device:
            m, a = self._held[:2]
            kept = self._held_index = (device, torch.from_numpy(m * self.k + a).to(device))
        return kept[1]

    def held_values(self, y: torch.Tensor) -> torch.Tensor:
        """The values (..., n_s) of series ``y`` (..., M+1, k) at the samples held, robot by
        robot (:meth:`held`'s order), with per-robot times (SPEC §13). One ``index_select``
        (advanced indexing ``y[..., m, a]`` takes ~4x as long)."""
        return y.flatten(-2).index_select(-1, self.held_index(y.device))

    def held_series(self, y: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
        """Series ``y`` (..., M+1, k) on the union grid with per-robot times (SPEC §13) as the
        solvers take it: the values of the samples held, 0 everywhere else (whatever ``y`` holds
        where a robot has no sample is ignored, NaN included). One gather of the n_s samples
        held, not a pass of NaN tests over the (M+1) k grid. ValueError names the first NaN
        where a robot has a sample (row, time and robot)."""
        m_np, a_np = self._held[:2]
        v = self.held_values(y)  # (..., n_s)
        if v.numel() and not bool(torch.isfinite(v.sum())):
            nan = torch.isnan(v.reshape(-1, m_np.size))
            if bool(nan.any()):
                f, s = nan.nonzero(as_tuple=True)
                first = int(torch.argmin((f.cpu() * (self.M + 1) + torch.from_numpy(m_np)[s.cpu()]) * self.k
                                         + torch.from_numpy(a_np)[s.cpu()]))
                row, robot = int(m_np[int(s[first])]), int(a_np[int(s[first])])
                raise ValueError(f"y is NaN at t = {float(times[row]):g} s (row {row}) for robot "
                                 f"{robot} (column {robot}), where its times have a sample: leave "
                                 "a sample not received out of that robot's times")
        out = torch.zeros_like(y, memory_format=torch.contiguous_format)
        out.flatten(-2).index_copy_(-1, self.held_index(y.device), v)
        return out

    @property
    def irregular(self) -> bool:
        """True for per-robot sample times (SPEC §13), False on a grid ``t_m = m h``."""
        return self.robot_times is not None

    @property
    def per_field(self) -> bool:
        """True when fields (or topologies) have masks of their own: G then differs per field."""
        return self.mask is not None and (self.mask.shape[0] > 1 or self.mask.shape[1] > 1)

    def sample_weights(self) -> torch.Tensor:
        """``W`` broadcastable to (G, B, M+1, k): ``w_m`` (M+1, 1), ``w_m [received]``, or the
        per-robot weights (M+1, k) (SPEC §13)."""
        if self.mask is None:
            return self.weights[:, None]
        W = self.__dict__.get("_W")
        if W is None and self.irregular:  # each sample's own weight, 0 where a robot has none
            m, a, w = self._held[:3]
            table = np.zeros((self.M + 1, self.k))
            table[m, a] = w
            W = self._W = torch.from_numpy(table).to(dtype=self._table[0], device=self._table[1])
        elif W is None:
            W = self._W = self.weights[:, None] * self.mask.to(self.weights.dtype)
        return W

    def informative_reads(self) -> torch.Tensor:
        """(Gm, Bm, 2, k) bool: whether each sensor has a sample of positive weight at the first
        time ``t_0`` (row 0) and at any later time (row 1), the two facts observability needs on
        one network (:func:`torchfield.observability.unobservable_robots`). With per-robot times
        from the samples held, without the (M+1, k) table."""
        if self.irregular:
            m, a, w = self._held[:3]
            out = np.zeros((2, self.k), dtype=bool)
            pos = w > 0  # a robot's lone sample has weight 0: it informs nothing
            out[(m[pos] > 0).astype(np.int64), a[pos]] = True
            return torch.from_numpy(out)[None, None]
        got = (self.sample_weights() > 0).cpu()
        got = got.reshape((1,) * (4 - got.dim()) + tuple(got.shape))
        return torch.stack([got[..., 0, :], got[..., 1:, :].any(-2)], -2).expand(-1, -1, -1, self.k)

    def weigh(self, r3: torch.Tensor) -> torch.Tensor:
        """``W_ma r_ma`` for series (G, B, M+1, k)."""
        return r3 * self.sample_weights()

    def keep(self, y3: torch.Tensor) -> torch.Tensor:
        """The series with lost samples set to 0 (whatever they held, NaN included)."""
        return y3 if self.mask is None else torch.where(self.mask, y3, torch.zeros((), dtype=y3.dtype,
                                                                                   device=y3.device))

    def received(self) -> int:
        """The number ``n_d`` of received samples (per field: the largest)."""
        if self.mask is None:
            return (self.M + 1) * self.k
        return int(self.mask.sum((-2, -1)).max())

    def nominal_samples(self) -> int:
        """Samples a full grid would hold: ``(M+1) k``; with per-robot times, k times the samples
        of the grid of step ``h`` from 0 to the last time, ``round(t_M / h) + 1``."""
        if not self.irregular:
            return (self.M + 1) * self.k
        if not self.h > 0:
            return self.received()
        return (round(float(self.t[-1]) / self.h) + 1) * self.k

    def received_fraction(self) -> float:
        """Received samples over all samples, in [0, 1] (averaged over per-field masks); with
        per-robot times, the samples held over :meth:`nominal_samples` (at most 1)."""
        if self.mask is None:
            return 1.0
        if self.irregular:
            return min(1.0, self.received() / self.nominal_samples())
        return float(self.mask.double().mean())

    def weight_total(self) -> float:
        """``sum_{m,a} W_ma`` (s): ``k sum_m w_m`` when every sample arrived (per field: the largest)."""
        if self.mask is None:
            return self.k * float(self.weights.double().sum())
        if self.irregular:
            return float(self.sample_weights().double().sum())
        return float((self.weights.double()[:, None] * self.mask.double().cpu()).sum((-2, -1)).max())

    def read_sensors(self) -> torch.Tensor:
        """(Gm, Bm, k) bool: the sensors with at least one received sample."""
        if self.mask is None:
            return torch.ones(1, 1, self.k, dtype=torch.bool)
        if self.irregular:  # a robot's lone sample has weight 0: it informs nothing
            held = np.zeros(self.k, dtype=bool)
            held[self._held[1][self._held[2] > 0]] = True
            return torch.from_numpy(held)[None, None]
        return self.mask.any(-2).cpu()


def sample_count(T: float, rate: float) -> int:
    """``M = round(T * rate)``: the index of the last sample on the grid ``t_m = m / rate`` over
    ``[0, T]`` (M + 1 samples, SPEC §3). The one definition every module and the app use."""
    return round(T * rate)
