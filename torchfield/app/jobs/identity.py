"""A job's identity: its run id, its overrides (normalised, comparable between runs) and the
hash of its composed config, as :class:`JobIdentity`."""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from torchfield.io import read_text

__all__ = ["IDENTITY_IGNORED", "SWEEP_RECORD", "JobIdentity", "config_hash", "config_hash_of_file",
           "new_run_id", "normalise_overrides", "same_overrides", "semantic_overrides"]

#: Override keys that do not change a job's result, left out of its identity.
IDENTITY_IGNORED = ("resume",)
#: What a sweep launch expects of each job (overrides, config hash), in the sweep folder.
SWEEP_RECORD = "torchfield_sweep.json"


def new_run_id() -> str:
    """Unique across processes and machines: local time to the microsecond, pid, 8 random hex."""
    now = time.time()
    stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(now)) + f".{int(now % 1 * 1e6):06d}"
    return f"{stamp}-{os.getpid()}-{secrets.token_hex(4)}"


def _override_key(item: str) -> str:
    return str(item).partition("=")[0].strip().lstrip("+~")


def normalise_overrides(lines) -> list[str]:
    """The overrides that define a job, comparable between runs: stripped, sorted, without the
    keys of :data:`IDENTITY_IGNORED`. Raises ``TypeError`` for anything but a list of strings."""
    if lines is None:
        return []
    if not isinstance(lines, (list, tuple)) or not all(isinstance(x, str) for x in lines):
        raise TypeError(f"expected a list of 'key=value' strings, got {type(lines).__name__}: "
                        f"{str(lines)[:80]}")
    return sorted(x.strip() for x in lines if _override_key(x) not in IDENTITY_IGNORED)


def semantic_overrides(overrides: list[str]):
    """Overrides as sorted (key, parsed value) pairs: ``plot=false`` equals ``plot=False``
    (Hydra's sweeper writes the one, a command line the other)."""
    try:
        from hydra.core.override_parser.overrides_parser import OverridesParser

        parsed = OverridesParser.create().parse_overrides(list(overrides))
        return sorted((o.get_key_element(), repr(o.value())) for o in parsed)
    except Exception:  # noqa: BLE001 -- not parseable: compare the text
        return sorted(overrides)


def same_overrides(a: list[str], b: list[str]) -> bool:
    return a == b or semantic_overrides(a) == semantic_overrides(b)


def _canonical(container) -> str:
    if isinstance(container, dict):
        container = {k: v for k, v in container.items() if k not in ("hydra", *IDENTITY_IGNORED)}
    return json.dumps(container, sort_keys=True, default=str, separators=(",", ":"))


def config_hash(container: dict) -> str:
    """16 hex digits of SHA-256 over the job config (a plain dict, enums as names)."""
    return hashlib.sha256(_canonical(container).encode()).hexdigest()[:16]


def config_hash_of_file(path) -> str | None:
    """:func:`config_hash` of a saved ``.hydra/config.yaml`` (None if it cannot be read)."""
    try:
        from omegaconf import OmegaConf

        cfg = OmegaConf.create(read_text(path, Path(path).name))
        return config_hash(OmegaConf.to_container(cfg, resolve=True))
    except Exception:  # noqa: BLE001 -- unreadable or foreign: the caller reports "cannot check"
        return None


@dataclass
class JobIdentity:
    run_id: str
    overrides: list
    config_hash: str
    job_num: int | None = None
    sweep_token: str | None = None
    raw_overrides: list = field(default_factory=list)  # as Hydra wrote them, for a restore

    def record(self) -> dict:
        """The identity fields of metrics.json / error.json."""
        d = asdict(self)
        d.pop("raw_overrides")
        return d

    @classmethod
    def create(cls, job_cfg_container: dict, raw_overrides=(), job_num=None) -> JobIdentity:
        raw = [str(x) for x in raw_overrides]
        return cls(new_run_id(), normalise_overrides(raw), config_hash(job_cfg_container),
                   job_num, os.environ.get("TORCHFIELD_SWEEP_TOKEN") or None, raw)
