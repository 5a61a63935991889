"""The ``data`` keys of the app's config: a swarm's own log (SPEC §13), read and checked once
before any folder is made (the config's own check), and shared with the job that runs on it."""

from __future__ import annotations

from pathlib import Path

import torchfield as tf
from torchfield.errors import ConfigError

__all__ = ["PICKS", "check_data_conf", "read_log"]

PICKS = ("first", "random")
_LAST: dict = {}  # the last log read: (its files' stats) -> SwarmLog; a check and its job share it


def read_log(path) -> tf.SwarmLog:
    """``tf.read_swarm(path)``, read once per process while its files are unchanged (the config
    check before any folder is made reads and checks it; the job then uses the same log)."""
    p = Path(str(path)).expanduser().resolve()
    files = sorted(p.iterdir()) if p.is_dir() else [p]
    key = (str(p), tuple((f.name, f.stat().st_mtime_ns, f.stat().st_size) for f in files if f.is_file()))
    if _LAST.get("key") != key:
        _LAST.clear()
        _LAST.update(key=key, log=tf.read_swarm(p))
    return _LAST["log"]


def check_data_conf(conf) -> None:
    """The ``data`` keys, checked before any folder is made (raises ConfigError)."""
    if conf.data is None:
        if conf.data_read is not None:
            raise ConfigError(f"data_read={conf.data_read}: needs data=PATH (a swarm log)")
        return
    p = Path(str(conf.data)).expanduser()
    if not p.exists():
        raise ConfigError(f"data={conf.data}: no swarm log there (a folder with robots.csv, "
                          "links.csv, samples.csv, or a .nc file; docs/your_data.md)")
    if conf.mode.name != "reconstruct":
        raise ConfigError(f"data={conf.data} with mode={conf.mode.name}: a log runs the "
                          "reconstruct job")
    if conf.data_read is not None and not (isinstance(conf.data_read, int) and conf.data_read >= 1):
        raise ConfigError(f"data_read={conf.data_read}: must be an integer >= 1 (robots to read)")
    if conf.data_pick not in PICKS:
        raise ConfigError(f"data_pick={conf.data_pick}: must be one of {', '.join(PICKS)}")
    try:  # the log itself, before anything is written: one line naming file, row and column
        swarm = read_log(p)
    except tf.SwarmLogError as e:
        raise ConfigError(f"data={conf.data}: {e}") from None
    if conf.data_read is not None and conf.data_read > swarm.k:
        raise ConfigError(f"data_read={conf.data_read}: the log reads only {swarm.k} robots")
