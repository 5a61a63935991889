"""Reading a job's records (``run.json``, ``metrics.json``, ``.hydra/*.yaml``): regular files of
bounded size only (:func:`torchfield.io.read_text`), with what is wrong in words."""

from __future__ import annotations

import json
from pathlib import Path

from torchfield.io import read_text

__all__ = ["read_json_object", "read_yaml"]


def _what(path: Path) -> str:
    """``metrics.json`` or ``.hydra/overrides.yaml``: a file's name as the messages give it."""
    return f"{path.parent.name}/{path.name}" if path.parent.name.startswith(".") else path.name


def _unreadable(path: Path, e: BaseException) -> str:
    """What is wrong with a file that was not read: torchfield.io's reason (a FIFO, a device,
    a link loop, too large, not text), or the error of the read itself."""
    if isinstance(e, ValueError):
        return str(e).replace(f" {path}", "") + " (not read)"
    return f"{_what(path)} cannot be read ({type(e).__name__}: {e.strerror or e})"


def read_yaml(path) -> tuple[object, str]:
    """``(object, "")`` or ``(None, what is wrong)`` for a YAML file (regular files only)."""
    import yaml

    path = Path(path)
    try:
        text = read_text(path, _what(path))
    except FileNotFoundError:
        return None, f"{_what(path)} is missing"
    except (OSError, ValueError) as e:
        return None, _unreadable(path, e)
    try:
        return yaml.safe_load(text), ""
    except yaml.YAMLError as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        return None, f"{_what(path)} is not valid YAML ({msg})"


def read_json_object(path: Path) -> tuple[dict | None, str]:
    """``(object, "")`` or ``(None, what is wrong)`` for a JSON file that should hold an object."""
    path = Path(path)
    try:
        text = read_text(path, path.name)
    except FileNotFoundError:
        return None, f"{path.name} is missing"
    except (OSError, ValueError) as e:  # a FIFO, a device, a link loop, too large, not text
        return None, _unreadable(path, e)
    try:
        obj = json.loads(text)
    except ValueError as e:
        return None, (f"{Path(path).name} is not valid JSON ({e}; {len(text)} bytes: truncated or "
                      "overwritten?)")
    if not isinstance(obj, dict):
        return None, f"{Path(path).name} holds a JSON {type(obj).__name__}, not an object"
    return obj, ""
