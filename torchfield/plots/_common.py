"""What every figure module shares: the non-interactive Agg backend, inputs as numpy arrays,
colormaps, and writing a figure as a PNG atomically (:func:`torchfield.io.atomic_write`)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt
import numpy as np

from ..io import atomic_write

__all__ = ["field_colormap"]

#: Steps MaxNLocator may use between ticks and levels: 1, 2, 2.5, 5 times a power of ten.
_NICE_STEPS = [1, 2, 2.5, 5, 10]


def field_colormap(units: str | None = None):
    """cmocean's ``haline`` for salinity where installed, else the perceptual ``viridis``."""
    if units and "psu" in units:
        try:
            import cmocean

            return cmocean.cm.haline
        except ImportError:
            pass
    return "viridis"


def _np(a):
    return a.detach().cpu().numpy() if hasattr(a, "detach") else np.asarray(a)


def _cmap(cmap):
    cm = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap
    return cm.with_extremes(bad="0.8")


def _save(fig, path) -> Path:
    """Write atomically: a crash never leaves a half-written PNG under the final name."""
    path = Path(path)
    try:
        return atomic_write(path, lambda f: fig.savefig(f, dpi=110, format=path.suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)
