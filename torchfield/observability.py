"""Degree of observability and robustness to noise (SPEC §4, §5).

Continuous observability Gramian ``W_O(0, T) = int_0^T exp(-L t) C^T C exp(-L t) dt`` and
the quantities built from it:

:func:`gramian`             W_O (dense, through eigh), or the sampled Gramian G of SPEC §3.
:func:`gramian_diagonal`    ``diag(V diag(c) V^T)``, each robot's share of the trace.
:func:`gramian_trace`       ``tr W_O`` exactly, for any accessible set.
:func:`trace_bounds`        Theorem 1 (the paper's [trace_bounds]), vectorised over k.
:func:`laplacian_energy`    the first-order Laplacian energy (squared H2 norm), SPEC §5.
:func:`observability_metrics`  eigenvalue metrics of W_O and of G + lam I.

Why the trace is cheap at any size: ``tr W_O = sum_{i in S} M_ii`` with
``M = V diag(c) V^T`` and ``c_j = (1 - exp(-2 lambda_j T)) / (2 lambda_j)`` (SPEC §4). For a
chain ``V`` is the orthonormal DCT-II basis, and ``V_ij^2 = s_j^2 (1 + cos(2 pi j (i+1/2)/n)) / 2``,
so ``diag(M)`` is a constant plus one length-n FFT of ``c`` — ``O(N log N)`` time, ``O(N)``
memory, no eigenvector formed. A grid's basis is a Kronecker product, so the same transform
runs along each lattice axis. On rings and tori ``M`` is circulant: its diagonal is constant.

Units: ``T`` in seconds, eigenvalues in 1/s, Gramian entries and traces in seconds
(measurement energy per unit squared initial state), the Laplacian energy in seconds.

Float64 limits (see ``docs/observability.md``): W_O is ill-conditioned beyond float64
(condition number ~1e16 on the 10x10 grid with k = 30, far more on chains), so its smallest
eigenvalue, determinant and condition number computed from the assembled matrix are
rounding noise once they fall below ``N * eps * lambda_max``; :func:`observability_metrics`
reports that resolution beside them. Trace, largest eigenvalue, numerical rank and every
metric of ``G + lam I`` with ``lam`` well above that resolution are trustworthy.
"""

from __future__ import annotations

import math

import torch

from .memory import check_gramian_trace_memory, check_laplacian_energy_memory
from .networks import Network, path_eigenvalues
from .observer import Observer, as_accessible
from .spectra import laplacian_eigh
from .validate import renamed_keyword

__all__ = [
    "gramian",
    "gramian_diagonal",
    "gramian_trace",
    "laplacian_energy",
    "modal_weights",
    "observability_metrics",
    "trace_bounds",
    "unobservable_robots",
]

_F64 = torch.float64
# Dense eigh is O(N^2) memory and O(N^3) time; past this a general graph is a mistake, not a job.
_MAX_DENSE_N = 20000


def _check_T(T) -> float:
    if isinstance(T, bool):
        raise TypeError(f"observation horizon T must be a number of seconds, got {T!r}")
    T = float(T)
    if not (T > 0 and math.isfinite(T)):
        raise ValueError(f"observation horizon T must be a finite number > 0 s, got {T}")
    return T


def _check_net(net) -> Network:
    if not isinstance(net, Network):
        raise TypeError(f"expected a torchfield Network, got {type(net).__name__}")
    return net


def _phi(s: torch.Tensor, T: float) -> torch.Tensor:
    """``int_0^T exp(-s t) dt = (1 - exp(-s T)) / s``, ``T`` at ``s = 0``.

    expm1 keeps full relative accuracy for the slow modes (``s T << 1``), which dominate
    the trace; the plain formula loses digits exactly there. In-place steps: this runs on
    every eigenvalue of a 1e8-robot lattice.
    """
    out = torch.expm1(s * -T)
    out.div_(s).neg_()
    out[s == 0] = T  # 0/0 above
    return out


def modal_weights(eigenvalues: torch.Tensor, T: float) -> torch.Tensor:
    """``c_j = int_0^T exp(-2 lambda_j t) dt`` (SPEC §4) for eigenvalues (...,) in 1/s; seconds.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> tf.modal_weights(torch.tensor([0.0, 1.0]), T=50.0)
    tensor([50.0000,  0.5000], dtype=torch.float64)
    """
    T = _check_T(T)
    lam = torch.as_tensor(eigenvalues, dtype=_F64)
    return _phi(2.0 * lam, T)


# ----------------------------------------------------------------------- diagonal of V c V^T
# Elementwise work runs over blocks of this many entries: at N = 1e8 a handful of full-size
# float64 temporaries would cost gigabytes, blocks keep the peak to a few bytes per robot.
_BLOCK = 1 << 20


def _fresh_lattice_eigenvalues(net: Network) -> torch.Tensor:
    """Chain/grid eigenvalues in modal order (as ``net.analytic_eigenvalues()``), freshly built.

    The callers overwrite them in place; building them here means no cached tensor of the
    network can ever be clobbered.
    """
    if net.kind == "chain":
        return path_eigenvalues(net.n)
    l1, l2 = net.shape
    return path_eigenvalues(l2)[:, None] + path_eigenvalues(l1)[None, :]  # mode (b, a) at b*l1 + a


def _modal_weights_(lam: torch.Tensor, T: float) -> torch.Tensor:
    """Overwrite eigenvalues ``lam`` (any shape, contiguous) with ``c = phi(2 lam, T)``, blockwise."""
    flat = lam.view(-1)
    for s in range(0, flat.numel(), _BLOCK):
        x = flat[s:s + _BLOCK]
        c = torch.expm1(x * (-2.0 * T))
        c.div_(x).mul_(-0.5)
        c[x == 0] = T
        x.copy_(c)
    return lam


def _squared_dct_rows(v: torch.Tensor) -> torch.Tensor:
    """``Q v`` along the last dim of a (B, n) block, ``Q = V o V`` (V the orthonormal DCT-II basis).

    ``(Q v)_i = sum_j u_j + Re sum_j u_j e^{i pi j/n} e^{2 pi i j i/n}`` with ``u_j = s_j^2 v_j / 2``:
    a squared cosine is a constant plus the cosine at twice the frequency, so one FFT does it.
    """
    n = v.shape[-1]
    u = v * (1.0 / n)  # s_j^2 / 2 = 1/n for j >= 1 ...
    u[..., 0] *= 0.5  # ... and 1/(2n) for j = 0
    theta = torch.arange(n, dtype=v.dtype, device=v.device) * (math.pi / n)
    z = torch.complex(u * torch.cos(theta), u * torch.sin(theta))
    out = torch.fft.ifft(z, dim=-1, norm="forward").real  # norm="forward": the plain sum
    return out + u.sum(-1, keepdim=True)


def _squared_dct_long_(c: torch.Tensor) -> torch.Tensor:
    """:func:`_squared_dct_rows` for one long 1-D ``c``, in place, building the FFT input blockwise.

    One FFT of length n cannot be split, but its input can be assembled without full-size
    temporaries: the peak is ``c`` + the complex input + the FFT's own workspace (~56 B/robot).
    """
    n = c.numel()
    z = torch.empty(n, dtype=torch.complex128 if c.dtype == _F64 else torch.complex64, device=c.device)
    zr = torch.view_as_real(z)
    total = 0.0
    for s in range(0, n, _BLOCK):
        u = c[s:s + _BLOCK] * (1.0 / n)
        if s == 0:
            u[0] *= 0.5
        theta = torch.arange(s, s + u.numel(), dtype=c.dtype, device=c.device) * (math.pi / n)
        zr[s:s + _BLOCK, 0] = u * torch.cos(theta)
        zr[s:s + _BLOCK, 1] = u * torch.sin(theta)
        total += float(u.sum())
    z = torch.fft.ifft(z, norm="forward")
    for s in range(0, n, _BLOCK):
        c[s:s + _BLOCK] = z.real[s:s + _BLOCK] + total
    return c


def _squared_dct_axis_(d: torch.Tensor, axis: int) -> torch.Tensor:
    """Apply ``Q`` along ``axis`` of a contiguous 2-D ``d``, in place, a block of lines at a time."""
    R, C = d.shape
    if axis == 1:
        step = max(1, _BLOCK // C)
        for r in range(0, R, step):
            d[r:r + step] = _squared_dct_rows(d[r:r + step])
    else:
        step = max(1, _BLOCK // R)
        for c in range(0, C, step):
            d[:, c:c + step] = _squared_dct_rows(d[:, c:c + step].T).T
    return d


@renamed_keyword("net", "network")
def gramian_diagonal(network: Network, T: float) -> torch.Tensor:
    """``diag(M)``, ``M = V diag(c) V^T = int_0^T exp(-2 L t) dt`` (SPEC §4): (N,) float64, seconds.

    Entry ``i`` is what robot ``i`` adds to ``tr W_O`` when it is read, so
    ``tr W_O = gramian_diagonal(network, T)[accessible].sum()``. Chains and grids: the squared-DCT
    transform, ``O(N log N)`` time and ``O(N)`` memory at any N; rings and tori: ``tr M / N``
    (M is circulant); other graphs: dense ``eigh``, ``O(N^3)``.

    Examples
    --------
    >>> import torchfield as tf
    >>> tf.gramian_diagonal(tf.chain(4), T=1.0)
    tensor([0.5735, 0.4169, 0.4169, 0.5735], dtype=torch.float64)
    """
    network, T = _check_net(network), _check_T(T)
    if network.kind == "chain":
        c = _modal_weights_(_fresh_lattice_eigenvalues(network), T)
        return _squared_dct_long_(c) if c.numel() > _BLOCK else _squared_dct_rows(c[None])[0]
    if network.kind == "grid":
        c = _modal_weights_(_fresh_lattice_eigenvalues(network), T)  # (l2, l1): mode (b, a)
        _squared_dct_axis_(c, 1)  # mode a -> column
        _squared_dct_axis_(c, 0)  # mode b -> row
        return c.view(-1)
    if network.kind in ("ring", "torus"):
        c = modal_weights(network.analytic_eigenvalues(), T)
        return torch.full((network.n,), float(c.sum()) / network.n, dtype=_F64)
    if network.n > _MAX_DENSE_N:
        raise ValueError(f"{network.name}: a general graph needs a dense eigh (O(N^2) memory); "
                         f"N = {network.n} exceeds {_MAX_DENSE_N}")
    lam, V, _ = laplacian_eigh(network.dense_laplacian(_F64), network.component_labels())
    return (V * V) @ modal_weights(lam, T)


@renamed_keyword("net", "network")
def gramian_trace(network: Network, accessible: torch.Tensor | list[int], T: float = 50.0) -> torch.Tensor:
    """Exact ``tr W_O(0, T)`` for the robots in ``accessible`` (SPEC §4 [trace_gram]).

    Parameters
    ----------
    network : Network.
    accessible : index list (k,) (or a boolean mask (N,)), or (B, k) for B sets at once.
    T : horizon in seconds (> 0).

    Returns
    -------
    0-d float64 tensor (seconds), or (B,) for a batch of sets. Chains and grids in
    ``O(N log N)`` time / ``O(N)`` memory at any N (tested to N = 1e8); see
    :func:`gramian_diagonal` for the other families.

    Examples
    --------
    >>> import torchfield as tf
    >>> net = tf.grid(10)
    >>> round(float(tf.gramian_trace(net, net.first(30), T=50.0)), 2)
    26.36
    """
    network = _check_net(network)

    check_gramian_trace_memory(network)  # before the O(N) (or dense) diagonal is built
    acc = as_accessible(accessible, network.n)
    return gramian_diagonal(network, T)[acc].sum(-1)


# ---------------------------------------------------------------------------- Theorem 1
def _check_ks(k, n: int) -> torch.Tensor:
    if isinstance(k, bool):
        raise TypeError(f"k must be an integer number of accessible robots, got {k!r}")
    kt = torch.as_tensor(k)
    if kt.dtype == torch.bool:
        raise TypeError("k must be integer counts, not a boolean mask")
    if kt.is_floating_point():
        if not torch.isfinite(kt).all() or not torch.equal(kt, kt.round()):
            raise TypeError(f"k must be integers, got {k!r}")
    elif kt.is_complex():
        raise TypeError(f"k must be integers, got {k!r}")
    kt = kt.long()
    if kt.dim() > 1:
        raise ValueError(f"k must be an integer or a 1-D list of integers, got shape {tuple(kt.shape)}")
    if kt.numel() == 0:
        raise ValueError("k is empty: give at least one number of accessible robots")
    bad = kt[(kt < 1) | (kt > n)]
    if bad.numel():
        raise ValueError(f"number of accessible robots k must satisfy 1 <= k <= N={n}, "
                         f"got {bad.unique().tolist()[:10]}")
    return kt


@renamed_keyword("net", "network")
def trace_bounds(network: Network, k: int | list[int] | torch.Tensor,
                 T: float = 50.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Theorem 1: ``sum of the k smallest c_j <= tr W_O <= sum of the k largest c_j`` (SPEC §4).

    Parameters
    ----------
    network : Network (analytic spectrum for the lattices; eigvalsh otherwise).
    k : int or 1-D list/tensor of ints in ``1..N`` — a whole sensor-ratio curve in one call.
    T : horizon in seconds (> 0).

    Returns
    -------
    ``(lower, upper)``: float64 tensors of k's shape (0-d for an int), seconds. They hold for
    *every* set of k accessible robots, not only the first k. ``O(N log N)`` (one sort).

    Examples
    --------
    >>> import torchfield as tf
    >>> lower, upper = tf.trace_bounds(tf.grid(10), 30, T=50.0)
    >>> round(float(lower), 2), round(float(upper), 2)
    (2.57, 75.37)
    """
    network, T = _check_net(network), _check_T(T)
    ks = _check_ks(k, network.n)
    if network.kind in ("chain", "grid"):
        lam = _fresh_lattice_eigenvalues(network).reshape(-1)  # a chain's are already ascending
        if network.kind == "grid":
            lam.numpy().sort()  # in place: torch.sort would add values and int64 indices (16 B/robot)
    else:
        lam = network.eigenvalues().clone()
    c = _modal_weights_(lam, T)  # descending, since c falls with lambda
    ascending = c.flip(0)
    lower = ascending.cumsum_(0)[ks - 1]
    del ascending
    upper = c.cumsum_(0)[ks - 1]
    return lower, upper


def unobservable_robots(obs: Observer) -> torch.Tensor:
    """Robots whose initial value reaches no received sample: (G, N) bool.

    Nothing such a robot holds ever reaches a sensor while it is read, so G is zero on it and
    its initial value cannot be reconstructed (only the prior is returned there). On one
    network these are the connected components that hold no read robot (a robot read only at
    ``t = 0`` reads itself alone: the links have not acted yet). On a switching schedule
    (SPEC §9) a robot counts as heard when a chain of links, each acting in its own interval and
    in time order, carries its value to a sensor before one of that sensor's received samples:
    intervals after the last received sample (links that appear only after ``T``, say) count
    for nothing. A robot counts as heard only when it is heard in every field (per-field masks).

    Examples
    --------
    >>> import torchfield as tf
    >>> two = tf.from_edges([(0, 1), (2, 3)], 4)  # two components
    >>> obs = tf.Observer(two, [0], T=5.0, rate=10.0)
    >>> tf.unobservable_robots(obs)
    tensor([[False, False,  True,  True]])
    >>> late = tf.switching([two, tf.from_edges([(1, 2), (2, 3)], 4)], [0.0, 10.0])
    >>> tf.unobservable_robots(tf.Observer(late, [0], T=6.0, rate=10.0))  # links from t = 10 on
    tensor([[False, False,  True,  True]])
    """
    P = obs.propagator
    # A sample counts where it carries weight: received (SPEC §9), and not a lone per-robot
    # sample, whose trapezoid weight is 0 (SPEC §13).
    if obs.plan.has_step:  # one network: a sample at t_0 = 0, and any later sample, suffice
        got = obs.sampling.informative_reads()  # (Gm, Bm, 2, k)
        last = 1
    else:  # a schedule on the sample grid (intervals after t_M dropped): every sample's interval
        got = (obs.sampling.sample_weights() > 0).cpu()
        got = got.reshape((1,) * (4 - got.dim()) + tuple(got.shape))
        last = obs.M
    got = got.expand(obs.topologies, -1, last + 1, obs.k)
    times = getattr(obs, "times", None)
    t_first = 0.0 if times is None else float(times[0])
    out = torch.zeros(obs.topologies, obs.n, dtype=torch.bool)
    for g, net in enumerate(obs.networks):
        if not obs.plan.has_step:
            # a sample at an interval's start is read before that interval's links act
            # (the same test as SchedulePropagator._advance: a step of length <= 0 is none)
            spans = [(s.net, s.a, s.b, P.sample_time(s.a) - s.t0 <= 0) for s in P.segments]
        else:
            spans = [(net, 0, last, t_first <= 0)]
        out[g] = ~_heard(spans, got[g], P.acc[g].cpu(), obs.n).all(0)
    return out


def _heard(spans, got: torch.Tensor, acc: torch.Tensor, n: int) -> torch.Tensor:
    """(B, N) bool: the robots whose value at the first span's start reaches a sample in ``got``
    (B, M+1, k) of the sensors ``acc`` (k,), for ``spans`` ``(network, a, b, starts_on_sample)``
    in time order, each acting over samples a..b (none when b < a).

    Backwards in time: a sample adds its sensor; an interval of positive length spreads the
    set over the components of its network (``exp(-L t)`` with t > 0 is positive on each
    component and zero between components)."""
    heard = torch.zeros(got.shape[0], n, dtype=torch.bool)
    for net, a, b, on_start in reversed(spans):
        first = None
        if b >= a:
            here = got[:, a:b + 1]  # (B, c, k)
            if on_start:
                first, here = here[:, 0], here[:, 1:]
            heard |= _at_sensors(here.any(1), acc, n)
        if net.num_edges:
            labels = net.component_labels()
            parts = torch.zeros(heard.shape[0], int(labels.max()) + 1, dtype=torch.float64)
            heard = parts.index_add_(1, labels, heard.double())[:, labels] > 0
        if first is not None:
            heard |= _at_sensors(first, acc, n)
    return heard


def _at_sensors(read: torch.Tensor, acc: torch.Tensor, n: int) -> torch.Tensor:
    """(B, k) flags of the sensors ``acc`` (k,) as (B, N) flags of robots (a robot read twice
    counts once it is read by either)."""
    counts = torch.zeros(read.shape[0], n, dtype=torch.float64)
    return counts.index_add_(1, acc, read.double()) > 0



# --------------------------------------------------------------------------- SPEC §5
@renamed_keyword("net", "network")
def laplacian_energy(network: Network) -> float:
    """First-order Laplacian energy ``H = sum_{lambda_i > 0} 1 / (2 lambda_i)`` (SPEC §5), seconds.

    The squared H2 norm of ``dX/dt = -L X + W`` (unit white noise at every robot) seen through
    ``C_hat^T C_hat = I - 11^T/N``. Closed forms: chain ``(n^2 - 1)/12``, ring ``(n^2 - 1)/24``;
    grid and torus sum their analytic spectrum (O(N)); other graphs use eigvalsh.

    Disconnected networks raise ``ValueError``: every zero mode beyond the consensus one is
    seen by ``C_hat`` and is not damped, so the output variance grows without bound — there is
    no finite energy to return, and a silent ``inf`` would vanish from log plots unnoticed.

    Examples
    --------
    >>> import torchfield as tf
    >>> tf.laplacian_energy(tf.chain(100)), round(tf.laplacian_energy(tf.grid(10)), 3)
    (833.25, 33.656)
    """
    network = _check_net(network)

    check_laplacian_energy_memory(network)  # before the spectrum (or the dense Laplacian) is built
    n = network.n
    if network.kind == "chain":
        return (n * n - 1) / 12.0
    if network.kind == "ring":
        return (n * n - 1) / 24.0
    if network.kind in ("grid", "torus"):
        lam = network.analytic_eigenvalues()[1:]  # flat index 0 is the (0, 0) consensus mode
        return float((0.5 / lam).sum())
    if not network.is_connected:
        raise ValueError(f"{network.name} is disconnected ({network.components()} components): the "
                         "Laplacian energy is infinite (undamped zero modes); it is defined "
                         "for connected networks only")
    if n > _MAX_DENSE_N:
        raise ValueError(f"{network.name}: a general graph needs a dense eigvalsh; N = {n} exceeds {_MAX_DENSE_N}")
    lam = torch.linalg.eigvalsh(network.dense_laplacian(_F64))[1:]  # connected: one zero, the smallest
    return float((0.5 / lam).sum())


# ------------------------------------------------------------------------ dense Gramians
def gramian(obs: Observer, sampled: bool = False) -> torch.Tensor:
    """The observability Gramian, dense: (N, N), or (G, N, N) for a topology batch; seconds.

    ``sampled=False`` (default): the continuous ``W_O(0, T)`` of SPEC §4 through
    ``L = V diag(lambda) V^T``: ``W_O = V [(V^T C^T C V) o K] V^T`` with
    ``K_ij = int_0^T exp(-(lambda_i + lambda_j) t) dt``. ``O(N^3)``: moderate N only.

    ``sampled=True``: the trapezoid-sampled ``G`` of SPEC §3 (``obs.gramian()``), the matrix
    the ``direct`` solver inverts; ``G -> W_O`` as ``O(1/rate^2)``.
    """
    if not isinstance(obs, Observer):
        raise TypeError(f"expected an Observer, got {type(obs).__name__}")
    if sampled:
        return obs.gramian()
    if not obs.plan.closed_form_time:
        raise ValueError("the continuous Gramian W_O(0, T) is that of one network read at every "
                         "instant; with lost samples or switching networks only the sampled one "
                         "exists: tf.gramian(obs, sampled=True)")
    if obs.n > _MAX_DENSE_N:
        raise ValueError(f"the dense Gramian needs O(N^2) memory; N = {obs.n} exceeds {_MAX_DENSE_N}")
    dtype, dev = obs.dtype, obs.device
    L = torch.stack([net.dense_laplacian(dtype, dev) for net in obs.networks])
    acc = obs.accessible.reshape(-1, obs.k) if obs.batched else obs.accessible[None]
    lam, V, _ = laplacian_eigh(L, [net.component_labels() for net in obs.networks])
    CV = torch.gather(V, 1, acc.to(dev)[:, :, None].expand(-1, -1, obs.n))  # (G, k, N) = C V
    K = _phi(lam[:, :, None] + lam[:, None, :], obs.T)
    W = V @ ((CV.transpose(1, 2) @ CV) * K) @ V.transpose(1, 2)
    W = 0.5 * (W + W.transpose(1, 2))
    return W if obs.batched else W[0]


def _spectrum_metrics(ev: torch.Tensor, n: int, eps: float) -> dict:
    """Metrics of a symmetric PSD matrix from its ascending eigenvalues (one matrix)."""
    lmin, lmax = float(ev[0]), float(ev[-1])
    tol = n * eps * max(abs(lmax), abs(lmin))  # numpy.linalg.matrix_rank's default threshold
    resolved = ev[ev > tol]
    return {
        "trace": float(ev.sum()),
        "lambda_min": lmin,
        "lambda_max": lmax,
        "logdet": float(torch.log(ev).sum()) if lmin > 0 else -math.inf,
        "pseudo_logdet": float(torch.log(resolved).sum()),
        "cond": lmax / lmin if lmin > 0 else math.inf,
        "rank": int(resolved.numel()),
        "resolution": tol,
        "resolved": bool(lmin > tol),
    }


def observability_metrics(obs: Observer, lam: float = 1e-6) -> dict:
    """Degree-of-observability metrics of ``W_O(0, T)`` and of ``G + lam I`` (SPEC §4).

    Keys ``W_<m>`` and ``G_<m>`` for ``m`` in ``trace, lambda_min, lambda_max, logdet,
    pseudo_logdet, cond, rank, resolution, resolved``, plus ``G_effective_rank`` (eigenvalues
    of G above ``lam``: the modal directions the Tikhonov solve actually recovers), ``lam``,
    ``n``, ``k``, and ``unobservable`` (robots in connected components with no accessible
    robot: with any, W and G are exactly singular). Values are floats (lists for a topology
    batch).

    ``resolution = N * eps * lambda_max`` is the rounding floor of an eigenvalue of the
    assembled matrix: ``lambda_min``, ``logdet`` and ``cond`` are noise when ``resolved`` is
    False (always the case for W_O beyond a few dozen robots: its true smallest eigenvalues
    lie far below 1e-16 lambda_max). ``rank`` counts eigenvalues above the floor and
    ``pseudo_logdet`` sums their logs; both are stable. G + lam I is resolved whenever
    ``lam`` exceeds its floor (``lam = 1e-6`` does on the paper's networks).

    Examples
    --------
    >>> import torchfield as tf
    >>> obs = tf.Observer(tf.grid(4), [0, 1], T=5.0, rate=10.0)
    >>> m = tf.observability_metrics(obs)
    >>> m["n"], m["k"], m["G_rank"]
    (16, 2, 16)
    """
    lam = float(lam)
    if not (lam >= 0 and math.isfinite(lam)):
        raise ValueError(f"regularisation lam must be a finite number >= 0, got {lam}")
    W = gramian(obs).reshape(-1, obs.n, obs.n)
    eps = float(torch.finfo(obs.dtype).eps)
    evW = torch.linalg.eigvalsh(W).cpu().to(_F64)
    # G's spectrum from the cheapest form that holds it (rows, modal or dense): the same
    # eigenvalues in any orthonormal coordinates, and the decomposition is shared with the
    # solvers and the lam rules.
    evG = obs.normal_equations(0.0, "matrix").eigvalsh().cpu().to(_F64)
    rows = []
    for w, g in zip(evW, evG):
        row = {f"W_{k}": v for k, v in _spectrum_metrics(w, obs.n, eps).items()}
        row.update({f"G_{k}": v for k, v in _spectrum_metrics(g + lam, obs.n, eps).items()})
        row["G_effective_rank"] = int((g > lam).sum())
        rows.append(row)
    out = {key: [r[key] for r in rows] for key in rows[0]} if obs.batched else rows[0]
    # Robots in components without an accessible robot: their modes are exactly unobserved
    # (W and G are singular whatever T), so lambda_min, logdet and cond say so, not rounding.
    counts = unobservable_robots(obs).sum(-1).tolist()
    out.update(lam=lam, n=obs.n, k=obs.k, unobservable=counts if obs.batched else counts[0])
    return out
