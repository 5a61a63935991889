"""The documentation: docstring examples run, every page and public name is on the site,
and (slow) the site builds with warnings as errors."""

import doctest
import importlib
import importlib.util
import os
import re
import sys
from pathlib import Path

import pytest
from conftest import python_m, run_in_process

import torchfield as tf

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
# Modules whose docstrings carry runnable examples.
DOCTESTED = ["torchfield.dct", "torchfield.fields", "torchfield.observability",
             "torchfield.ocean", "torchfield.export", "torchfield.solvers", "torchfield.noise",
             "torchfield.posterior", "torchfield.observer", "torchfield.networks",
             "torchfield.normal", "torchfield.propagators", "torchfield.errors",
             "torchfield.placement._core", "torchfield.schedule", "torchfield.sampling",
             "torchfield.motion"]
# Examples that need an optional package: skipped (the rest of the module still runs) without it.
OPTIONAL = {"torchfield.networks.from_networkx": "networkx"}


@pytest.mark.parametrize("name", DOCTESTED)
def test_docstring_examples(name):
    if name == "torchfield.export":
        pytest.importorskip("xarray")
    module = importlib.import_module(name)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in doctest.DocTestFinder().find(module):
        needs = OPTIONAL.get(test.name)
        if needs is None or importlib.util.find_spec(needs) is not None:
            runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0
    assert result.attempted > 0, f"{name} has no examples"


def test_every_page_is_in_the_table_of_contents():
    index = (DOCS / "index.md").read_text()
    listed = set(re.findall(r"^([\w/]+)$", index, re.MULTILINE))
    pages = {p.stem for p in DOCS.glob("*.md")} - {"index"}
    assert pages <= listed, f"pages missing from docs/index.md: {sorted(pages - listed)}"


def test_every_public_name_has_a_docstring_and_a_reference_entry():
    sys.path.insert(0, str(DOCS))
    try:
        conf = importlib.import_module("conf")
    finally:
        sys.path.remove(str(DOCS))
    page = conf._api_page()
    entries = set(re.findall(r"^   (\w+)$", page, re.MULTILINE))
    assert set(tf.__all__) <= entries
    undocumented = [n for n in tf.__all__ if callable(getattr(tf, n))
                    and not (getattr(tf, n).__doc__ or "").strip()]
    assert not undocumented, f"public names without a docstring: {undocumented}"


@pytest.mark.slow  # ~30-60 s on 2 cores: the API reference and the pages, gallery not run
def test_site_builds_without_warnings(tmp_path, capfd):
    pytest.importorskip("sphinx")
    pytest.importorskip("sphinx_gallery")
    pytest.importorskip("pydata_sphinx_theme")
    pytest.importorskip("myst_parser")
    # `python -m sphinx ...`, run in this process (conftest's run_in_process: the same
    # environment, exit status and output, without a new interpreter importing torch)
    proc = run_in_process(
        capfd, python_m("sphinx"),
        ["sphinx", "-E", "-W", "--keep-going", "-q", "-b", "html", str(DOCS), str(tmp_path / "html")],
        cwd=ROOT, env={**os.environ, "TORCHFIELD_DOCS_GALLERY": "0"})
    assert proc.returncode == 0, proc.stderr[-5000:]
    assert (tmp_path / "html" / "api" / "index.html").is_file()
