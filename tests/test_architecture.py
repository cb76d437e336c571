"""Package boundaries of hmdo_geom, calibration and template_builder (issue 19).

Every module of the three packages is parsed with :mod:`ast`; every import counts, the
function-local ones included (a lazy import hides a cycle from Python's import machinery,
not from the architecture), and relative imports are resolved against the module's package.
The checks read source only: nothing is imported, so they run in well under a second.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hmdo_geom", "calibration", "template_builder")

# Modules outside hmdo_geom.synth allowed to import the synthetic studio: none. The pipeline-level modules that
# drive it do so without importing it, and should stay that way:
# * hmdo_geom.demo / demo_cli run the studio as `hmdo synth ...` argv steps and read the files they write;
# * hmdo_geom.evaluate and hmdo_geom.suite read a synthetic session's truth/ from disk;
# * hmdo_geom.cli names "hmdo_geom.synth.cli" as a string in COMMAND_GROUPS (imported by name, not a dependency);
# * the stages reach the simulated detector and cameras as entry-point plug-ins (hmdo_geom.plugins).
# A module that must import it (a pipeline-level driver, never a stage, a core module, calibration or
# template_builder) goes here with the reason beside it.
SYNTH_CLIENTS: frozenset[str] = frozenset()


@dataclass(frozen=True, kw_only=True)
class Import:
    """One imported name: ``from <module> import <name>`` or ``import <module>`` (name "")."""

    importer: str
    module: str
    name: str
    line: int


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(importer: str, is_package: bool, level: int, module: str | None) -> str:
    if level == 0:
        return module or ""
    base = importer.split(".")
    if not is_package:
        base.pop()
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def _imports_of(path: Path) -> list[Import]:
    importer = _module_name(path)
    is_package = path.name == "__init__.py"
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [Import(importer=importer, module=a.name, name="", line=node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = _resolve(importer, is_package, node.level, node.module)
            found += [Import(importer=importer, module=module, name=a.name, line=node.lineno) for a in node.names]
    return found


@pytest.fixture(scope="module")
def modules() -> dict[str, list[Import]]:
    """Every module of the three packages, mapped to the imports it makes."""
    return {
        _module_name(path): _imports_of(path)
        for package in PACKAGES
        for path in sorted((ROOT / package).rglob("*.py"))
    }


def _target(imp: Import, known: set[str]) -> str | None:
    """The project module an import loads (a ``from pkg import submodule`` names the submodule)."""
    candidate = f"{imp.module}.{imp.name}" if imp.name else imp.module
    for name in (candidate, imp.module):
        if name in known:
            return name
    return None


def _graph(modules: dict[str, list[Import]]) -> dict[str, set[str]]:
    known = set(modules)
    graph = {}
    for importer, imports in modules.items():
        targets = {_target(imp, known) for imp in imports}
        # a package's __init__ importing its own submodules, or a submodule reading its package's
        # re-exports, is not a dependency between two pieces of code
        graph[importer] = {t for t in targets if t and t != importer and not importer.startswith(t + ".")}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _where(imp: Import) -> str:
    return f"{imp.importer}:{imp.line} imports {imp.module}" + (f".{imp.name}" if imp.name else "")


def test_no_import_cycle(modules):
    cycles = _cycles(_graph(modules))
    assert not cycles, "import cycles (function-local imports count): " + "; ".join(" <-> ".join(c) for c in cycles)


def test_only_the_studio_and_its_drivers_import_synth(modules):
    assert SYNTH_CLIENTS <= set(modules), f"allowed synth clients that do not exist: {SYNTH_CLIENTS - set(modules)}"
    offenders = [
        _where(imp)
        for importer, imports in modules.items()
        if not _in(importer, "hmdo_geom.synth") and not any(_in(importer, c) for c in SYNTH_CLIENTS)
        for imp in imports
        if _in(imp.module, "hmdo_geom.synth") or (imp.module == "hmdo_geom" and imp.name == "synth")
    ]
    assert not offenders, "only the synthetic studio's drivers may import hmdo_geom.synth:\n" + "\n".join(offenders)


@pytest.mark.parametrize("sibling", ["calibration", "template_builder"])
def test_hmdo_geom_never_imports_a_sibling_package(modules, sibling):
    offenders = [
        _where(imp)
        for importer, imports in modules.items()
        if _in(importer, "hmdo_geom")
        for imp in imports
        if _in(imp.module, sibling)
    ]
    assert not offenders, f"hmdo_geom must not import {sibling}:\n" + "\n".join(offenders)


def test_no_private_name_crosses_a_module(modules):
    offenders = [
        _where(imp)
        for importer, imports in modules.items()
        for imp in imports
        if imp.name.startswith("_")
        and not (imp.name.startswith("__") and imp.name.endswith("__"))
        and imp.module != importer
    ]
    assert not offenders, "private names imported across modules:\n" + "\n".join(offenders)
