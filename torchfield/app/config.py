"""Structured configs of the ``torchfield`` app, registered in Hydra's ConfigStore.

The YAML files in ``conf/`` fill these dataclasses; the dataclasses give every key a type,
so Hydra rejects a misspelt key or a wrong type at start-up, and Enums give the closed
choices (an unknown ``solver.method`` fails with "expected one of [cg, direct, ...]").
What types cannot say (ranges, a perfect-square grid, k <= N) is checked in
``__post_init__``, which runs when :func:`to_config` turns the composed DictConfig into
these objects, before the job computes or writes anything. Every message starts with the
offending key and value, as it would be typed on the command line.
"""

# ruff: noqa: UP006, UP035, UP045 -- OmegaConf 2.3 reads typing.Optional/List, not `X | None`/`list[X]`

from __future__ import annotations

import copy
import difflib
import math
import os
import re
import secrets
from dataclasses import dataclass, fields, is_dataclass
from dataclasses import field as dc_field  # `field` is also a config key
from enum import Enum
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from torchfield.errors import ConfigError
from torchfield.observer import OPERATORS
from torchfield.propagators import PROPAGATORS
from torchfield.sampling import sample_count
from torchfield.solvers import SOLVERS

from .datalog import check_data_conf
from .tracking_config import TrackingConf

__all__ = [
    "AppConfig",
    "ConfigError",
    "FieldConf",
    "NetworkConf",
    "NoiseConf",
    "ObservabilityConf",
    "PropagatorConf",
    "SensorsConf",
    "SolverConf",
    "job_config",
    "register",
    "to_config",
    "unknown_keys",
]




def _choices(name: str, names) -> type[Enum]:
    """A closed set of choices: member names are what the user types (``network.kind=grid``),
    values mirror them."""
    return Enum(name, {n: n for n in names})


NetworkKind = _choices("NetworkKind", ("chain", "grid", "ring", "torus", "random_geometric",
                                       "random_regular", "configuration", "watts_strogatz"))
try:  # the library's choices, where this installation has them
    from torchfield.noise import RULES as LAM_RULES
except ImportError:  # pragma: no cover
    LAM_RULES = ()
try:
    from torchfield.placement import CRITERIA as _CRITERIA
except ImportError:  # pragma: no cover
    _CRITERIA = {"dopt": True}

SensorKind = _choices("SensorKind", ("first", "random", "placed"))
Criterion = _choices("Criterion", tuple(_CRITERIA))
FieldKind = _choices("FieldKind", ("gaussian", "salinity"))
Land = _choices("Land", ("error", "nearest"))
# One source of truth: these choices are the library's registries.
Method = _choices("Method", SOLVERS)
PropagatorName = _choices("PropagatorName", ("auto", *PROPAGATORS))
Operator = _choices("Operator", OPERATORS)
Prior = _choices("Prior", ("zero", "consensus"))
DType = _choices("DType", ("float64", "float32"))
Mode = _choices("Mode", ("reconstruct", "observability", "tracking"))
Figure = _choices("Figure", ("trace_bounds", "energy", "metrics_vs_error"))
MotionKind = _choices("MotionKind", ("none", "random_waypoint", "lawnmower"))
LinkWeights = _choices("LinkWeights", ("unit", "smooth"))


def _int_at_least(value, key: str, minimum: int):
    if value is not None and value < minimum:
        raise ConfigError(f"{key}={value}: must be an integer >= {minimum}")


@dataclass
class NetworkConf:
    """``network`` group. ``n`` robots; for grid/torus ``n`` must be a perfect square unless
    ``l1`` (robots per row) or ``l1`` and ``l2`` give the shape. ``radius``/``seed``: random_geometric.
    Degree-matched graphs (docs/structure.md): ``random_regular`` (``degree``), ``configuration``
    (the degree sequence of a ``like`` = grid or chain of n robots, wired at random) and
    ``watts_strogatz`` (a ``base`` = ring or torus of n robots, each link rewired with
    probability ``p``); all seeded by ``seed``."""

    kind: NetworkKind = NetworkKind.grid
    n: Optional[int] = 100
    l1: Optional[int] = None
    l2: Optional[int] = None
    radius: float = 0.2
    seed: int = 0
    degree: int = 4
    like: str = "grid"
    base: str = "torus"
    p: float = 0.1

    def __post_init__(self):
        lattice = self.kind in (NetworkKind.grid, NetworkKind.torus)
        side_min = 3 if self.kind is NetworkKind.torus else 1
        for key in ("l1", "l2"):
            value = getattr(self, key)
            if value is not None and not lattice:
                raise ConfigError(f"network.{key}={value}: only grid and torus take l1/l2 "
                                  f"(network.kind={self.kind.name}); set network.n instead")
            _int_at_least(value, f"network.{key}", side_min)
        n_min = {NetworkKind.ring: 3, NetworkKind.torus: 9}.get(self.kind, 2)
        _int_at_least(self.n, "network.n", n_min)
        if self.kind is NetworkKind.random_geometric and not self.radius > 0:
            raise ConfigError(f"network.radius={self.radius}: must be > 0")
        if self.kind is NetworkKind.random_regular:
            _int_at_least(self.degree, "network.degree", 1)
            if self.n is not None and (self.degree >= self.n or (self.n * self.degree) % 2):
                raise ConfigError(f"network.degree={self.degree}: a {self.degree}-regular graph on "
                                  f"n={self.n} robots needs degree < n and n * degree even")
        if self.kind is NetworkKind.configuration and self.like not in ("grid", "chain"):
            raise ConfigError(f"network.like={self.like!r}: choose grid or chain (whose degree "
                              "sequence is wired at random)")
        if self.kind is NetworkKind.watts_strogatz:
            if self.base not in ("ring", "torus"):
                raise ConfigError(f"network.base={self.base!r}: choose ring or torus")
            if not 0.0 <= self.p <= 1.0:
                raise ConfigError(f"network.p={self.p}: a rewiring probability in [0, 1]")
        if self.kind in (NetworkKind.configuration, NetworkKind.watts_strogatz) and self.n is not None \
                and (self.like if self.kind is NetworkKind.configuration else self.base) in ("grid", "torus") \
                and math.isqrt(self.n) ** 2 != self.n:
            raise ConfigError(f"network.n={self.n} is not a perfect square: a square "
                              f"{self.like if self.kind is NetworkKind.configuration else self.base} "
                              "needs n = l*l")
        if lattice:
            self.shape()  # raises for a non-square n or an inconsistent l1/l2/n
        elif self.n is None:
            raise ConfigError(f"network.n=null: {self.kind.name} needs a number of robots")

    def shape(self) -> tuple[int, int]:
        """``(l1, l2)`` of a grid or torus, from ``n``, ``l1`` and ``l2``."""
        n, l1, l2 = self.n, self.l1, self.l2
        if l1 is not None and l2 is not None:
            if n is not None and n != l1 * l2:
                raise ConfigError(f"network.n={n} conflicts with network.l1 * network.l2 = "
                                  f"{l1} * {l2} = {l1 * l2}; set network.n=null or drop l1/l2")
            return l1, l2
        if n is None:
            raise ConfigError(f"network.n=null: a {self.kind.name} needs network.n, or both "
                              "network.l1 and network.l2")
        if l1 is not None or l2 is not None:
            side = l1 if l1 is not None else l2
            if n % side:
                key = "l1" if l1 is not None else "l2"
                raise ConfigError(f"network.n={n} is not a multiple of network.{key}={side}")
            return (side, n // side) if l1 is not None else (n // side, side)
        side = math.isqrt(n)
        if side * side != n:
            lo, hi = side * side, (side + 1) ** 2
            raise ConfigError(
                f"network.n={n} is not a perfect square: a square {self.kind.name} needs n = l*l "
                f"(e.g. {lo} or {hi}); for an l1 x l2 {self.kind.name} set network.l1 (and "
                "network.l2, or network.n=null)")
        return side, side

    def size(self) -> int:
        if self.kind in (NetworkKind.grid, NetworkKind.torus):
            l1, l2 = self.shape()
            return l1 * l2
        return int(self.n)


@dataclass
class SensorsConf:
    """``sensors`` group: the accessible robots, ``first`` k labels, a seeded ``random`` set, or
    ``placed`` by a design criterion (``criterion``: dopt, aopt, eopt, trace; SPEC §8).
    Exactly one of ``ratio`` (k = round(ratio N), at least 1) and ``count`` (k) is set."""

    kind: SensorKind = SensorKind.first
    ratio: Optional[float] = 0.3
    count: Optional[int] = None
    seed: int = 0
    criterion: Criterion = Criterion[next(iter(_CRITERIA))]

    def __post_init__(self):
        if (self.ratio is None) == (self.count is None):
            raise ConfigError(
                f"sensors.ratio={_show(self.ratio)} and sensors.count={_show(self.count)}: set exactly "
                "one (e.g. sensors=count sensors.count=30, or sensors.ratio=0.3)")
        if self.ratio is not None and not (0.0 < self.ratio <= 1.0):
            raise ConfigError(f"sensors.ratio={self.ratio}: must satisfy 0 < ratio <= 1")
        _int_at_least(self.count, "sensors.count", 1)


@dataclass
class FieldConf:
    """``field`` group. gaussian: ``center``, ``width``, ``amplitude`` on the unit square.
    salinity: a shipped ``box`` at ``depth`` m, or a NetCDF ``path`` (``variable``, ``bbox``
    = [lat_min, lat_max, lon_min, lon_max]; ``depth=null`` for a variable without a depth
    axis, ``time_index`` the time step of a file with a time axis); ``land`` says what a
    robot on land reads."""

    kind: FieldKind = FieldKind.gaussian
    center: List[float] = dc_field(default_factory=lambda: [0.5, 0.5])
    width: float = 0.15
    amplitude: float = 1.0
    box: str = "natl_subtropical"
    depth: Optional[float] = 25.0
    path: Optional[str] = None
    time_index: Optional[int] = None
    variable: str = "s_an"
    bbox: Optional[List[float]] = None
    land: Land = Land.error
    # A NetCDF file's values outside this range (psu) are refused as corrupt or unflagged fill
    # values; null accepts any value.
    plausible_range: Optional[List[float]] = dc_field(default_factory=lambda: [0.0, 45.0])

    def __post_init__(self):
        if len(self.center) != 2:
            raise ConfigError(f"field.center={list(self.center)}: must be [x, y]")
        if not self.width > 0:
            raise ConfigError(f"field.width={self.width}: must be > 0")
        if self.kind is FieldKind.salinity and self.path is None:
            if self.depth is None:
                raise ConfigError("field.depth=null: only a NetCDF file without a depth axis takes "
                                  "it (set field.path); the shipped boxes need a depth in metres")
            if self.time_index is not None:
                raise ConfigError(f"field.time_index={self.time_index}: only a NetCDF file with a "
                                  "time axis takes it (set field.path)")
        if self.time_index is not None and self.time_index < 0:
            raise ConfigError(f"field.time_index={self.time_index}: must be an integer >= 0")
        if self.bbox is not None and len(self.bbox) != 4:
            raise ConfigError(f"field.bbox={list(self.bbox)}: must be [lat_min, lat_max, lon_min, lon_max] "
                              "(degrees N, degrees E), as open_netcdf takes it")
        r = self.plausible_range
        if r is not None and (len(r) != 2 or not r[0] < r[1]):
            raise ConfigError(f"field.plausible_range={list(r)}: must be [low, high] with low < high, "
                              "or null")


@dataclass
class SolverConf:
    """``solver`` group: ``method`` and its stopping rule (``null`` = the library's default).
    ``log_every`` > 0 logs progress every that many iterations."""

    method: Method = Method.cg
    tol: Optional[float] = None
    max_iter: Optional[int] = None
    log_every: int = 0
    lr: Optional[float] = None  # adam
    history_size: int = 20  # lbfgs
    # cg/lbfgs/adam: products with G by sweeps or by the dense Gramian (auto: the Gramian for
    # spectral propagators up to torchfield.GRAMIAN_MAX_N robots).
    operator: Operator = Operator.auto

    def __post_init__(self):
        if self.tol is not None and not self.tol > 0:
            raise ConfigError(f"solver.tol={self.tol}: must be > 0 (or null for the default)")
        _int_at_least(self.max_iter, "solver.max_iter", 1)
        _int_at_least(self.log_every, "solver.log_every", 0)
        if self.lr is not None and not self.lr > 0:
            raise ConfigError(f"solver.lr={self.lr}: must be > 0")
        _int_at_least(self.history_size, "solver.history_size", 1)

    def options(self) -> dict:
        """Keyword options of :func:`torchfield.reconstruct` for this method."""
        if self.method is Method.direct:
            return {}
        opts = {"log_every": self.log_every, "operator": self.operator.value}
        if self.tol is not None:
            opts["tol"] = self.tol
        if self.max_iter is not None:
            opts["max_iter"] = self.max_iter
        if self.method is Method.adam and self.lr is not None:
            opts["lr"] = self.lr
        if self.method is Method.lbfgs:
            opts["history_size"] = self.history_size
        return opts


@dataclass
class PropagatorConf:
    """``propagator`` group: how ``exp(-L t)`` is applied; ``tol`` is the error target of the
    polynomial propagators (rk4, chebyshev), relative to ``||x0||`` over the horizon."""

    name: PropagatorName = PropagatorName.auto
    tol: Optional[float] = None
    #: run rk4/chebyshev work the library estimates at over 10 s instead of refusing it
    allow_slow: bool = False

    def __post_init__(self):
        if self.allow_slow and self.name not in (PropagatorName.rk4, PropagatorName.chebyshev):
            raise ConfigError("propagator.allow_slow=true: only propagator=rk4 or chebyshev can "
                              "be slow; the exact propagators need no permission")
        if self.tol is not None and self.name not in (PropagatorName.rk4, PropagatorName.chebyshev):
            raise ConfigError(f"propagator.tol={self.tol}: only propagator=rk4 or chebyshev takes "
                              "a tolerance")
        if self.tol is not None and not (0 < self.tol < math.inf):
            raise ConfigError(f"propagator.tol={self.tol}: must be a finite number > 0")


@dataclass
class NoiseConf:
    """``noise`` group: i.i.d. Gaussian measurement noise of standard deviation ``sigma``
    (field units), seeded by the top-level ``seed``."""

    sigma: float = 0.0

    def __post_init__(self):
        if not (self.sigma >= 0 and math.isfinite(self.sigma)):
            raise ConfigError(f"noise.sigma={self.sigma}: must be a finite number >= 0")


@dataclass
class MotionConf:
    """``motion`` group (SPEC §9): the robots move and their links follow proximity.

    ``random_waypoint`` starts the robots at the network's positions (where the field is
    sampled) and moves them between uniform random waypoints at ``speed`` (unit-square units per
    second), waiting ``pause`` s at each; ``lawnmower`` sweeps the square in ``lanes`` lanes per
    robot from the bottom edge. Two robots are linked while they are within ``radius``
    (null: the network's longest link at t = 0, so a random-waypoint swarm starts with the
    network's links), with ``weights`` unit or smooth; the positions are sampled at ``rate``."""

    kind: MotionKind = MotionKind.none
    speed: float = 0.01
    radius: Optional[float] = None
    pause: float = 0.0
    lanes: int = 4
    weights: LinkWeights = LinkWeights.unit

    def __post_init__(self):
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ConfigError(f"motion.speed={self.speed}: must be a finite number > 0 (units/s)")
        if self.radius is not None and not (self.radius > 0 and math.isfinite(self.radius)):
            raise ConfigError(f"motion.radius={self.radius}: must be a finite number > 0, or null")
        if not (self.pause >= 0 and math.isfinite(self.pause)):
            raise ConfigError(f"motion.pause={self.pause}: must be a finite number >= 0 (s)")
        _int_at_least(self.lanes, "motion.lanes", 1)


@dataclass
class ObservabilityConf:
    """``mode=observability``: which figures of the observability analysis to draw.
    ``n`` is the network size of the trace-bounds and metrics figures (a perfect square),
    ``ratios``/``sizes`` null for the analysis' defaults."""

    figures: List[Figure] = dc_field(default_factory=lambda: list(Figure))
    n: int = 100
    ratios: Optional[List[float]] = None
    sizes: Optional[List[int]] = None

    def __post_init__(self):
        side = math.isqrt(self.n) if self.n > 0 else 0
        if side < 2 or side * side != self.n:
            raise ConfigError(f"observability.n={self.n}: must be a perfect square >= 4 "
                              "(chain(n) is compared with the sqrt(n) x sqrt(n) grid)")
        for r in self.ratios or []:
            if not 0 < r <= 1:
                raise ConfigError(f"observability.ratios contains {r}: each must satisfy 0 < ratio <= 1")
        for s in self.sizes or []:
            if s < 4:
                raise ConfigError(f"observability.sizes contains {s}: each must be >= 4")


_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?|mps)$")


@dataclass
class AppConfig:
    """The whole job. ``T`` (s), ``rate`` (Hz), ``lam`` (Tikhonov weight), ``prior``,
    ``dtype``, ``device``, ``seed`` (noise and random draws), ``threads`` (torch intra-op
    threads; 0, the default: the job's share of the cores, ``max(1, cores // n_jobs)`` for a
    launcher running ``n_jobs`` jobs at once, see :func:`torchfield.app.run.job_threads`),
    ``exact_max_n`` (largest N for the direct solve behind ``dist_to_exact``)."""

    network: NetworkConf = dc_field(default_factory=NetworkConf)
    field: FieldConf = dc_field(default_factory=FieldConf)
    sensors: SensorsConf = dc_field(default_factory=SensorsConf)
    solver: SolverConf = dc_field(default_factory=SolverConf)
    propagator: PropagatorConf = dc_field(default_factory=PropagatorConf)
    noise: NoiseConf = dc_field(default_factory=NoiseConf)
    motion: MotionConf = dc_field(default_factory=MotionConf)
    observability: ObservabilityConf = dc_field(default_factory=ObservabilityConf)
    tracking: TrackingConf = dc_field(default_factory=TrackingConf)  # mode=tracking (SPEC §12)
    mode: Mode = Mode.reconstruct
    T: float = 50.0
    rate: float = 10.0
    lam: Any = 1e-6  # a number >= 0, or a rule that chooses it from the data (gcv, discrepancy, ...)
    prior: Prior = Prior.zero
    dtype: DType = DType.float64
    device: str = "cpu"
    seed: int = 0
    threads: int = 0
    exact_max_n: int = 2500
    plot: bool = True
    # Lost samples (SPEC §9): the fraction lost, each sensor's samples through a two-state
    # channel whose runs of lost samples last loss_burst samples on average (1: i.i.d.),
    # seeded by seed.
    loss: float = 0.0
    loss_burst: float = 1.0
    # The posterior standard deviation of every robot's value (SPEC §7; needs noise.sigma > 0).
    posterior: bool = False
    # With the same hydra.sweep.dir: skip every job whose folder holds a finished run of the same
    # overrides and config; run the rest.
    resume: bool = False
    # Your own swarm's log (SPEC §13, docs/your_data.md): a folder or a CF timeSeries .nc file;
    # the job then reconstructs from its samples (torchfield.app.owndata). data_read keeps that
    # many of its read robots (data_pick: first | random, seeded by seed).
    data: Optional[str] = None
    data_read: Optional[int] = None
    data_pick: str = "first"

    def __post_init__(self):
        for key in ("T", "rate"):
            value = getattr(self, key)
            if not (value > 0 and math.isfinite(value)):
                unit = "s" if key == "T" else "Hz"
                raise ConfigError(f"{key}={value}: must be a finite number > 0 {unit}")
        if sample_count(self.T, self.rate) < 1:
            raise ConfigError(f"T={self.T}, rate={self.rate}: T * rate < 1 gives fewer than two samples")
        rules = ", ".join(LAM_RULES)
        if isinstance(self.lam, str):
            if self.lam not in LAM_RULES:
                raise ConfigError(f"lam={self.lam}: expected a finite number >= 0 or a rule that "
                                  f"chooses it ({rules})")
            if self.lam == "discrepancy" and not self.noise.sigma > 0:
                raise ConfigError("lam=discrepancy needs the noise level: set noise.sigma > 0 "
                                  "(e.g. noise=gaussian)")
            if self.mode is Mode.observability:
                raise ConfigError(f"lam={self.lam}: mode=observability needs a number")
            if self.solver.method.name not in ("auto", "direct"):
                raise ConfigError(f"lam={self.lam} chooses lam from the spectrum of G: use solver=direct "
                                  f"or solver=auto (not solver={self.solver.method.name})")
        elif isinstance(self.lam, bool) or not isinstance(self.lam, (int, float)):
            raise ConfigError(f"lam={self.lam}: expected a finite number >= 0 or one of {rules}")
        else:
            self.lam = float(self.lam)
            if not (self.lam >= 0 and math.isfinite(self.lam)):
                raise ConfigError(f"lam={self.lam}: must be a finite number >= 0")
        if self.posterior and not self.noise.sigma > 0:
            raise ConfigError("posterior=true: the posterior standard deviation needs the noise "
                              "level: set noise.sigma > 0 (e.g. noise=gaussian)")
        if self.lam == 0 and self.solver.method is Method.direct:
            raise ConfigError("lam=0 with solver=direct: G is singular for k < N; use lam > 0")
        if not (0 <= self.loss < 1):
            raise ConfigError(f"loss={self.loss}: the fraction of lost samples must be in [0, 1)")
        if not (self.loss_burst >= 1 and math.isfinite(self.loss_burst)):
            raise ConfigError(f"loss_burst={self.loss_burst}: the mean run of lost samples must be "
                              ">= 1 sample")
        if self.loss_burst > 1 and self.loss / (self.loss_burst * (1 - self.loss)) > 1:
            raise ConfigError(f"loss={self.loss} loss_burst={self.loss_burst}: runs of lost samples "
                              f"must last at least loss / (1 - loss) = "
                              f"{self.loss / (1 - self.loss):.3g} samples")
        if self.sensors.kind.name == "placed" and self.sensors.criterion.name == "trace" and (
                self.motion.kind is not MotionKind.none or self.loss > 0):
            raise ConfigError("sensors.criterion=trace is the continuous Gramian of one fixed "
                              "network with every sample; with motion or loss use dopt, aopt or "
                              "eopt")
        check_data_conf(self)
        if not _DEVICE.match(self.device):
            raise ConfigError(f"device={self.device}: expected cpu, cuda, cuda:<index> or mps")
        _int_at_least(self.threads, "threads", 0)
        _int_at_least(self.exact_max_n, "exact_max_n", 0)
        if self.mode is Mode.reconstruct:
            n = self.network.size()
            if self.sensors.count is not None and self.sensors.count > n:
                raise ConfigError(f"sensors.count={self.sensors.count}: exceeds the network's N={n}")

    @property
    def torch_dtype(self):
        import torch

        return getattr(torch, self.dtype.name)


def _show(v) -> str:
    return "null" if v is None else str(v)


def _uid() -> str:
    return f"{os.getpid() % 100000:05d}{secrets.token_hex(2)}"


def register(cs: ConfigStore | None = None) -> ConfigStore:
    """Store the schema. ``config.yaml`` lists ``config_schema`` first in its defaults, so the
    group files merge into typed nodes: an unknown key or a wrong type fails at composition.

    Also registers the ``tf_uid`` resolver of the default run and sweep folders
    (``conf/hydra/default.yaml``): they end in ``${now:...%f}-${tf_uid:}``, microseconds plus
    the process id and random digits, unique even for runs started in the same second. It is
    cached, so one process (and a sweep's jobs, which copy its cache) resolves it once."""
    cs = cs or ConfigStore.instance()
    cs.store(name="config_schema", node=AppConfig)
    if not OmegaConf.has_resolver("tf_uid"):
        OmegaConf.register_new_resolver("tf_uid", _uid, use_cache=True)
    return cs


def unknown_keys(cfg, schema=None, prefix: str = "") -> list[tuple[str, str | None]]:
    """``[(dotted key, closest valid key or None), ...]`` for every key of ``cfg`` the schema
    does not declare. Hydra's ``+key=value`` adds keys to a structured config without a type
    check; this is what catches ``+lamda=1`` (for ``lam``)."""
    schema = schema or AppConfig
    declared = {f.name: f for f in fields(schema)}
    out = []
    for key in cfg:
        key = str(key)
        if prefix == "" and key == "hydra":
            continue
        if key not in declared:
            close = difflib.get_close_matches(key, list(declared), n=1, cutoff=0.6)
            out.append((prefix + key, prefix + close[0] if close else None))
            continue
        factory = declared[key].default_factory
        default = factory() if callable(factory) else None
        node = cfg._get_node(key) if isinstance(cfg, DictConfig) else None
        if is_dataclass(default) and isinstance(node, DictConfig) and not node._is_none():
            out += unknown_keys(node, type(default), f"{prefix}{key}.")
    return out


def _check_keys(cfg):
    bad = unknown_keys(cfg)
    if bad:
        parts = []
        for key, close in bad:
            parts.append(f"{key}: no such key" + (f" (did you mean {close}?)" if close else ""))
        raise ConfigError("; ".join(parts) + ". `python -m torchfield --help` lists the keys, "
                          "`--cfg job` prints the composed config")


def job_config(cfg: DictConfig) -> DictConfig:
    """The composed config without Hydra's own ``hydra`` node (a copy; the schema type kept)."""
    if "hydra" not in cfg:
        return cfg
    cfg = copy.deepcopy(cfg)
    with read_write(cfg), open_dict(cfg):
        del cfg["hydra"]
    return cfg


def to_config(cfg: DictConfig) -> AppConfig:
    """The composed DictConfig as an :class:`AppConfig`, validated (raises :class:`ConfigError`):
    every key declared by the schema, every value of its type and in range."""
    cfg = job_config(cfg)
    _check_keys(cfg)
    obj = OmegaConf.to_object(cfg)
    if not isinstance(obj, AppConfig):  # composed without the schema (should not happen)
        raise ConfigError("the configuration was not composed against config_schema")
    return obj
