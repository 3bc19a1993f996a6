"""The whole system as ``hitl demo`` starts it (every process of deploy/system.toml on a router in
this process), the operator console as ``hitl console`` starts it, and Debian's Chromium driven by
Playwright (launched by its path: no browser is ever downloaded)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Iterator

import pytest
import zenoh

from services.common.config import client_of
from services.common.router import locators, open_router
from services.common.watch import ServiceWatch
from services.orchestrator.console.browser import chromium, console_process
from services.orchestrator.demo import demo_processes
from services.sim.meshes import mesh_of_spec
from services.sim.world import scene_specs
from services.vision.known import ObjectDatabase, model_from_mesh
from services.vision.known.grasps import axis_grasps
from tests.conftest import REPO

ROBOT = "demo"
#: The known-object database of the test system holds this object (the known-objects list).
KNOWN_OBJECT = "mug"


@pytest.fixture(scope="module")
def system(tmp_path_factory) -> Iterator[dict]:
    """Router + every service process; yields {'endpoint', 'session', 'procs', 'logs'}."""
    logs = tmp_path_factory.mktemp("system")
    db = ObjectDatabase(logs / "objects")
    spec = next(s for s in scene_specs(0, [KNOWN_OBJECT]))
    model = model_from_mesh(mesh_of_spec(spec))
    db.add(KNOWN_OBJECT, model, grasps=axis_grasps(model))
    env = os.environ | {"MUJOCO_GL": "egl", "PYTHONPATH": str(REPO)}
    procs: dict[str, subprocess.Popen] = {}
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        try:
            for name, (module, _) in demo_processes().items():
                extra = ["--set", f"object_db={logs / 'objects'}"] if name == "vision" else []
                procs[name] = subprocess.Popen([sys.executable, "-m", *module, "-e", endpoint, *extra], cwd=REPO, env=env,
                                               stdout=open(logs / f"{name}.log", "w"), stderr=subprocess.STDOUT)
            expected = {s for _, held in demo_processes().values() for s in held}
            watch = ServiceWatch(router, ROBOT)
            missing = watch.wait_for(expected, 120)
            watch.close()
            assert not missing, f"not alive: {missing}; logs in {logs}"
            with zenoh.open(client_of(endpoint)) as session:
                yield {"endpoint": endpoint, "session": session, "procs": procs, "logs": logs}
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.terminate()
            for proc in procs.values():
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()


@pytest.fixture(scope="module")
def console(system) -> Iterator[str]:
    """``hitl console`` on a free port; yields the address it printed (token included)."""
    with console_process(system["endpoint"], system["logs"] / "console.log") as url:
        yield url


@pytest.fixture(scope="module")
def browser() -> Iterator:
    try:
        with chromium() as browser:
            yield browser
    except FileNotFoundError as exc:   # make test installs it: a missing one is a failure, not a skip
        pytest.fail(str(exc))


@pytest.fixture(scope="module")
def page(browser, console):
    """One page for the whole module (a person keeps the console open); JavaScript errors fail the test."""
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(console)
    page.wait_for_function("window.consoleState && window.consoleState.ws && window.consoleState.ws.readyState === 1")
    page.errors = errors
    yield page
    page.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def shots_dir() -> Path | None:
    """Where the tests leave their screenshots, when asked (HITL_CONSOLE_SHOTS=folder)."""
    folder = os.environ.get("HITL_CONSOLE_SHOTS")
    return Path(folder) if folder else None
