"""The packages are layers: common, then agents and sim side by side, then deploy. A module may
import only from its own package and the layers below it; lazy (function-level) imports count."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALLOWED: dict[str, set[str]] = {
    "common": set(),
    "agents": {"common"},
    "sim": {"common"},
    "deploy": {"common", "agents", "sim"},
}


def upward_imports(tree: ast.AST, package: str) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in `tree` (a module of `package`) that reaches
    a layered package other than its own and the ones below it."""
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            if top in ALLOWED and top != package and top not in ALLOWED[package]:
                bad.append((node.lineno, name))
    return bad


@pytest.mark.parametrize("package, source", [
    ("agents", "from sim.scenario import OvalRoute, RouteFollower, StageSchedule"),
    ("agents", "from deploy.recording import Recorder"),
    ("agents", "from sim.unicycle import clip_command"),
    ("agents", "def f():\n    from sim.world import World\n"),
    ("agents", "def f():\n    from sim.silhouette import silhouette_predictions\n"),
    ("sim", "from agents.core import FollowerCore"),
    ("sim", "import agents.perception.oracle"),
    ("sim", "from deploy.recording import Recorder"),
    ("common", "from agents.core import LeaderCore"),
])
def test_upward_or_sideways_import_is_found(package: str, source: str) -> None:
    assert upward_imports(ast.parse(source), package)


@pytest.mark.parametrize("package, source", [
    ("agents", "from common.mission import OvalRoute\nfrom agents.core import LeaderCore"),
    ("sim", "import common.geometry\nfrom sim.world import World\nfrom . import plane_guard"),
    ("deploy", "from agents.core import FollowerCore\nfrom sim.world import World\nimport numpy"),
])
def test_downward_import_is_allowed(package: str, source: str) -> None:
    assert upward_imports(ast.parse(source), package) == []


def test_the_tree_imports_only_downward() -> None:
    bad = [f"{path.relative_to(ROOT)}:{line} imports {name}"
           for package in ALLOWED
           for path in sorted((ROOT / package).rglob("*.py"))
           for line, name in upward_imports(ast.parse(path.read_text()), package)]
    assert bad == []
