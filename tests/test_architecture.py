"""The package's layering: no import cycle among torchfield's modules (imports inside functions
count; ``if TYPE_CHECKING:`` blocks do not, they never run), and every module imports first in a
fresh interpreter even with the top-level ``__init__.py`` emptied (so no module works only
because the package happened to import something before it)."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torchfield"


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, modules: dict) -> set[str]:
    """The package's modules that ``name`` imports anywhere in its body (functions included),
    each resolved to a module (``from .x import y`` is ``x.y`` where that is a module, else ``x``),
    with the parent packages an import runs."""
    tree = ast.parse(path.read_text())
    skip = {id(c) for n in ast.walk(tree) if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test)
            for b in n.body for c in ast.walk(b)}
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets |= {a.name for a in node.names if a.name.split(".")[0] == "torchfield"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "torchfield":
                continue
            for a in node.names:
                targets.add(f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod)
    out = set()
    for t in targets:
        while t and t not in modules:
            t = t.rpartition(".")[0]
        parts = t.split(".")
        out |= {".".join(parts[:i]) for i in range(1, len(parts) + 1)}  # parents run first
    return {t for t in out if t in modules and t != name and not name.startswith(t + ".")}


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle_among_the_modules():
    modules = _modules()
    edges = {m: _imports(m, p, modules) for m, p in modules.items()}
    assert _cycles(edges) == []


def test_the_cycle_finder_finds_a_cycle_through_a_function_level_import(tmp_path):
    (tmp_path / "torchfield").mkdir()
    (tmp_path / "torchfield" / "__init__.py").write_text("")
    (tmp_path / "torchfield" / "a.py").write_text("from .b import f\n")
    (tmp_path / "torchfield" / "b.py").write_text("def f():\n    from .a import g\n")
    mods = {"torchfield": tmp_path / "torchfield" / "__init__.py",
            "torchfield.a": tmp_path / "torchfield" / "a.py", "torchfield.b": tmp_path / "torchfield" / "b.py"}
    edges = {m: _imports(m, p, mods) for m, p in mods.items()}
    assert _cycles(edges) == [["torchfield.a", "torchfield.b"]]


_CHILD = r"""
import importlib, json, os, sys
import numpy, scipy, torch  # loaded once; each module is imported in a forked child
failed = {}
for name in json.loads(sys.argv[1]):
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            importlib.import_module(name)
            msg = b""
        except BaseException as e:  # noqa: BLE001 -- reported to the parent
            msg = f"{type(e).__name__}: {e}".encode()
        os.write(w, msg)
        os._exit(0)
    os.close(w)
    msg = b""
    while chunk := os.read(r, 65536):
        msg += chunk
    os.close(r)
    os.waitpid(pid, 0)
    if msg:
        failed[name] = msg.decode()
print(json.dumps(failed))
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="forks a child per module")
def test_every_module_imports_first_with_an_empty_package_init(tmp_path):
    copy = tmp_path / "torchfield"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "__init__.py").write_text("")
    names = [m for m in _modules() if m not in ("torchfield", "torchfield.__main__")]
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(names)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {}


#: A file is one idea (about 600 lines at most) and a function one screen (150 lines at most),
#: unless its module docstring gives the reason in a line starting with "Size:".
MAX_FILE_LINES, MAX_FUNCTION_LINES = 600, 150


def test_rooms_are_small():
    too_long = []
    for name, path in _modules().items():
        src = path.read_text()
        tree = ast.parse(src)
        doc = ast.get_docstring(tree) or ""
        if any(line.startswith("Size:") for line in doc.splitlines()):
            continue
        lines = src.count("\n")
        if lines > MAX_FILE_LINES:
            too_long.append(f"{name}: {lines} lines")
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    too_long.append(f"{name}.{node.name}: {length} lines")
    assert not too_long, "over the size budget (or give a 'Size:' reason): " + "; ".join(too_long)
