"""Validated configs to library objects: network, accessible set, field, observer.

No Hydra here beyond the config dataclasses; the optional parts of the library
(``torchfield.ocean`` for salinity) are imported when asked for, so a missing module
fails that job with a message saying what is missing rather than the whole app.
"""

from __future__ import annotations

import importlib
import logging
import math
from dataclasses import dataclass

import torch

import torchfield as tf
from torchfield.memory import check_memory, estimate_bytes
from torchfield.plan import NetworkTraits, Plan
from torchfield.sampling import sample_count

from .config import (
    AppConfig,
    FieldConf,
    FieldKind,
    Method,
    NetworkConf,
    NetworkKind,
    Operator,
    SensorKind,
    SensorsConf,
)

log = logging.getLogger("torchfield.app")

__all__ = ["Field", "build_accessible", "build_field", "build_mask", "build_network", "build_observer",
           "build_schedule", "check_job_memory", "gramian_form", "job_memory", "job_plan", "optional_module",
           "propagator_kind", "propagator_name", "reference_memory"]


def optional_module(name: str, feature: str):
    """Import ``torchfield.<name>`` or raise a RuntimeError that says which feature needs it."""
    try:
        return importlib.import_module(f"torchfield.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"torchfield.{name}":
            raise  # the module exists but one of its own dependencies is missing
        raise RuntimeError(f"{feature} needs torchfield.{name}, which this installation does not "
                           "have yet") from e


def build_network(conf: NetworkConf) -> tf.Network:
    kind = conf.kind
    if kind is NetworkKind.chain:
        return tf.chain(conf.n)
    if kind is NetworkKind.ring:
        return tf.ring(conf.n)
    if kind is NetworkKind.grid:
        return tf.grid(*conf.shape())
    if kind is NetworkKind.torus:
        return tf.torus(*conf.shape())
    if kind is NetworkKind.random_geometric:
        return tf.random_geometric(conf.n, conf.radius, seed=conf.seed)
    side = math.isqrt(conf.n)
    if kind is NetworkKind.random_regular:  # robots where a chain of n would stand
        return tf.random_regular(conf.n, conf.degree, seed=conf.seed, positions=tf.chain(conf.n).positions)
    if kind is NetworkKind.configuration:  # a grid's or a chain's degrees, wired at random
        like = tf.grid(side) if conf.like == "grid" else tf.chain(conf.n)
        return tf.configuration_model(like.degrees.round().long().tolist(), seed=conf.seed,
                                      positions=like.positions)
    if kind is NetworkKind.watts_strogatz:
        base = tf.torus(side) if conf.base == "torus" else tf.ring(conf.n)
        return tf.watts_strogatz(base, conf.p, seed=conf.seed)
    raise AssertionError(kind)  # the Enum makes this unreachable


def build_accessible(conf: SensorsConf, net: tf.Network, T: float = 50.0, rate: float = 10.0,
                     lam=1e-6, schedule=None, loss: float | None = None) -> torch.Tensor:
    """The accessible robots; ``placed`` chooses them for the observation ``T``, ``rate`` and the
    Tikhonov weight ``lam`` (1e-6 where lam is a rule chosen later from the data), on the
    motion's ``schedule`` where there is one, with i.i.d. ``loss`` as the expected Gramian
    (SPEC §9)."""
    k = conf.count if conf.count is not None else tf.sensor_count(conf.ratio, net.n)
    if conf.kind is SensorKind.first:
        return net.first(k)
    if conf.kind is SensorKind.random:
        return net.random(k, seed=conf.seed)
    lam = lam if isinstance(lam, (int, float)) and lam > 0 else 1e-6
    placed = tf.place_sensors(net if schedule is None else schedule, k,
                              criterion=conf.criterion.name, T=T, rate=rate, lam=lam, loss=loss)
    return torch.as_tensor(placed.accessible)


@dataclass
class Field:
    """The true field at the robots, with what the figure needs to draw it."""

    values: torch.Tensor  # (N,) float64
    units: str = ""
    extent: tuple | None = None  # (lon_min, lon_max, lat_min, lat_max) for geographic fields
    meta: dict | None = None


def build_field(conf: FieldConf, net: tf.Network) -> Field:
    if conf.kind is FieldKind.gaussian:
        return Field(tf.gaussian_field(net.positions, center=tuple(conf.center), width=conf.width,
                                       amplitude=conf.amplitude))
    ocean = optional_module("ocean", "field=salinity")
    if conf.path:
        kwargs = {"variable": conf.variable, "depth": conf.depth,
                  "plausible_range": None if conf.plausible_range is None else tuple(conf.plausible_range)}
        if conf.bbox is not None:
            kwargs["bbox"] = tuple(conf.bbox)
        if conf.time_index is not None:
            kwargs["time_index"] = conf.time_index
        gf = ocean.open_netcdf(conf.path, **kwargs)
    else:
        gf = ocean.salinity(box=conf.box, depth=conf.depth)
    values = torch.as_tensor(gf.at(net.positions, land=conf.land.name), dtype=torch.float64)
    lon, lat = [float(v) for v in gf.lon], [float(v) for v in gf.lat]
    # SPEC §6: the unit square spans the first to the last cell centre.
    extent = (lon[0], lon[-1], lat[0], lat[-1])
    return Field(values, units=str(getattr(gf, "units", "") or ""), extent=extent,
                 meta=dict(getattr(gf, "meta", {}) or {}))


def resolve_device(name: str) -> torch.device:
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device={name}: CUDA is not available on this machine (use device=cpu)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise RuntimeError(f"device={name}: MPS is not available on this machine (use device=cpu)")
    return dev


def build_schedule(conf: AppConfig, net: tf.Network):
    """``(schedule, tracks)`` of the robots' motion (``motion`` group), or ``(None, None)``."""
    m = conf.motion
    if m.kind.name == "none":
        return None, None
    if m.kind.name == "random_waypoint":
        tracks = tf.random_waypoint(net.n, m.speed, conf.T, seed=conf.seed, pause=m.pause,
                                    rate=conf.rate, start=net.positions)
    else:
        tracks = tf.lawnmower(net.n, m.speed, conf.T, lanes=m.lanes, rate=conf.rate)
    radius = m.radius
    if radius is None:  # the network's longest link: the swarm starts with its links
        e = net.edges
        radius = float((net.positions[e[:, 0]] - net.positions[e[:, 1]]).norm(dim=-1).max()) * (1 + 1e-9)
    schedule = tf.proximity_schedule(tracks, radius, weights=m.weights.name)
    first = schedule.networks[0]
    if m.kind.name == "random_waypoint" and first.num_edges != net.num_edges:
        log.warning("motion: at t = 0 the robots within radius %.3g have %d links where %s has %d; "
                    "links follow proximity from the start", radius, first.num_edges, net.name,
                    net.num_edges)
    return schedule, tracks


def build_mask(conf: AppConfig, obs: tf.Observer):
    """The received-samples mask (M+1, k) of ``loss``/``loss_burst``, or None (nothing lost)."""
    if conf.loss == 0:
        return None
    from torchfield.sampling import lossy_channel

    # its own stream: the noise draws do not change when loss is switched on
    return lossy_channel(obs.M, obs.k, conf.loss, conf.loss_burst, seed=[conf.seed, 1])


def build_observer(conf: AppConfig, net, accessible) -> tf.Observer:
    opts = {} if conf.propagator.tol is None else {"tol": conf.propagator.tol}
    if conf.propagator.allow_slow:
        opts["allow_slow"] = True
    return tf.Observer(net, accessible, T=conf.T, rate=conf.rate, propagator=conf.propagator.name.name,
                       dtype=conf.torch_dtype, device=resolve_device(conf.device), **opts)


# ------------------------------------------------------------------ memory, before building
def _edge_count(conf: NetworkConf) -> int:
    n = conf.size()
    if conf.kind is NetworkKind.chain:
        return n - 1
    if conf.kind is NetworkKind.ring:
        return n
    if conf.kind in (NetworkKind.grid, NetworkKind.torus):
        l1, l2 = conf.shape()
        return 2 * n if conf.kind is NetworkKind.torus else l1 * (l2 - 1) + l2 * (l1 - 1)
    if conf.kind is NetworkKind.random_regular:
        return n * conf.degree // 2
    if conf.kind in (NetworkKind.configuration, NetworkKind.watts_strogatz):
        return 2 * n  # at most a torus's (or grid's) links
    return 0  # random_geometric: bounded by its N x N distance matrix below


#: The kinds with an analytic spectrum and the spectral (DCT/Hartley) propagator.
LATTICES = (NetworkKind.chain, NetworkKind.ring, NetworkKind.grid, NetworkKind.torus)


def _sensor_count(conf: AppConfig) -> int:
    n = conf.network.size()
    return conf.sensors.count if conf.sensors.count is not None else tf.sensor_count(conf.sensors.ratio, n)


def job_plan(conf: AppConfig) -> Plan:
    """The library's plan for this job (:meth:`torchfield.plan.Plan.describe`), from the config
    alone (nothing is built): the network and a moving swarm's proximity graphs are described by
    their kind, size and grid shape; the accessible set is known where it is the first k robots,
    else it is taken as scattered (never whole rows)."""
    n, k = conf.network.size(), _sensor_count(conf)
    moving = conf.motion.kind.name != "none"
    if moving:  # the intervals' proximity graphs are no lattices
        nets = [NetworkTraits("proximity", n)]
    else:
        shape = conf.network.shape() if conf.network.kind in (NetworkKind.grid, NetworkKind.torus) else None
        nets = [NetworkTraits(conf.network.kind.name, n, shape)]
    # the first k robots (row-major on a grid) are known before anything is built
    acc = torch.arange(k) if conf.sensors.kind is SensorKind.first and not moving else k
    return Plan.describe(nets, acc, conf.propagator.name.name, switching=moving,
                         lost_samples=conf.loss > 0, device=torch.device(conf.device))


def propagator_kind(conf: AppConfig) -> str:
    """The propagator the library will run (``lattice``, ``eigh``, ``expm``, ``rk4`` or
    ``chebyshev``; for a moving swarm, that of its intervals), as the job's plan says."""
    return job_plan(conf).propagator.removeprefix("switching/")


def propagator_name(conf: AppConfig) -> str:
    """The name the library reports for the job's propagator (``Observer.propagator_name``):
    :func:`propagator_kind` as users name it (``spectral`` for ``lattice``), or
    ``switching/<name>`` for a moving swarm."""
    return job_plan(conf).propagator_name


def gramian_form(conf: AppConfig, form: str) -> str:
    """The form of G that ``form`` (``auto`` or ``matrix``) means for this job, as the job's
    plan decides it (``torchfield.plan.Plan.form``); ``tests/test_app.py`` checks it against
    the route the library reports."""
    return job_plan(conf).form(form)


def _solve_form(conf: AppConfig) -> str:
    """The form of G the job's solve holds: a lam rule and ``solver=direct`` need G as a
    matrix; ``auto`` (solver or operator) takes the matrix where it is cheap."""
    if isinstance(conf.lam, str):
        plan = job_plan(conf)
        # the rule's route (SPEC §7); the kernel form's rank is not known before the observer
        # exists: taken as r k >= N, where the exact routes hold the matrix (the larger estimate)
        route, _ = plan.lam_route("auto", rules_only=True, kernel_rank=lambda: plan.n)
        if route == "lowrank":
            return "kernel" if plan.modal and not plan.masked else "sweep"
        return plan.form("matrix")
    if conf.solver.method is Method.direct:
        return gramian_form(conf, "matrix")
    if conf.solver.method is Method.auto or conf.solver.operator is Operator.auto:
        return gramian_form(conf, "auto")
    if conf.solver.operator is Operator.gramian:
        return gramian_form(conf, "matrix")
    return "sweep"


def job_memory(conf: AppConfig) -> list[tuple[str, int, str]]:
    """``[(what, bytes, what to change), ...]``: the largest allocations a reconstruction job
    makes, estimated from the config alone (nothing is built). Lower bounds on the peak.

    Every route is covered: the network, the observed series, the propagator's matrices (the
    dense eigenvectors of ``eigh``, the accessible modes ``C V`` (k x N) that the spectral
    propagators read through on a chain, a ring or with scattered sensors), the form of G
    the solve holds (the sizes ``torchfield.normal`` checks), the sensor placement and the
    posterior covariance."""
    n = conf.network.size()
    k = _sensor_count(conf)
    M = sample_count(conf.T, conf.rate)
    item = 4 if conf.dtype.name == "float32" else 8
    out = []
    if conf.network.kind is NetworkKind.random_geometric:
        out.append((f"the random geometric graph's {n} x {n} distance and index matrices",
                    estimate_bytes(n, n, copies=3), "fewer robots (network.n)"))
    else:
        e = _edge_count(conf.network)
        # edge list (int64 pairs) and weights, with the intermediates that build them; positions
        out.append((f"the network {conf.network.kind.name} with N={n} robots and {e} edges",
                    estimate_bytes(e, 3, copies=3) + estimate_bytes(n, 2, copies=3) + estimate_bytes(n),
                    "fewer robots (network.n, network.l1, network.l2)"))
    # the observed series y (M+1, k), its noise, and the float64 copy result.npz stores
    out.append((f"the observations: (M+1) x k = {M + 1} x {k} samples",
                estimate_bytes(M + 1, k, itemsize=item, copies=2) + estimate_bytes(M + 1, k),
                "fewer sensors (sensors.ratio or sensors.count), a shorter T or a lower rate"))
    prop = propagator_kind(conf)
    dense = {"eigh": 3, "expm": 4}.get(prop)
    if dense:
        out.append((f"propagator={prop}'s dense N x N matrices (N={n})",
                    estimate_bytes(n, n, itemsize=item, copies=dense),
                    "propagator=spectral on a lattice, or chebyshev (no dense matrix)"))
    few_lines = prop == "lattice" and conf.network.kind in (NetworkKind.grid, NetworkKind.torus)
    if prop in ("lattice", "eigh") and not few_lines:
        # C V at the accessible robots, built from a k x N identity (propagators.accessible_modes)
        out.append((f"the {prop} propagator's accessible modes C V, k x N = {k} x {n}",
                    estimate_bytes(k, n, itemsize=item, copies=2),
                    "fewer sensors (sensors.ratio or sensors.count) or fewer robots"))
    if conf.solver.method is Method.direct:
        # whatever form it takes: G + lam I and its factor as dense N x N matrices at most
        out.append((f"a direct solve's dense N x N matrix G + lam I and its Cholesky factor (N={n})",
                    estimate_bytes(n, n, itemsize=item, copies=2),
                    "solver=cg (matrix-free), or fewer robots"))
    elif _solve_form(conf) in ("modal", "dense"):
        # the form, its factor and a work copy: torchfield.normal checks 3 x N^2 before forming it
        how = f"lam={conf.lam}'s" if isinstance(conf.lam, str) else f"solver={conf.solver.method.name}'s"
        out.append((f"{how} {_solve_form(conf)} N x N Gramian G + lam I and its factor (N={n})",
                    estimate_bytes(n, n, itemsize=item, copies=3),
                    "solver=cg solver.operator=sweep (matrix-free), or fewer robots"))
    if conf.sensors.kind is SensorKind.placed and conf.motion.kind.name != "none":
        samples = sample_count(conf.T, conf.rate) + 1  # the schedule: every robot's Gramian factor
        out.append(((f"choosing the sensors by {conf.sensors.criterion.name} on the motion's schedule "
                    f"(N x N x r per-robot factors, r <= min(N, M+1), N={n})"),
                    estimate_bytes(n, n, min(n, samples)), ("sensors=first or sensors=random, or "
                    "fewer robots")))
    elif conf.sensors.kind is SensorKind.placed:
        out.append((f"choosing the sensors by {conf.sensors.criterion.name} (N x N modal matrices, N={n})",
                    estimate_bytes(n, n, copies=2), "sensors=first or sensors=random, or fewer robots"))
    if conf.posterior:
        out.append((f"the posterior covariance (G + lam I)^-1, N x N (N={n})",
                    estimate_bytes(n, n, itemsize=item, copies=2), "posterior=false, or fewer robots"))
    return out


def check_job_memory(conf: AppConfig, limit: int | None = None) -> None:
    """Refuse (``torchfield.memory.MemoryLimitError``) a job whose largest allocation exceeds the
    memory limit, before anything is built."""
    for what, nbytes, hint in job_memory(conf):
        check_memory(nbytes, what, hint=hint, limit=limit)


def reference_memory(n: int, itemsize: int = 8) -> int:
    """Bytes of the direct solve behind ``dist_to_exact``: ``G + lam I`` and its factor."""
    return estimate_bytes(n, n, itemsize=itemsize, copies=2)

