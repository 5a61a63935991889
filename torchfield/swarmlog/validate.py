"""Checks of a swarm log's tables: each problem is one line naming the file, the row and the
column, raised before anything is built, allocated or written (SPEC §13).

A :class:`Table` is one of the log's tables (``robots.csv``, ``links.csv``, ``samples.csv``,
or the same columns of a NetCDF file or of arrays in memory) with a way to name its rows:
``line 7`` in a CSV file (the header is line 1), ``entry 5`` elsewhere.
"""

from __future__ import annotations

import difflib
import math

import numpy as np

from ..errors import SwarmLogError

__all__ = ["SwarmLogError", "Table", "check_columns"]


class Table:
    """Where the values of one table came from, to name a bad row: ``name`` (``"links.csv"``,
    ``"swarm.nc variable link_weight"``, ``"links"``) and ``first`` (the label of row 0: 2 in
    a CSV file with its header on line 1; 0 elsewhere)."""

    def __init__(self, name: str, csv: bool = False, columns: dict | None = None):
        self.name, self.csv = name, csv
        self.columns = columns or {}  # column -> its name in the source (NetCDF variables)

    def row(self, row: int) -> str:
        return f"line {int(row) + 2}" if self.csv else f"entry {int(row)}"

    def at(self, row: int | None = None, column: str | None = None) -> str:
        where = self.name if row is None else f"{self.name} {self.row(row)}"
        if column is not None:
            where += f", column {self.columns.get(column, column)!r}"
        return where

    def fail(self, msg: str, row: int | None = None, column: str | None = None):
        raise SwarmLogError(f"{self.at(row, column)}: {msg}")


def check_columns(table: Table, found, required, optional=()) -> None:
    """Every required column present, no unknown one (a misspelt optional column would else be
    ignored silently); a close match is suggested."""
    found = [str(c) for c in found]
    known = list(required) + list(optional)
    for c in found:
        if c not in known:
            close = difflib.get_close_matches(c, known, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            table.fail(f"unknown column {c!r} (the columns are {', '.join(known)}){hint}")
    for c in required:
        if c not in found:
            close = difflib.get_close_matches(c, found, n=1, cutoff=0.6)
            hint = f" ({close[0]!r} looks misspelt)" if close else ""
            table.fail(f"missing column {c!r}{hint}; found {', '.join(found) or 'none'}; "
                       f"the columns are {', '.join(known)}")
    dup = sorted({c for c in found if found.count(c) > 1})
    if dup:
        table.fail(f"column {dup[0]!r} appears more than once")


def numeric(table: Table, column: str, raw, allow_missing: bool = False) -> np.ndarray:
    """A column as float64; a cell that is not a number is named. Missing cells are NaN (an
    error unless ``allow_missing``)."""
    a = np.asarray(raw)
    if a.dtype.kind in "iub":
        return a.astype(np.float64)
    if a.dtype.kind == "f":
        out = a.astype(np.float64, copy=False)
    else:
        import pandas as pd

        out = pd.to_numeric(pd.Series(a, dtype=object), errors="coerce").to_numpy(np.float64)
        given = ~pd.isna(pd.Series(a, dtype=object)).to_numpy()
        bad = np.flatnonzero(given & np.isnan(out))
        if bad.size:
            table.fail(f"{a[bad[0]]!r} is not a number", bad[0], column)
    if not allow_missing:
        nan = np.flatnonzero(np.isnan(out))
        if nan.size:
            table.fail(f"missing or NaN value (every cell of {column!r} needs a number; a sample "
                       "not received is a row left out)" if column == "value" else
                       f"missing or NaN value (every cell of {column!r} needs a number)",
                       nan[0], column)
    return out


def finite(table: Table, column: str, a: np.ndarray, what: str) -> None:
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        table.fail(f"{what} {a[bad[0]]} is not finite", bad[0], column)


def integers(table: Table, column: str, a: np.ndarray, what: str, minimum: int = 0) -> np.ndarray:
    bad = np.flatnonzero(~np.isfinite(a) | (a != np.round(a)) | (a < minimum))
    if bad.size:
        table.fail(f"{what} {a[bad[0]]!r} is not an integer >= {minimum}", bad[0], column)
    return a.astype(np.int64)


def robot_ids(table: Table, raw) -> np.ndarray:
    """Robot ids as strings (``"007"`` stays itself), non-empty and unique."""
    ids = np.asarray([str(v).strip() for v in np.asarray(raw, dtype=object)], dtype=object)
    empty = np.flatnonzero((ids == "") | (ids == "nan") | (ids == "None"))
    if empty.size:
        table.fail("empty robot id", empty[0], "robot")
    if ids.size == 0:
        table.fail("no robots: the table has a header but no rows")
    _, first, counts = np.unique(ids.astype(str), return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = ids[np.sort(first[counts > 1])[0]]
        rows = np.flatnonzero(ids == dup)
        table.fail(f"duplicate robot id {dup!r} (also on {table.row(rows[0])})",
                   rows[1], "robot")
    return ids


def lookup(table: Table, column: str, raw, index) -> np.ndarray:
    """Robot ids of a column -> robot indices (robots.csv order); an unknown id is named.
    ``index`` is a :class:`pandas.Index` of the robots' ids."""
    import pandas as pd

    ids = pd.Series(np.asarray(raw, dtype=object)).astype(str).str.strip()
    codes = index.get_indexer(ids)
    bad = np.flatnonzero(codes < 0)
    if bad.size:
        known = ", ".join(index[:5]) + (", ..." if len(index) > 5 else "")
        table.fail(f"unknown robot {ids.iloc[bad[0]]!r} (not in robots.csv: {known})", bad[0], column)
    return codes.astype(np.int64)


def positions(table: Table, cols: tuple[str, str], a: np.ndarray, b: np.ndarray, degrees: bool):
    finite(table, cols[0], a, cols[0])
    finite(table, cols[1], b, cols[1])
    if degrees:
        bad = np.flatnonzero(np.abs(a) > 90)
        if bad.size:
            table.fail(f"latitude {a[bad[0]]:g} is outside [-90, 90] degrees", bad[0], "lat")
        bad = np.flatnonzero(np.abs(b) > 360)
        if bad.size:
            table.fail(f"longitude {b[bad[0]]:g} is outside [-360, 360] degrees", bad[0], "lon")


def flags(table: Table, column: str, a: np.ndarray) -> np.ndarray:
    bad = np.flatnonzero(~np.isin(a, (0.0, 1.0)))
    if bad.size:
        table.fail(f"{float(a[bad[0]]):g} is not 0 or 1", bad[0], column)
    return a.astype(bool)


def links(table: Table, a, b, weight, t_on, t_off) -> None:
    """Link endpoints differ, weights are finite rates > 0, intervals ``0 <= t_on < t_off``, and
    a pair linked twice is linked on disjoint intervals only."""
    if a.size == 0:
        table.fail("no links: the robots must exchange values for the field to be reconstructed")
    self_loop = np.flatnonzero(a == b)
    if self_loop.size:
        table.fail("a link from a robot to itself", self_loop[0], "b")
    finite(table, "weight", weight, "weight")
    bad = np.flatnonzero(weight <= 0)
    if bad.size:
        sign = "negative" if weight[bad[0]] < 0 else "zero"
        table.fail(f"weight {weight[bad[0]]:g} is {sign}: a link weight is a rate in 1/s, > 0 "
                   "(leave an absent link out)", bad[0], "weight")
    if t_on is not None:
        bad = np.flatnonzero(~np.isfinite(t_on) | (t_on < 0))
        if bad.size:
            table.fail(f"t_on {t_on[bad[0]]:g} must be a finite time >= 0 s", bad[0], "t_on")
    if t_off is not None:
        on = np.zeros_like(t_off) if t_on is None else t_on
        bad = np.flatnonzero(np.isnan(t_off) | ~(t_off > on))
        if bad.size:
            table.fail(f"t_off {t_off[bad[0]]:g} must be later than t_on {on[bad[0]]:g} s",
                       bad[0], "t_off")
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (int(max(a.max(), b.max())) + 1) + hi
    order = np.argsort(key, kind="stable")
    same = np.flatnonzero(key[order][1:] == key[order][:-1])
    if same.size == 0:
        return
    if t_on is None and t_off is None:
        i, j = order[same[0]], order[same[0] + 1]
        table.fail(f"duplicate link (also on {table.row(i)}): give each pair once, "
                   "or t_on/t_off for a link that comes and goes", j, "b")
    on = np.zeros(a.size) if t_on is None else t_on
    off = np.full(a.size, np.inf) if t_off is None else t_off
    # within one pair, sorted by t_on: each interval must end before the next starts
    order = np.lexsort((on, key))
    k2, o2, f2 = key[order], on[order], off[order]
    clash = np.flatnonzero((k2[1:] == k2[:-1]) & (o2[1:] < f2[:-1]))
    if clash.size:
        i, j = order[clash[0]], order[clash[0] + 1]
        table.fail(f"the same pair is linked on overlapping intervals (also on "
                   f"{table.row(i)})", j, "t_on")


def samples(table: Table, robot: np.ndarray, time: np.ndarray, value: np.ndarray,
            window: np.ndarray | None) -> np.ndarray:
    """Times finite and >= 0, values finite, each robot's times strictly increasing (within a
    window). Returns the stable order that groups the rows by robot (then window)."""
    bad = np.flatnonzero(~np.isfinite(time))
    if bad.size:
        table.fail(f"time {time[bad[0]]} is not finite", bad[0], "time")
    bad = np.flatnonzero(time < 0)
    if bad.size:
        table.fail(f"time {time[bad[0]]:g} s is before 0 (times are seconds after the robots "
                   "sampled the field)", bad[0], "time")
    finite(table, "value", value, "value")
    w = np.zeros_like(robot) if window is None else window
    order = np.lexsort((w, robot))  # stable: the file's order within (robot, window)
    r, ww, t = robot[order], w[order], time[order]
    same = (r[1:] == r[:-1]) & (ww[1:] == ww[:-1])
    bad = np.flatnonzero(same & ~(t[1:] > t[:-1]))
    if bad.size:
        i, j = order[bad[0]], order[bad[0] + 1]
        what = "repeats" if t[bad[0] + 1] == t[bad[0]] else "comes before"
        table.fail(f"time {time[j]:g} s {what} the robot's previous sample at {time[i]:g} s "
                   f"({table.row(i)}): each robot's times must be sorted and "
                   "distinct", j, "time")
    return order


def accessible_read(robots: Table, samples_t: Table, flag: np.ndarray | None, read: np.ndarray,
                    ids: np.ndarray) -> np.ndarray:
    """The accessible robots: those flagged (each with a sample), or those with samples."""
    if flag is None:
        if not read.any():
            samples_t.fail("no samples: no robot was read")
        return read
    missing = np.flatnonzero(flag & ~read)
    if missing.size:
        robots.fail(f"robot {ids[missing[0]]!r} is accessible but has no sample in "
                    f"{samples_t.name.split(' ')[0]}", missing[0], "accessible")
    extra = np.flatnonzero(read & ~flag)
    if extra.size:
        robots.fail(f"robot {ids[extra[0]]!r} has samples but is marked accessible = 0",
                    extra[0], "accessible")
    if not flag.any():
        robots.fail("no robot is accessible")
    return flag


def rate(where: str, value) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not (math.isfinite(value) and value > 0):
        raise SwarmLogError(f"{where}: the nominal rate {value!r} must be a number > 0 (Hz) or null")
    return float(value)
