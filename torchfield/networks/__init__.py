"""Communication networks of a robot swarm (SPEC §1).

A :class:`Network` is a small immutable value: the number of robots ``n``, an
undirected weighted edge list, robot ``positions`` (on the unit square for the generated
families, in the caller's units for :func:`from_edges`), and, for
the lattice families, the analytic spectrum and the shape that lets the
propagators diagonalise the Laplacian with a DCT or an FFT (SPEC §4).

Constructors: :func:`chain`, :func:`grid`, :func:`ring`, :func:`torus`,
:func:`random_geometric`, :func:`from_edges`, :func:`from_networkx`, and the degree-matched
random graphs :func:`random_regular`, :func:`configuration_model`, :func:`watts_strogatz`.

The package's modules: :mod:`~torchfield.networks.network` (the :class:`Network` value),
:mod:`~torchfield.networks.geometry` (the lattices' edges, positions and spectra),
:mod:`~torchfield.networks.lattices`, :mod:`~torchfield.networks.proximity` (the proximity
rule, :func:`random_geometric`), :mod:`~torchfield.networks.custom` (:func:`from_edges`,
:func:`from_networkx`) and :mod:`~torchfield.networks.degree_matched`.
"""

from .custom import _edge_weight, _weight_message, from_edges, from_networkx  # noqa: F401
from .degree_matched import (  # noqa: F401
    _simple_from_stubs,
    configuration_model,
    random_regular,
    watts_strogatz,
)
from .geometry import (  # noqa: F401
    _F64,
    _LATTICE_EDGES,
    _LATTICE_POSITIONS,
    _canonical,
    _cycle_edges,
    _lattice_edges,
    _lattice_positions,
    _path_edges,
    _serpentine_positions,
    cycle_eigenvalues,
    path_eigenvalues,
)
from .lattices import chain, grid, ring, torus
from .network import (  # noqa: F401
    Network,
    _check_lattice,
    _positive_int,
    sensor_count,
    to_csr,
)
from .proximity import RADIUS_RTOL, _proximity_edges, random_geometric, within_radius  # noqa: F401

__all__ = [
    "Network",
    "chain",
    "configuration_model",
    "cycle_eigenvalues",
    "from_edges",
    "from_networkx",
    "grid",
    "path_eigenvalues",
    "random_geometric",
    "random_regular",
    "ring",
    "torus",
    "watts_strogatz",
]

# doctest looks for examples only in what a module defines itself: listed here, the public
# names defined in the submodules have their examples run with this module's.
__test__ = {name: globals()[name] for name in __all__}
