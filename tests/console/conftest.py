"""The whole system as ``hitl demo`` starts it (every process of deploy/system.toml on a router in
this process), the operator console as ``hitl console`` starts it, and Debian's Chromium driven by
Playwright (launched by its path: no browser is ever downloaded)."""
from __future__ import annotations

import os
from typing import Iterator

import pytest
import zenoh

from services.common.config import client_of
from services.orchestrator.console.browser import chromium, console_process
from services.orchestrator.demo import running_system

ROBOT = "demo"
#: One of the demo's known objects (the known-objects list).
KNOWN_OBJECT = "mug"


@pytest.fixture(scope="module")
def system(tmp_path_factory) -> Iterator[dict]:
    """Router + every service process, as the demo starts them (its known objects included);
    yields {'endpoint', 'session', 'procs', 'logs'}."""
    logs = tmp_path_factory.mktemp("system")
    os.environ.setdefault("MUJOCO_GL", "egl")
    with running_system(logs, ROBOT) as running, zenoh.open(client_of(running.endpoint)) as session:
        yield {"endpoint": running.endpoint, "session": session, "procs": running.procs, "logs": logs}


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
