"""A swarm log as a folder of CSV files (SPEC §13), read and written by pandas.

``robots.csv``  ``robot,x,y`` (metres) or ``robot,lat,lon`` (degrees), optional ``accessible``
(0/1; without it the robots with samples are the accessible ones);
``links.csv``   ``a,b,weight`` (robot ids, a rate in 1/s), optional ``t_on,t_off`` (s; an
empty ``t_off`` is a link that stays on);
``samples.csv`` ``time,robot,value`` in long form (s since the robots sampled the field; a
sample not received is a row left out), optional ``window`` (SPEC §12);
``swarm.json``  (optional) ``quantity``, ``units``, ``position_units``, ``rate`` (nominal, Hz),
``provenance``, ``meta``.

Floats are written in Python's shortest round-trip form and read back with pandas'
``round_trip`` parser: a log written and read back holds the same bits.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io import atomic_write, read_text, write_text
from . import validate as V
from .meta import parse_meta
from .validate import SwarmLogError, Table

__all__ = ["parse_folder", "write_folder"]

FILES = ("robots.csv", "links.csv", "samples.csv")


def _pandas():
    try:
        import pandas as pd
    except ImportError as e:  # the ``data`` extra
        raise ImportError("reading a swarm log needs pandas: pip install torchfield[data]") from e
    return pd


def _round_trip() -> dict:
    # pandas 3 parses floats exactly by default (and deprecates the option); before, only the
    # ``round_trip`` parser is exact.
    import pandas as pd

    return {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}


def _read(path: Path, table: Table, str_cols=("robot", "a", "b")):
    pd = _pandas()
    _ROUND_TRIP = _round_trip()
    try:
        df = pd.read_csv(path, dtype={c: str for c in str_cols}, skipinitialspace=True,
                         keep_default_na=True, **_ROUND_TRIP)
    except pd.errors.EmptyDataError:
        table.fail("the file is empty (it needs a header line)")
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as e:
        table.fail(f"cannot be read as CSV: {str(e).splitlines()[0]}")
    df.columns = [str(c).strip() for c in df.columns]
    return df


def parse_folder(path) -> dict:
    """The log in folder ``path`` (module docstring); :class:`SwarmLogError` names the file, row
    and column of the first problem."""
    pd = _pandas()
    folder = Path(path)
    for name in FILES:
        if not (folder / name).is_file():
            present = ", ".join(sorted(p.name for p in folder.iterdir())) if folder.is_dir() else ""
            raise SwarmLogError(f"{folder / name}: missing (a swarm log folder holds robots.csv, "
                                f"links.csv, samples.csv and optionally swarm.json"
                                f"{'; found ' + present if present else ''})")
    # robots.csv
    rt = Table("robots.csv", csv=True)
    df = _read(folder / "robots.csv", rt)
    cols = set(df.columns)
    metres, degrees = bool(cols & {"x", "y"}), bool(cols & {"lat", "lon"})
    if metres and degrees:
        rt.fail("positions mix x/y (metres) with lat/lon (degrees): give x, y or lat, lon")
    pair = ("lat", "lon") if degrees else ("x", "y")
    V.check_columns(rt, df.columns, ("robot", *pair), ("accessible",))
    ids = V.robot_ids(rt, df["robot"].to_numpy(object))
    coords = np.stack([V.numeric(rt, c, df[c].to_numpy()) for c in pair], 1)
    flag = V.flags(rt, "accessible", V.numeric(rt, "accessible", df["accessible"].to_numpy())) \
        if "accessible" in cols else None
    index = pd.Index(ids.astype(str))
    # swarm.json
    meta_path = folder / "swarm.json"
    raw_meta = {}
    if meta_path.exists():
        try:
            raw_meta = json.loads(read_text(meta_path, "swarm.json"))
        except json.JSONDecodeError as e:
            raise SwarmLogError(f"swarm.json line {e.lineno}, column {e.colno}: not JSON ({e.msg})") from None
    meta = parse_meta(raw_meta, "swarm.json", degrees)
    # links.csv
    lt = Table("links.csv", csv=True)
    df = _read(folder / "links.csv", lt)
    V.check_columns(lt, df.columns, ("a", "b", "weight"), ("t_on", "t_off"))
    a = V.lookup(lt, "a", df["a"].to_numpy(object), index)
    b = V.lookup(lt, "b", df["b"].to_numpy(object), index)
    weight = V.numeric(lt, "weight", df["weight"].to_numpy())
    t_on = V.numeric(lt, "t_on", df["t_on"].to_numpy(), allow_missing=True) if "t_on" in df else None
    if t_on is not None:
        t_on = np.where(np.isnan(t_on), 0.0, t_on)  # an empty t_on: on from the start
    t_off = V.numeric(lt, "t_off", df["t_off"].to_numpy(), allow_missing=True) if "t_off" in df else None
    if t_off is not None:
        t_off = np.where(np.isnan(t_off), np.inf, t_off)  # an empty t_off: stays on
    # samples.csv
    st = Table("samples.csv", csv=True)
    df = _read(folder / "samples.csv", st)
    V.check_columns(st, df.columns, ("time", "robot", "value"), ("window",))
    robot = V.lookup(st, "robot", df["robot"].to_numpy(object), index)
    time = V.numeric(st, "time", df["time"].to_numpy())
    value = V.numeric(st, "value", df["value"].to_numpy())
    window = V.integers(st, "window", V.numeric(st, "window", df["window"].to_numpy()), "window") \
        if "window" in df else None
    return dict(robots_t=rt, ids=ids, coords=coords, degrees=degrees, flag=flag, links_t=lt,
                    a=a, b=b, weight=weight, t_on=t_on, t_off=t_off, samples_t=st, s_robot=robot,
                    s_time=time, s_value=value, s_window=window, meta=meta, source=str(folder))


def _csv(path: Path, frame) -> None:
    # Python's repr of a float is its shortest round-trip form; pandas writes float64 that way.
    atomic_write(path, lambda f: f.write(frame.to_csv(index=False, lineterminator="\n").encode()))


def write_folder(log, path) -> Path:
    """Write ``log`` (a :class:`~torchfield.SwarmLog`, not imported here: the log imports its
    writers) as the folder ``path`` (created; its four files replaced atomically)."""
    pd = _pandas()
    folder = Path(path)
    ids = np.asarray(log.robots, dtype=object)
    pair = ("lat", "lon") if log.position_units == "degrees" else ("x", "y")
    flag = np.zeros(log.n, dtype=np.int8)
    flag[log.accessible] = 1
    robots = pd.DataFrame({"robot": ids, pair[0]: log.coords[:, 0], pair[1]: log.coords[:, 1],
                           "accessible": flag})
    links = pd.DataFrame({"a": ids[log.links[:, 0]], "b": ids[log.links[:, 1]], "weight": log.weights})
    if log.t_on is not None:
        links["t_on"] = log.t_on
    if log.t_off is not None:
        links["t_off"] = np.where(np.isinf(log.t_off), np.nan, log.t_off)  # empty: stays on
    samples = pd.DataFrame({"time": log.sample_time, "robot": ids[log.sample_robot],
                            "value": log.sample_value})
    if log.sample_window is not None:
        samples["window"] = log.sample_window
    folder.mkdir(parents=True, exist_ok=True)
    _csv(folder / "robots.csv", robots)
    _csv(folder / "links.csv", links)
    _csv(folder / "samples.csv", samples)
    write_text(folder / "swarm.json", json.dumps(log.meta_dict(), indent=2) + "\n")
    return folder
