"""Sphinx configuration of the torchfield site.

Build (warnings are errors):

    python -m sphinx -W --keep-going -b html docs docs/_build/html

``TORCHFIELD_EXAMPLES_QUICK=1`` runs the gallery at small sizes (what CI does);
``TORCHFIELD_DOCS_GALLERY=0`` skips running it (the pages keep the scripts, without figures).
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("TORCHFIELD_PROGRESS", "0")

import torchfield

project = "torchfield"
author = "the torchfield authors"
copyright = "the torchfield authors, MIT licence"
release = torchfield.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "**/*.ipynb", "auto_examples/*.py", "auto_examples/*.zip",
                    "auto_examples/*.json", "auto_examples/*.md5"]
html_static_path = ["_static"]
html_css_files = ["torchfield.css"]

# ---------------------------------------------------------------- Markdown pages (MyST)
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
# A relative link to another page becomes a link within the site; a link to a page or file
# that does not exist fails the build (it is broken on GitHub too).
myst_url_schemes = ["http", "https", "mailto"]

# ---------------------------------------------------------------- API reference
autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_member_order = "bysource"
autoclass_content = "class"
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_preprocess_types = False
napoleon_use_param = True
napoleon_use_ivar = True
nitpicky = False


def _api_page() -> str:
    """docs/api/index.rst: every name of ``torchfield.__all__``, grouped by its module."""
    groups: dict[str, list[str]] = {}
    for name in sorted(torchfield.__all__, key=str.lower):
        obj = getattr(torchfield, name)
        mod = getattr(obj, "__module__", None) if callable(obj) else None
        mod = (mod or "torchfield").split(".")
        key = ".".join(mod[:2]) if mod[0] == "torchfield" and len(mod) > 1 else "torchfield"
        groups.setdefault(key, []).append(name)
    titles = {k: k.removeprefix("torchfield.").replace("_", " ").capitalize() for k in groups}
    titles["torchfield"] = "Registries and constants"
    lines = ["API reference", "=============", "",
             "Every public name of ``torchfield`` (``import torchfield as tf``), by the module",
             "that defines it. Shapes follow SPEC §1: ``N`` robots, ``k`` accessible robots,",
             "``M + 1`` samples, ``B`` fields in a batch, ``G`` topologies.", "",
             ".. currentmodule:: torchfield", ""]
    for key in sorted(groups, key=lambda k: (k == "torchfield", k)):
        lines += [titles[key], "-" * len(titles[key]), "", ".. autosummary::",
                  "   :toctree: generated", "   :nosignatures:", ""]
        lines += [f"   {n}" for n in groups[key]] + [""]
    return "\n".join(lines)


def _write_if_changed(path: Path, text: str) -> None:
    if not path.exists() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


_write_if_changed(HERE / "api" / "index.rst", _api_page())

# Registries and constants (dicts, tuples) have no docstring of their own: describe them.
_DATA_DOCS = {
    "FORMS": "The forms of ``G + lam I`` (:func:`torchfield.normal_equations`), by name.",
    "LAM_RULES": "The rules that choose lam from data (:func:`torchfield.choose_lam`).",
}


_LITERAL = re.compile(r"(``.+?``|:[a-z:]+:`[^`]+`|`[^`]+`_?)")
_EMPHASIS = re.compile(r"\*\*[^\s*](?:[^*]*?[^\s*])?\*\*|\*[^\s*](?:[^*]*?[^\s*])?\*(?![\w*])")


def _plain(segment: str) -> str:
    """Escape the asterisks and bars of plain text: ``(*lead, N)``, ``|x|``, ``**options``."""
    out, pos = [], 0
    for m in _EMPHASIS.finditer(segment):
        out.append(segment[pos:m.start()].replace("*", "\\*"))
        out.append(m.group(0))
        pos = m.end()
    out.append(segment[pos:].replace("*", "\\*"))
    return "".join(out).replace("|", "\\|")


def _sanitise(line: str) -> str:
    if line.lstrip().startswith(("..", ">>>", "...", "+", "|")):
        return line
    parts = _LITERAL.split(line)
    return "".join(p if i % 2 else _plain(p) for i, p in enumerate(parts))


def _docstring(app, what, name, obj, options, lines):
    short = name.rsplit(".", 1)[-1]
    if what == "data" and (short in _DATA_DOCS or "\n".join(lines).strip()
                           == (type(obj).__doc__ or "").strip()):
        # a registry or constant: its own description, not that of its type (dict, tuple)
        keys = ", ".join(f"``{k}``" for k in obj) if isinstance(obj, (dict, tuple, list)) else ""
        lines[:] = [_DATA_DOCS.get(short, f"The constant ``{short}``."), ""]
        if keys:
            lines += [f"Entries: {keys}."]
        return
    # The docstrings are written for ``help()`` as much as for the site: keep reStructuredText
    # from reading plain-text shapes such as ``(*lead, N)``, ``*batch`` or ``|x|`` as markup.
    literal = False
    for i, line in enumerate(lines):
        if line.rstrip().endswith("::") or line.lstrip().startswith(">>>"):
            literal = True
            continue
        if literal and line.strip() and not line.startswith((" ", "\t")):
            literal = False
        if not literal:
            lines[i] = _sanitise(line)


# ---------------------------------------------------------------- the gallery
QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
RUN_GALLERY = os.environ.get("TORCHFIELD_DOCS_GALLERY", "1") not in ("", "0")
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_" if RUN_GALLERY else r"^$",
    "plot_gallery": "True" if RUN_GALLERY else "False",
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "remove_config_comments": True,
    "image_scrapers": ("matplotlib",),
    "matplotlib_animations": False,
    "reset_modules": ("matplotlib",),
    "abort_on_example_error": True,
    "show_memory": False,
    "write_computation_times": False,
}

# ---------------------------------------------------------------- HTML
html_theme = "pydata_sphinx_theme"
html_title = f"torchfield {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_sidebars = {"**": ["sidebar-nav-bs"]}
html_show_sourcelink = False


_SECTIONS = ("Parameters", "Attributes", "Other Parameters")
_ENTRY = re.compile(r"^(\*{0,2}[A-Za-z_][\w, *]*?) : (.+)$")
_TYPE = re.compile(r"^[\w.\[\]|~]+(?: (?:or|of) [\w.\[\]|~]+)*$")


def _descriptions_as_such(app, what, name, obj, options, lines):
    """``name : a sentence`` entries (this project's style) -> ``name`` + the sentence below,
    so that napoleon does not print the sentence as the parameter's type."""
    section = None
    for i, line in enumerate(lines):
        if i + 1 < len(lines) and set(lines[i + 1].strip()) == {"-"} and line.strip():
            section = line.strip()
            continue
        if section not in _SECTIONS or line.startswith((" ", "\t")):
            continue
        m = _ENTRY.match(line)
        if m and not _TYPE.match(m.group(2).strip()):
            lines[i] = f"{m.group(1)}\n    {m.group(2)}"
    joined = "\n".join(lines).split("\n")
    lines[:] = _prose_sections(joined)


_PROSE_NAMES = {"Raises": "Errors", "Warns": "Warnings issued", "Returns": "Result",
                "Yields": "Yielded"}
napoleon_custom_sections = list(_PROSE_NAMES.values())
_EXCEPTION = re.compile(r"^(?::\w+:)?`?~?[A-Za-z_][\w.]*`?(?: : .*)?$")


def _prose_sections(lines: list[str]) -> list[str]:
    """A ``Raises``/``Returns`` section written as prose becomes a plain section of that
    meaning (napoleon would read each of its lines as an exception or a type)."""
    out = list(lines)
    heads = [i for i in range(len(lines) - 1)
             if lines[i].strip() and not lines[i].startswith(" ") and set(lines[i + 1].strip()) == {"-"}]
    for j, h in enumerate(heads):
        title = lines[h].strip()
        if title not in ("Raises", "Returns", "Yields", "Warns"):
            continue
        end = heads[j + 1] if j + 1 < len(heads) else len(lines)
        body = [ln for ln in lines[h + 2:end] if ln.strip() and not ln.startswith((" ", "\t"))]
        entry = _EXCEPTION if title in ("Raises", "Warns") else None
        prose = len(body) > 1 and any(
            (entry is not None and not entry.match(ln.strip())) or ln.rstrip().endswith((",", ";"))
            for ln in body)
        if prose:  # a generic section of the same meaning (napoleon_custom_sections)
            name = _PROSE_NAMES[title]
            out[h], out[h + 1] = name, "-" * len(name)
    return out


def _whole_literals(extract):
    """autosummary's one-line summary, never cut inside a ``literal`` (``0 - 1 - ... - n``)."""

    def summary(doc, document):
        text = extract(doc, document)
        if text.count("``") % 2 == 0:
            return text
        para = []
        for line in doc:
            if not line.strip():
                if para:
                    break
                continue
            para.append(line.strip())
        return " ".join(para)

    return summary


def setup(app):
    from sphinx.ext import autosummary

    autosummary.extract_summary = _whole_literals(autosummary.extract_summary)
    app.connect("autodoc-process-docstring", _descriptions_as_such, priority=400)  # before napoleon
    app.connect("autodoc-process-docstring", _docstring)
