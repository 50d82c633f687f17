"""The layers of the one package fovguard: common, then agents and sim side by side, then deploy, whose
experiments (deploy/experiments) sit on top of what runs a chain. A module imports only from its own
layer and the layers below it; no module imports a module that, directly or not, imports it back. Lazy
(function-level) imports count for both rules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("common", "agents", "sim", "deploy")  # fovguard.<folder> lives in <folder>/ (pyproject.toml)
ALLOWED: dict[str, set[str]] = {
    "common": set(),
    "agents": {"common"},
    "sim": {"common"},
    "deploy": {"common", "agents", "sim"},
    "experiments": {"common", "agents", "sim", "deploy"},
    "cli": {"common", "agents", "sim", "deploy", "experiments"},
}


def layer(module: str) -> str | None:
    """The layer of a fovguard module name (None for other modules). deploy holds two more: its experiments,
    on top of what runs a chain, and the command line (cli.py, commands/) on top of both."""
    parts = module.split(".")
    if parts[0] != "fovguard" or len(parts) < 2 or parts[1] not in FOLDERS:
        return None
    if parts[1] == "deploy" and len(parts) > 2 and parts[2] in ("experiments", "cli", "commands"):
        return "experiments" if parts[2] == "experiments" else "cli"
    return parts[1]


def imported(tree: ast.AST, module: str) -> list[tuple[int, str]]:
    """(line, module) of every import in `tree`, the source of `module`; relative imports resolved."""
    out = []
    package = module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join([*package.split(".")[:len(package.split(".")) - node.level + 1], *filter(None, [base])])
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names]  # `from pkg import module`
    return out


def upward_imports(tree: ast.AST, module: str) -> list[tuple[int, str]]:
    """(line, module) of every import in `tree` (the source of `module`) that reaches a layer other than
    its own and the ones below it, or a top-level folder by its old name (`import common...`)."""
    own = layer(module)
    bad = []
    for line, name in imported(tree, module):
        if name.split(".")[0] in FOLDERS:
            bad.append((line, name))
        elif (other := layer(name)) is not None and other != own and other not in ALLOWED[own]:
            bad.append((line, name))
    return bad


def tree_modules() -> dict[str, Path]:
    """Every module of the package: its dotted name -> its file."""
    mods = {}
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            mods[".".join(("fovguard", *parts))] = path
    return mods


def import_graph(modules: dict[str, str]) -> dict[str, set[str]]:
    """module -> the package modules it imports (a `from pkg import name` counts pkg.name only if it is a module)."""
    graph = {}
    for mod, source in modules.items():
        graph[mod] = {name for _, name in imported(ast.parse(source), mod) if name in modules and name != mod}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a list of modules, first = last) per strongly connected component larger than one module."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
                out.append(sorted(comp) + [sorted(comp)[0]])

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.mark.parametrize("module, source", [
    ("fovguard.agents.core", "from fovguard.sim.world import World"),
    ("fovguard.agents.core", "from fovguard.deploy.recording import Recorder"),
    ("fovguard.agents.core", "def f():\n    from fovguard.sim.silhouette import silhouette_predictions\n"),
    ("fovguard.sim.node", "from fovguard.agents.core import FollowerCore"),
    ("fovguard.sim.node", "import fovguard.agents.perception.oracle"),
    ("fovguard.common.bus", "from fovguard.agents.core import LeaderCore"),
    ("fovguard.deploy.launch", "from fovguard.deploy.experiments.report import make_report"),
    ("fovguard.deploy.launch", "from fovguard.deploy import experiments"),
    ("fovguard.deploy.experiments.report", "from fovguard.deploy.cli import main"),
    ("fovguard.agents.core", "from common.mission import OvalRoute"),
    ("fovguard.sim.node", "from ..agents import core"),
])
def test_upward_sideways_or_old_name_import_is_found(module: str, source: str) -> None:
    assert upward_imports(ast.parse(source), module)


@pytest.mark.parametrize("module, source", [
    ("fovguard.agents.core", "from fovguard.common.mission import OvalRoute\nfrom fovguard.agents.control import cbf"),
    ("fovguard.sim.node", "import fovguard.common.geometry\nfrom fovguard.sim.world import World\nfrom . import truth"),
    ("fovguard.deploy.experiments.report", "from fovguard.deploy.launch import launch\nimport fovguard.sim.world"),
    ("fovguard.deploy.commands.report", "from fovguard.deploy.experiments.report import make_report"),
])
def test_downward_import_is_allowed(module: str, source: str) -> None:
    assert upward_imports(ast.parse(source), module) == []


def test_the_tree_imports_only_downward() -> None:
    bad = [f"{path.relative_to(ROOT)}:{line} imports {name}"
           for mod, path in tree_modules().items()
           for line, name in upward_imports(ast.parse(path.read_text()), mod)]
    assert bad == []


def test_a_cycle_is_found() -> None:
    a, b, c, d = (f"fovguard.deploy.{x}" for x in "abcd")
    graph = import_graph({a: "from fovguard.deploy import b", b: f"import {c}", c: f"def f():\n    from {a} import x\n",
                          d: f"import {a}"})
    assert cycles(graph) == [[a, b, c, a]]


def test_the_tree_has_no_import_cycle() -> None:
    assert cycles(import_graph({m: p.read_text() for m, p in tree_modules().items()})) == []
