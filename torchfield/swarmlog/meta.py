"""``swarm.json`` (and the NetCDF file's global attributes of the same names): the log's
quantity, units, position units, nominal rate and provenance, checked."""

from __future__ import annotations

import difflib

from . import units as units_mod
from .validate import SwarmLogError, rate

__all__ = ["META_KEYS", "parse_meta"]

#: The keys of ``swarm.json`` (and of the NetCDF file's global attributes of the same names).
META_KEYS = ("quantity", "units", "position_units", "rate", "provenance", "time_units",
             "weight_units", "meta")


def parse_meta(d: dict, where: str, degrees: bool | None) -> dict:
    """``swarm.json``'s content, checked: quantity, units, position units, nominal rate (Hz or
    None), provenance, extra ``meta``. ``degrees``: what the position columns say."""
    if not isinstance(d, dict):
        raise SwarmLogError(f"{where}: expected a JSON object with the keys {', '.join(META_KEYS)}")
    for key in d:
        if key not in META_KEYS:
            close = difflib.get_close_matches(str(key), META_KEYS, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise SwarmLogError(f"{where}: unknown key {key!r} (the keys are "
                                f"{', '.join(META_KEYS)}){hint}")
    out = {"quantity": str(d.get("quantity") or "value"), "units": str(d.get("units") or ""),
           "provenance": str(d.get("provenance") or ""),
           "rate": rate(f"{where}, key 'rate'", d.get("rate")),
           "meta": d.get("meta") or {}}
    if not isinstance(out["meta"], dict):
        raise SwarmLogError(f"{where}, key 'meta': expected a JSON object, got {out['meta']!r}")
    units_mod.time_units(d.get("time_units", "s"), f"{where}, key 'time_units'")
    units_mod.rate_units(d.get("weight_units", "1/s"), f"{where}, key 'weight_units'")
    pu = d.get("position_units")
    if pu is None:
        out["position_units"] = None if degrees is None else ("degrees" if degrees else "m")
    else:
        out["position_units"] = units_mod.position_units(pu, f"{where}, key 'position_units'")
        if degrees is not None and (out["position_units"] == "degrees") != degrees:
            cols = "lat, lon" if degrees else "x, y"
            raise SwarmLogError(f"{where}, key 'position_units': {pu!r} does not match the "
                                f"position columns {cols} of robots.csv")
    return out
