"""``torchfield`` / ``python -m torchfield``: one configured job, or a sweep with ``-m``.

    python -m torchfield                                   # the default: paper's grid case
    python -m torchfield network=chain sensors.ratio=0.5
    python -m torchfield -m network=chain,grid sensors.ratio=0.1,0.2,0.3,0.5 network.n=100,400,2500
    python -m torchfield experiment=paper_chain
    python -m torchfield mode=observability observability.n=10000

Where the configs come from: ``$TORCHFIELD_CONFIG_DIR`` if set, else the repository's
``conf/`` (a clone or an editable install, as the README installs it), else a
``torchfield/conf/`` copy beside the package if someone placed one there. A plain wheel does
not ship ``conf/``: point ``TORCHFIELD_CONFIG_DIR`` at a checkout's ``conf/``. Add your own
groups with Hydra's ``--config-dir``.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from .config import ConfigError, register, to_config
from .run import run_job, write_failure

__all__ = ["config_dir", "main"]

log = logging.getLogger("torchfield.app")


def config_dir() -> Path:
    """The folder holding ``config.yaml`` (see the module docstring for the search order)."""
    env = os.environ.get("TORCHFIELD_CONFIG_DIR")
    if env:
        return Path(env).expanduser().resolve()
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / "conf", here.parents[1] / "conf"]  # repo conf/, packaged copy
    for c in candidates:
        if (c / "config.yaml").is_file():
            return c
    return candidates[0]


register()  # the schema must be in the ConfigStore before Hydra composes


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="config")
def _app(cfg: DictConfig):
    hc = HydraConfig.get()
    outdir = Path(hc.runtime.output_dir)
    single = hc.mode == RunMode.RUN
    try:
        conf = to_config(cfg)
        return run_job(conf, outdir)
    except (ValueError, RuntimeError, FloatingPointError) as e:
        # Config and library messages name the key or the value at fault: a single run shows
        # just that (the traceback is in error.json; run_job wrote it, or we do for a config
        # error, raised before run_job). In a sweep, raise so the launcher marks this job
        # failed and the others go on.
        if isinstance(e, ConfigError):
            write_failure(outdir, e)
        if single:
            log.error("%s", e)
            raise SystemExit(f"torchfield: {e}") from None
        raise


def main():
    """Console-script entry point (``torchfield``)."""
    conf = config_dir()
    if not (conf / "config.yaml").is_file():
        sys.exit(f"torchfield: no config.yaml in {conf}; set TORCHFIELD_CONFIG_DIR to the conf/ folder "
                 "of a torchfield checkout")
    _app()


if __name__ == "__main__":
    main()
