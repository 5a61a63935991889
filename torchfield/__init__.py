"""torchfield: scalar field estimation by networked robot swarms, in PyTorch.

Reconstruct the initial values of N robots that average with their neighbours
(``dX/dt = -L X``) from the time series of k accessible robots, and analyse why the
communication topology matters. Conventions: ``SPEC.md`` (shipped as ``docs/SPEC.md``).
"""

from .dct import dct, idct
from .fields import gaussian_field
from .networks import (
    Network,
    chain,
    from_edges,
    from_networkx,
    grid,
    random_geometric,
    ring,
    sensor_count,
    torus,
)
from .observer import Observer
from .propagators import PROPAGATORS, make_propagator
from .solvers import SOLVERS, DivergenceError, Reconstruction, reconstruct

__version__ = "0.1.0"

__all__ = [
    "Network", "chain", "grid", "ring", "torus", "random_geometric", "from_edges", "from_networkx",
    "sensor_count", "Observer", "PROPAGATORS", "make_propagator", "SOLVERS", "reconstruct",
    "Reconstruction", "DivergenceError", "gaussian_field", "dct", "idct",
]
