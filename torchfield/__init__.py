"""torchfield: scalar field estimation by networked robot swarms, in PyTorch.

Reconstruct the initial values of N robots that average with their neighbours
(``dX/dt = -L X``) from the time series of k accessible robots, and analyse why the
communication topology matters. Conventions: ``SPEC.md`` (shipped as ``docs/SPEC.md``).
"""

from ._version import __version__  # noqa: F401  (one definition; pyproject.toml repeats it)
from .errors import (
    AccuracyWarning,
    ConfigError,
    DivergenceError,
    FolderBusy,
    InfeasibleConstraintError,
    MemoryLimitError,
    ModelWarning,
    SwarmLogError,
)
from .export import to_xarray, write_netcdf
from .fields import GriddedField, gaussian_field
from .motion import (
    Trajectories,
    lawnmower,
    plot_tracks,
    proximity_schedule,
    random_waypoint,
    tracks_figure,
)
from .networks import (
    Network,
    chain,
    configuration_model,
    from_edges,
    from_networkx,
    grid,
    random_geometric,
    random_regular,
    ring,
    sensor_count,
    torus,
    watts_strogatz,
)
from .noise import RULES as LAM_RULES
from .noise import LamChoice, choose_lam
from .normal import FORMS, NormalEquations, normal_equations
from .observability import (
    gramian,
    gramian_diagonal,
    gramian_trace,
    laplacian_energy,
    modal_weights,
    observability_metrics,
    trace_bounds,
    unobservable_robots,
)
from .observer import Observer
from .ocean import open_netcdf, salinity, salinity_boxes
from .placement import (
    Placement,
    Relaxation,
    place_sensors,
    placement_criterion,
    prior_covariance,
    relaxation_bound,
)
from .posterior import Posterior, posterior
from .sampling import Sampling, union_grid
from .schedule import Schedule, switching
from .solvers import Reconstruction, reconstruct
from .structure import (
    Calibration,
    Mismatch,
    ObservabilityRadius,
    calibrate,
    heat_strip_trace,
    lattice_strip_trace,
    model_mismatch,
    observability_radius,
    series_derivative,
    with_weights,
)
from .swarmlog import SwarmLog, read_swarm
from .tracking import Track, Tracker, track, track_to_xarray, write_track_netcdf

__all__ = [
    "FORMS",
    "LAM_RULES",
    "AccuracyWarning",
    "Calibration",
    "ConfigError",
    "DivergenceError",
    "FolderBusy",
    "GriddedField",
    "InfeasibleConstraintError",
    "LamChoice",
    "MemoryLimitError",
    "Mismatch",
    "ModelWarning",
    "Network",
    "NormalEquations",
    "ObservabilityRadius",
    "Observer",
    "Placement",
    "Posterior",
    "Reconstruction",
    "Relaxation",
    "Sampling",
    "Schedule",
    "SwarmLog",
    "SwarmLogError",
    "Track",
    "Tracker",
    "Trajectories",
    "calibrate",
    "chain",
    "choose_lam",
    "configuration_model",
    "from_edges",
    "from_networkx",
    "gaussian_field",
    "gramian",
    "gramian_diagonal",
    "gramian_trace",
    "grid",
    "heat_strip_trace",
    "laplacian_energy",
    "lattice_strip_trace",
    "lawnmower",
    "modal_weights",
    "model_mismatch",
    "normal_equations",
    "observability_metrics",
    "observability_radius",
    "open_netcdf",
    "place_sensors",
    "placement_criterion",
    "plot_tracks",
    "posterior",
    "prior_covariance",
    "proximity_schedule",
    "random_geometric",
    "random_regular",
    "random_waypoint",
    "read_swarm",
    "reconstruct",
    "relaxation_bound",
    "ring",
    "salinity",
    "salinity_boxes",
    "sensor_count",
    "series_derivative",
    "switching",
    "to_xarray",
    "torus",
    "trace_bounds",
    "track",
    "track_to_xarray",
    "tracks_figure",
    "union_grid",
    "unobservable_robots",
    "watts_strogatz",
    "with_weights",
    "write_netcdf",
    "write_track_netcdf",
]
