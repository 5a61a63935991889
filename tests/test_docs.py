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
             "torchfield.normal", "torchfield.propagators.registry", "torchfield.errors",
             "torchfield.placement.api", "torchfield.placement.result", "torchfield.schedule",
             "torchfield.sampling", "torchfield.motion", "torchfield.tracking.api",
             "torchfield.tracking.export", "torchfield.tracking.online", "torchfield.swarmlog",
             "torchfield.threads"]
# Examples that need an optional package: skipped (the rest of the module still runs) without it.
OPTIONAL = {"torchfield.networks.from_networkx": "networkx"}


@pytest.mark.parametrize("name", DOCTESTED)
def test_docstring_examples(name):
    if name in ("torchfield.export", "torchfield.tracking.export", "torchfield.swarmlog"):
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


def _undefined_names(page: Path) -> list[tuple[int, list[str]]]:
    """Names that a ```python block of ``page`` reads but neither it nor an earlier block of
    the page defines (assignment, import, def, loop or comprehension variable, argument)."""
    import ast
    import builtins

    defined = set(dir(builtins))
    out = []
    for i, block in enumerate(re.findall(r"^```python\n(.*?)^```", page.read_text(), re.M | re.S)):
        tree = ast.parse(block)
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and not isinstance(node.ctx, ast.Load):
                defined.add(node.id)
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                defined.update((a.asname or a.name).split(".")[0] for a in node.names)
            elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                defined.add(node.name)
            elif isinstance(node, ast.arg):
                defined.add(node.arg)
        loads = {n.id for n in ast.walk(tree)
                 if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
        if loads - defined:
            out.append((i, sorted(loads - defined)))
    return out


@pytest.mark.parametrize("page", ["placement.md", "real_swarms.md", "structure.md"])
def test_code_blocks_use_only_names_they_define(page):
    assert _undefined_names(DOCS / page) == []


def test_the_constraints_example_of_placement_md_runs():
    """The constraints line of docs/placement.md with the names it defines, as written."""
    page = (DOCS / "placement.md").read_text()
    block = re.findall(r"^```python\n(.*?)^```", page, re.M | re.S)[0]
    lines = block.splitlines()
    wanted = [ln for ln in lines if ln.startswith(("import", "from", "net =", "x, y =", "c =",
                                                    "west, east ="))]
    call = [ln for ln in lines if "min_distance=" in ln]
    assert len(call) == 1 and len(wanted) == 6
    scope: dict = {}
    exec("\n".join(wanted + ["p = " + call[0].split("#")[0]]), scope)  # noqa: S102 - our own docs
    p, c = scope["p"], scope["c"]
    assert len(p.accessible) == 30 and float(c[p.accessible].sum()) <= 45.0 + 1e-9
