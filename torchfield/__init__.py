"""torchfield: scalar field estimation by networked robot swarms, in PyTorch.

Reconstruct the initial values of N robots that average with their neighbours
(``dX/dt = -L X``) from the time series of k accessible robots, and analyse why the
communication topology matters. Conventions: ``SPEC.md`` (shipped as ``docs/SPEC.md``).
"""

from .dct import dct, idct
from .errors import AccuracyWarning, DivergenceError, ModelWarning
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
from .ocean import open_netcdf, salinity, salinity_boxes, salinity_study
from .placement import (
    InfeasibleConstraintError,
    Placement,
    Relaxation,
    place_sensors,
    placement_criterion,
    prior_covariance,
    relaxation_bound,
)
from .posterior import Posterior, posterior
from .propagators import PROPAGATORS, make_propagator
from .sampling import Sampling
from .schedule import Schedule, switching
from .solvers import SOLVERS, Reconstruction, reconstruct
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

__version__ = "0.1.0"

__all__ = [
    "FORMS",
    "LAM_RULES",
    "PROPAGATORS",
    "SOLVERS",
    "AccuracyWarning",
    "Calibration",
    "DivergenceError",
    "GriddedField",
    "InfeasibleConstraintError",
    "LamChoice",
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
    "Trajectories",
    "calibrate",
    "chain",
    "choose_lam",
    "configuration_model",
    "dct",
    "from_edges",
    "from_networkx",
    "gaussian_field",
    "gramian",
    "gramian_diagonal",
    "gramian_trace",
    "grid",
    "heat_strip_trace",
    "idct",
    "laplacian_energy",
    "lattice_strip_trace",
    "lawnmower",
    "make_propagator",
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
    "reconstruct",
    "relaxation_bound",
    "ring",
    "salinity",
    "salinity_boxes",
    "salinity_study",
    "sensor_count",
    "series_derivative",
    "switching",
    "to_xarray",
    "torus",
    "trace_bounds",
    "tracks_figure",
    "unobservable_robots",
    "watts_strogatz",
    "with_weights",
    "write_netcdf",
]
