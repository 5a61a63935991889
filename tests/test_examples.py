"""Every gallery script runs, at small sizes, and draws a figure: the gallery never rots.

The scripts run in this process (as the documentation build runs them), with the Agg backend
and ``TORCHFIELD_EXAMPLES_QUICK=1``. The longer ones are marked slow. A script's
``python -m MODULE ...`` commands run in this process too (:func:`_python_m`).
"""

import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import python_m, run_in_process

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCRIPTS = sorted(EXAMPLES.glob("plot_*.py"))
# More than a few seconds on 2 CPU cores, even at the quick sizes.
SLOW = {"plot_08_hydra_sweep.py"}  # runs the app's sweep (four jobs) and torchfield-collect
NEEDS = {"plot_07_netcdf.py": "xarray", "plot_11_your_data.py": "xarray"}


def _python_m(capfd):
    """``subprocess.run`` for the scripts: ``[sys.executable, "-m", MODULE, *args]`` is run in
    this process as ``-m`` runs it (conftest's python_m and run_in_process: the same
    environment, exit status and output, no new interpreter importing torch), with ``check``,
    ``capture_output`` and ``text`` as subprocess.run has them; any other command is started."""
    real = subprocess.run

    def run(cmd, *a, check=False, capture_output=False, text=False, **kw):
        cmd = list(cmd)
        if a or len(cmd) < 3 or cmd[:2] != [sys.executable, "-m"] or not capture_output or not text \
                or set(kw) - {"cwd", "env"}:
            return real(cmd, *a, check=check, capture_output=capture_output, text=text, **kw)
        p = run_in_process(capfd, python_m(cmd[2]), [cmd[2], *cmd[3:]], cwd=kw.get("cwd"),
                           env=kw.get("env", dict(os.environ)))
        p.args = cmd
        if check:
            p.check_returncode()
        return p

    return run


def test_gallery_has_scripts():
    assert len(SCRIPTS) >= 8
    assert (EXAMPLES / "README.txt").is_file()  # sphinx-gallery's header of the gallery


@pytest.mark.parametrize("script", [
    pytest.param(p, id=p.name, marks=[pytest.mark.slow] if p.name in SLOW else [])
    for p in SCRIPTS])
def test_example_runs(script, monkeypatch, tmp_path, capfd):
    if script.name in NEEDS:
        pytest.importorskip(NEEDS[script.name])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setenv("TORCHFIELD_EXAMPLES_QUICK", "1")
    monkeypatch.setenv("TORCHFIELD_PROGRESS", "0")
    monkeypatch.chdir(tmp_path)  # nothing is written beside the scripts
    monkeypatch.setattr(subprocess, "run", _python_m(capfd))
    text = script.read_text()
    assert len(text.splitlines()) <= 60, f"{script.name} is longer than 60 lines"
    assert text.startswith('"""'), "sphinx-gallery needs the title docstring first"
    plt.close("all")
    try:
        runpy.run_path(str(script), run_name="__main__")
        assert plt.get_fignums(), f"{script.name} drew no figure"
    finally:
        plt.close("all")
