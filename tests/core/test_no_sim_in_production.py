"""No production service carries the simulator: nothing under the services that run on the robot's
computers imports ``services.sim`` or ``mujoco``, not even lazily inside a function (issue 11, item 2).

The check reads the sources with ``ast`` rather than importing them, so an import that only runs on
some code path is found too."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
#: The packages that run in production. The orchestrator too: ``hitl pick`` asks the simulator over
#: Zenoh (``sim/ground_truth``) and ``hitl demo`` starts it as a process, neither imports it.
PRODUCTION = ("vision", "detect", "refine", "motion", "common", "core", "orchestrator")
FORBIDDEN = ("services.sim", "mujoco")
#: Calls that import a module named by a string.
DYNAMIC_IMPORTS = {"import_module", "__import__"}


def _package_of(path: Path) -> str:
    """The package a source file belongs to (for a package's ``__init__.py``, the package itself)."""
    return ".".join(path.relative_to(REPO).parent.parts)


def imported_modules(source: str, package: str) -> list[tuple[int, str]]:
    """(line, module name) of every import in ``source`` (a file of ``package``), wherever it stands;
    relative imports are resolved, ``from a import b`` counts as ``a.b`` as well as ``a``."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
        elif isinstance(node, ast.Call):
            name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if name in DYNAMIC_IMPORTS and node.args and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                out.append((node.lineno, node.args[0].value))
    return out


def forbidden(name: str) -> bool:
    return any(name == f or name.startswith(f + ".") for f in FORBIDDEN)


def production_sources() -> list[Path]:
    return sorted(p for package in PRODUCTION for p in (REPO / "services" / package).rglob("*.py"))


def test_the_check_sees_every_kind_of_import():
    source = '''
import numpy
def lazy():
    import mujoco
    from services.sim.trial import card_motion
    from services import sim
    importlib.import_module("services.sim.world")
from ..sim import world
'''
    found = {(line, name) for line, name in imported_modules(source, "services.vision") if forbidden(name)}
    assert {line for line, _ in found} == {4, 5, 6, 7, 8}           # each forbidden import, lazy ones included
    assert {"mujoco", "services.sim.trial", "services.sim", "services.sim.world"} <= {name for _, name in found}
    assert not [n for _, n in imported_modules("import simplejson\nimport services.simple", "services.core")
                if forbidden(n)]


def test_production_packages_exist():
    assert all((REPO / "services" / p).is_dir() for p in PRODUCTION)
    assert len(production_sources()) > 20


@pytest.mark.parametrize("package", PRODUCTION)
def test_no_production_service_imports_the_simulator(package):
    offending = [f"{path.relative_to(REPO)}:{line}: {name}"
                 for path in sorted((REPO / "services" / package).rglob("*.py"))
                 for line, name in imported_modules(path.read_text(), _package_of(path)) if forbidden(name)]
    assert not offending, "production code imports the simulator:\n" + "\n".join(offending)
