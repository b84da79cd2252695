"""The import graph has one direction (README "Architecture", DESIGN §10).

``ava_drake`` (the model) ← ``mpc``, ``hardware_interface`` ← ``diagrams`` ← ``ava_app``: import-linter's layers
contract in ``pyproject.toml`` checks every import, function-local ones included; here it runs on the tree,
and on a copy with one upward import planted, which it must refuse. Zero cycles, also inside a package, and
no project import hidden inside a function.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ava_drake", "mpc", "hardware_interface", "diagrams", "ava_app")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint_imports(root: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"], cwd=root, env=env, capture_output=True, text=True, timeout=300
    )


def test_the_layer_contract_is_kept():
    proc = _lint_imports(REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 kept, 0 broken" in proc.stdout


def test_the_contract_fails_when_the_model_imports_the_application(tmp_path: Path):
    """A copy of the tree where the bottom module ``ava_drake.errors`` imports the CLI: the contract is broken,
    and import-linter names the offending import."""
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    errors = tmp_path / "ava_drake" / "errors.py"
    errors.write_text(errors.read_text() + "\n\ndef _planted():\n    from ava_app.cli import main  # noqa: F401\n")
    proc = _lint_imports(tmp_path)
    assert proc.returncode != 0, proc.stdout
    assert "0 kept, 1 broken" in proc.stdout, proc.stdout
    assert "ava_drake.errors -> ava_app.cli" in proc.stdout, proc.stdout


def _strongly_connected(graph: grimp.ImportGraph, modules: set[str]) -> list[list[str]]:
    """Tarjan's strongly connected components of the module graph (iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in sorted(modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root) & modules)))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.find_modules_directly_imported_by(w) & modules))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    out.append(comp)
    return out


def test_no_import_cycles_at_all():
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    modules = set(graph.modules)
    assert len(modules) > 40  # the whole tree was read
    cycles = [sorted(c) for c in _strongly_connected(graph, modules) if len(c) > 1]
    assert cycles == [], cycles


def test_the_cycle_finder_finds_a_planted_cycle():
    graph = grimp.ImportGraph()
    for m in ("a", "a.x", "a.y", "a.z"):
        graph.add_module(m)
    graph.add_import(importer="a.x", imported="a.y")
    graph.add_import(importer="a.y", imported="a.z")
    graph.add_import(importer="a.z", imported="a.x")
    comps = [sorted(c) for c in _strongly_connected(graph, set(graph.modules)) if len(c) > 1]
    assert comps == [["a.x", "a.y", "a.z"]]


def _function_local_project_imports() -> list[str]:
    found = []
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            for fn in ast.walk(tree):
                if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                    continue
                for node in ast.walk(fn):
                    if isinstance(node, ast.ImportFrom):
                        names = [("." * node.level) + (node.module or "")]
                    elif isinstance(node, ast.Import):
                        names = [a.name for a in node.names]
                    else:
                        continue
                    for name in names:
                        if name.startswith(".") or name.split(".")[0] in PACKAGES:
                            found.append(f"{path.relative_to(REPO)}:{node.lineno}: {name}")
    return found


@pytest.mark.parametrize("planted", [False, True])
def test_no_project_import_is_hidden_inside_a_function(planted: bool, monkeypatch):
    if planted:  # the walker sees a planted function-local import (so an empty list means something)
        real = Path.read_text

        def read_text(self: Path, *a, **k) -> str:
            text = real(self, *a, **k)
            if self.name == "errors.py" and self.parent.name == "ava_drake":
                text += "\n\ndef _planted():\n    from .params import Assembly\n"
            return text

        monkeypatch.setattr(Path, "read_text", read_text)
        assert any(f.startswith("ava_drake/errors.py") for f in _function_local_project_imports())
    else:
        assert _function_local_project_imports() == []


HEAVY = {"casadi", "matplotlib", "scipy", "distributed"}  # optional or slow to import: may load on first use


def _function_local_third_party_imports() -> list[tuple[str, str, bool]]:
    """(where, module, has a comment) for every function-local import of the library packages."""
    found = []
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            lines = path.read_text().splitlines()
            tree = ast.parse("\n".join(lines), str(path))
            for fn in ast.walk(tree):
                if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                    continue
                for node in ast.walk(fn):
                    if isinstance(node, ast.ImportFrom) and node.level == 0:
                        names = [node.module or ""]
                    elif isinstance(node, ast.Import):
                        names = [a.name for a in node.names]
                    else:
                        continue
                    # a comment on the line, or above the group of imports it belongs to
                    k = node.lineno - 1
                    while k > 0 and lines[k - 1].strip().startswith(("from ", "import ")):
                        k -= 1
                    commented = "#" in lines[node.lineno - 1] or lines[k - 1].strip().startswith("#")
                    found += [(f"{path.relative_to(REPO)}:{node.lineno}", n, commented) for n in names]
    return found


def test_function_local_imports_are_only_heavy_dependencies_with_a_reason():
    found = _function_local_third_party_imports()
    assert {m.split(".")[0] for _, m, _ in found} <= HEAVY, found
    assert [w for w, _, commented in found if not commented] == []
    assert len(found) >= 10  # the walker sees them (measured 24: CasADi, matplotlib, scipy, Dask)
