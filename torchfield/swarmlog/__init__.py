"""Your own swarm's data (SPEC §13): a log on disk (a folder of CSV files or one CF-1.8
timeSeries NetCDF file) and in memory (:class:`SwarmLog`), read by :func:`read_swarm`.

>>> import torchfield as tf
>>> log = tf.read_swarm(tf.swarmlog.EXAMPLE)            # the shipped synthetic log
>>> log.n, log.k, log.units
(60, 8, 'degC')
>>> rec = tf.reconstruct(log.observer(), log.y, lam=1e-3)
>>> rec.x0.shape
torch.Size([60])
"""

from __future__ import annotations

from pathlib import Path

from ..errors import SwarmLogError
from .csvio import parse_folder
from .log import SwarmLog, assemble
from .netcdfio import parse_netcdf

__all__ = ["EXAMPLE", "SwarmLog", "SwarmLogError", "read_swarm"]

#: The synthetic example log shipped with the package (``scripts/make_example_swarm.py``).
EXAMPLE = Path(__file__).resolve().parents[1] / "data" / "example_swarm"


def read_swarm(path) -> SwarmLog:
    """A swarm log from ``path``: a folder (``robots.csv``, ``links.csv``, ``samples.csv``,
    optional ``swarm.json``; :mod:`torchfield.swarmlog.csvio`) or a ``.nc`` file (CF-1.8
    timeSeries; :mod:`torchfield.swarmlog.netcdfio`).

    Raises
    ------
    FileNotFoundError
        If nothing is at ``path``.
    SwarmLogError (a ValueError)
        One line naming the file, the row and the column of the first problem, raised before
        anything is built.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no swarm log there (a folder of CSV files or a .nc file)")
    if p.is_dir():
        return assemble(**parse_folder(p))
    if p.suffix.lower() not in (".nc", ".nc4", ".cdf"):
        raise SwarmLogError(f"{p}: a swarm log is a folder (robots.csv, links.csv, samples.csv, "
                            "swarm.json) or a NetCDF file (.nc); give the folder of a CSV file")
    return assemble(**parse_netcdf(p))
