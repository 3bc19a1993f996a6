"""The orchestrator service, the ``hitl`` CLI and the demo launcher are separate modules with no
import cycle among services/orchestrator's modules (imports inside functions count too)."""
from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import REPO

PACKAGE = "services.orchestrator"
FOLDER = REPO / "services" / "orchestrator"


def imports_of(path: Path) -> set[str]:
    """The services.orchestrator modules that ``path`` imports, anywhere in the file."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        elif isinstance(node, ast.ImportFrom):  # relative: from . import x / from .x import y
            base = PACKAGE if node.level == 1 else PACKAGE.rsplit(".", node.level - 1)[0]
            module = f"{base}.{node.module}" if node.module else base
            names = [module] + [f"{module}.{alias.name}" for alias in node.names]
        else:
            continue
        found |= {name.removeprefix(PACKAGE + ".").split(".")[0] for name in names if name.startswith(PACKAGE + ".")}
    return found & {p.stem for p in FOLDER.glob("*.py")}


def graph() -> dict[str, set[str]]:
    return {path.stem: imports_of(path) - {path.stem} for path in FOLDER.glob("*.py")}


def cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a path of module names, or None."""
    state: dict[str, int] = {}           # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_checker_finds_a_cycle():
    assert cycle({"cli": {"demo"}, "demo": {"live", "cli"}, "live": set()}) == ["cli", "demo", "cli"]
    assert cycle({"cli": {"demo", "live"}, "demo": {"live"}, "live": set()}) is None


def test_no_import_cycle_among_the_orchestrator_modules():
    edges = graph()
    assert {"cli", "demo", "wiring", "workflow"} <= set(edges)
    assert cycle(edges) is None, f"import cycle: {' -> '.join(cycle(edges))}"


def test_the_service_the_cli_and_the_demo_are_separate():
    edges = graph()
    # The service (wiring, __main__) needs neither the operator's CLI nor the demo launcher ...
    for service_module in ("wiring", "__main__", "workflow"):
        assert not edges[service_module] & {"cli", "demo"}, service_module
    # ... and the demo is a launcher, not a part of the CLI it is started from.
    assert "cli" not in edges["demo"]
