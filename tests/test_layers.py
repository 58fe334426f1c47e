"""The import layers (docs/DESIGN.md, "Layers"): top uses bottom, never the reverse.

The contract lives in ``pyproject.toml`` (``[tool.importlinter]``) and is checked twice:

- by import-linter (``lint-imports``, also run by ``.ci/run``), on the package and on a copy
  of it with one deliberate upward import, to show that the contract can fail;
- by a plain-Python walk of the package's sources with :mod:`ast` (every ``import`` statement,
  those inside functions too, relative ones resolved), so that "no module imports a higher layer"
  and "no import cycle among the package's modules" hold where import-linter is not installed.

These tests read sources only (no dichroma import, no Numba compilation) and take about a second.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "dichroma"
PYPROJECT = ROOT / "pyproject.toml"
CONTRACT_NAME = "dichroma layers"


def _contract() -> dict:
    config = tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]
    (contract,) = [c for c in config["contracts"] if c["name"] == CONTRACT_NAME]
    return contract


def _layers() -> list[tuple[set[str], bool]]:
    """The contract's layers, top first: (the children of dichroma in the layer, independent)."""
    layers = []
    for raw in _contract()["layers"]:
        sep = "|" if "|" in raw else ":"
        layers.append(({name.strip() for name in raw.split(sep)}, sep == "|" or ":" not in raw))
    return layers


# --- the plain-Python walk ---------------------------------------------------------------------


def _module_name(path: Path, package: Path) -> str:
    parts = [package.name, *path.relative_to(package).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: Path) -> dict[str, dict[str, int]]:
    """``{importer: {imported: line}}`` between the package's modules, from every import statement.

    Imports inside functions (lazy ones) count, and so do those under ``if TYPE_CHECKING``.
    ``from a import b`` is an import of module ``a.b`` where that module exists, else of ``a``.
    """
    paths = {_module_name(p, package): p for p in sorted(package.rglob("*.py"))}
    graph: dict[str, dict[str, int]] = {name: {} for name in paths}
    root = package.name
    for name, path in paths.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in paths else module for a in node.names]
            else:
                continue
            for target in targets:
                # ``import dichroma.models.geometry`` names that module; keep the longest known prefix.
                while target and target not in paths:
                    target = target.rpartition(".")[0]
                if target and target.split(".")[0] == root and target != name:
                    graph[name].setdefault(target, node.lineno)
    return graph


def _layer_of(module: str, layers: list[tuple[set[str], bool]]) -> int | None:
    parts = module.split(".")
    if len(parts) == 1:
        return -1  # the package itself imports from every layer: it is above them all
    for index, (children, _) in enumerate(layers):
        if parts[1] in children:
            return index
    return None


def layer_violations(package: Path) -> tuple[set[tuple[str, str]], list[str]]:
    """The imports of a higher layer or of an independent sibling, and the modules in no layer."""
    layers = _layers()
    graph = import_graph(package)
    violations, unlayered = set(), []
    for importer, imported in graph.items():
        if importer == package.name:
            continue
        low = _layer_of(importer, layers)
        if low is None:
            unlayered.append(importer)
            continue
        for target in imported:
            high = _layer_of(target, layers)
            if high is None:
                continue  # reported as unlayered for its own module
            same_child = importer.split(".")[1] == target.split(".")[1]
            if high < low or (high == low and not same_child and layers[low][1]):
                violations.add((importer, target))
    return violations, sorted(unlayered)


def import_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in graph[node]:
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(cycles)


def test_every_module_is_in_a_layer():
    _, unlayered = layer_violations(PACKAGE)
    assert not unlayered, f"modules in no layer of pyproject.toml's [tool.importlinter]: {unlayered}"


def test_no_module_imports_a_higher_layer():
    violations, _ = layer_violations(PACKAGE)
    assert not violations, f"imports of a higher layer: {sorted(violations)}"


def test_no_import_cycle_among_the_modules():
    cycles = import_cycles(import_graph(PACKAGE))
    assert not cycles, f"import cycles: {cycles}"


# --- import-linter -----------------------------------------------------------------------------

needs_import_linter = pytest.mark.skipif(
    importlib.util.find_spec("importlinter") is None,
    reason="import-linter is not installed (pip install -e '.[test]'); the ast checks above still run",
)


def _lint_imports(cwd: Path, package_parent: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(package_parent), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run(
        [
            sys.executable,
            "-c",
            "from importlinter.cli import lint_imports_command; lint_imports_command()",
            "--no-cache",
            "--no-logo",
            str(cwd / "pyproject.toml"),
        ],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _broken_copy(tmp_path: Path) -> Path:
    shutil.copytree(PACKAGE, tmp_path / "dichroma", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(PYPROJECT, tmp_path / "pyproject.toml")
    with open(tmp_path / "dichroma" / "models" / "geometry.py", "a") as f:
        f.write("\nfrom dichroma import cli  # noqa: E402  (deliberately upward)\n")
    return tmp_path


@needs_import_linter
def test_lint_imports_keeps_the_contract():
    result = _lint_imports(ROOT, ROOT / "src")
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"{CONTRACT_NAME} KEPT" in result.stdout


@needs_import_linter
def test_lint_imports_breaks_on_an_upward_import(tmp_path):
    copy = _broken_copy(tmp_path)
    result = _lint_imports(copy, copy)
    assert result.returncode != 0, result.stdout + result.stderr
    assert f"{CONTRACT_NAME} BROKEN" in result.stdout, result.stdout + result.stderr
    assert "dichroma.models is not allowed to import dichroma.cli" in result.stdout
    assert "dichroma.models.geometry -> dichroma.cli" in result.stdout


def test_the_ast_check_finds_an_upward_import(tmp_path):
    copy = _broken_copy(tmp_path)
    violations, _ = layer_violations(copy / "dichroma")
    assert violations == {("dichroma.models.geometry", "dichroma.cli")}
    assert any(
        "dichroma.cli" in cycle and "dichroma.models.geometry" in cycle
        for cycle in import_cycles(import_graph(copy / "dichroma"))
    )
