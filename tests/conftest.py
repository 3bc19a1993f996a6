"""Fixtures shared by all tests: a real Zenoh router in this process on a free port, client
sessions connected to it, and service processes started the way the supervisor starts them."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

import pytest
import zenoh

from schemas import keys
from services.common.config import client_of
from services.common.router import locators, open_router

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering for the simulated world


def free_port() -> int:
    """A TCP port on loopback that nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def router() -> Iterator[str]:
    """A router on a free loopback port; yields its endpoint, e.g. ``tcp/127.0.0.1:41234``."""
    with open_router(listen=["tcp/127.0.0.1:0"]) as session:
        yield locators(session)[0]


@pytest.fixture
def session(router: str) -> Iterator[zenoh.Session]:
    """A client session of the test router."""
    with zenoh.open(client_of(router)) as s:
        yield s


def wait_for_token(session: zenoh.Session, key: str, present: bool, timeout_s: float) -> float:
    """Wait until the liveliness token ``key`` is (or is no longer) present; returns the seconds
    it took, or fails the test after ``timeout_s``."""
    event = threading.Event()
    start = time.monotonic()

    def on_sample(sample: zenoh.Sample) -> None:
        if (sample.kind == zenoh.SampleKind.PUT) == present:
            event.set()

    with session.liveliness().declare_subscriber(key, on_sample, history=True):
        if not present and not any(r.ok is not None for r in session.liveliness().get(key, timeout=1.0)):
            return time.monotonic() - start
        assert event.wait(timeout_s), f"token {key} still {'absent' if present else 'present'} after {timeout_s} s"
    return time.monotonic() - start


@pytest.fixture
def spawn(router: str) -> Iterator[Callable[..., subprocess.Popen]]:
    """Start ``python -m services.<name>`` connected to the test router; all are killed at the end."""
    procs: list[subprocess.Popen] = []

    def start(name: str, *extra: str, wait_alive: bool = True) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-m", f"services.{name}", "-e", router, *extra],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(proc)
        if wait_alive:
            with zenoh.open(client_of(router)) as s:
                wait_for_token(s, keys.alive_key("demo", name), present=True, timeout_s=20)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def sim_endpoint(tmp_path_factory) -> Iterator[str]:
    """A router and the simulated world (``python -m services.sim serve``, its log in a temp
    folder), shared by one test module; yields the router's endpoint."""
    log = open(tmp_path_factory.mktemp("sim") / "sim.log", "w")
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        proc = subprocess.Popen([sys.executable, "-m", "services.sim", "serve", "-e", endpoint,
                                 "--set", "camera_fps=0", "--set", 'objects=["box_long", "mug"]'],
                                cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
        try:
            yield endpoint
        finally:
            proc.terminate()
            proc.wait(20)
            log.close()


@pytest.fixture(scope="module")
def sim(sim_endpoint: str) -> Iterator[zenoh.Session]:
    """A client session of the simulated world's router, once its camera, arm and sim services are alive."""
    with zenoh.open(client_of(sim_endpoint)) as session:
        for name in ("camera", "arm", "sim"):
            wait_for_token(session, keys.alive_key("demo", name), present=True, timeout_s=60)
        yield session
