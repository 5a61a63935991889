"""Every gallery script runs, at small sizes, and draws a figure: the gallery never rots.

The scripts run in this process (as the documentation build runs them), with the Agg backend
and ``TORCHFIELD_EXAMPLES_QUICK=1``. The longer ones are marked slow.
"""

import runpy
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCRIPTS = sorted(EXAMPLES.glob("plot_*.py"))
# More than a few seconds on 2 CPU cores, even at the quick sizes.
SLOW = {"plot_08_hydra_sweep.py"}  # starts the app in a subprocess
NEEDS = {"plot_07_netcdf.py": "xarray"}


def test_gallery_has_scripts():
    assert len(SCRIPTS) >= 8
    assert (EXAMPLES / "README.txt").is_file()  # sphinx-gallery's header of the gallery


@pytest.mark.parametrize("script", [
    pytest.param(p, id=p.name, marks=[pytest.mark.slow] if p.name in SLOW else [])
    for p in SCRIPTS])
def test_example_runs(script, monkeypatch, tmp_path):
    if script.name in NEEDS:
        pytest.importorskip(NEEDS[script.name])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setenv("TORCHFIELD_EXAMPLES_QUICK", "1")
    monkeypatch.setenv("TORCHFIELD_PROGRESS", "0")
    monkeypatch.chdir(tmp_path)  # nothing is written beside the scripts
    text = script.read_text()
    assert len(text.splitlines()) <= 60, f"{script.name} is longer than 60 lines"
    assert text.startswith('"""'), "sphinx-gallery needs the title docstring first"
    plt.close("all")
    try:
        runpy.run_path(str(script), run_name="__main__")
        assert plt.get_fignums(), f"{script.name} drew no figure"
    finally:
        plt.close("all")
