"""``make demo`` / ``hitl demo``: the main job on one machine.

For now (before the grasping issues land) it starts a router inside this process, every service as
its own process connected to it, waits until all of them hold their liveliness tokens, prints the
``hitl services`` table and stops them again (``--keep``: until Ctrl-C).
"""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from schemas import keys
from services.common.router import locators, open_router

#: The processes the demo starts: ``python -m`` arguments, and the services each one holds.
DEMO_PROCESSES: dict[str, tuple[list[str], tuple[str, ...]]] = {
    "sim": (["services.sim", "serve"], ("camera", "arm", "sim")),  # the simulated world: camera and arm drivers
    "vision": (["services.vision"], ("vision",)),
    "detect": (["services.detect"], ("detect",)),
    "refine": (["services.refine"], ("refine",)),
    "motion": (["services.motion"], ("motion",)),
    "orchestrator": (["services.orchestrator"], ("orchestrator",)),
}

#: How long the demo waits for every service to come alive (s).
STARTUP_TIMEOUT_S = 30.0

LOG_DIR = Path(__file__).resolve().parents[2] / "run" / "demo"


def wait_alive(session: zenoh.Session, robot: str, names: set[str], timeout_s: float) -> set[str]:
    """Block until every service in ``names`` holds its token; returns the ones still missing."""
    alive: set[str] = set()
    changed = threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        name = keys.service_of_alive_key(str(sample.key_expr))
        (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(name)
        changed.set()

    with session.liveliness().declare_subscriber(keys.alive_pattern(robot), on_token, history=True):
        deadline = time.monotonic() + timeout_s
        while not names <= alive and time.monotonic() < deadline:
            changed.wait(0.1)
            changed.clear()
    return names - alive


def run_demo(keep: bool = False, robot: str = keys.DEFAULT_ROBOT) -> int:
    from services.orchestrator.cli import EXIT_OK, live_services

    LOG_DIR.mkdir(parents=True, exist_ok=True)
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        print(f"router listening on {endpoint}; logs in {LOG_DIR}", flush=True)
        # Every process is started before any is waited for, so their start-ups overlap.
        procs: dict[str, subprocess.Popen] = {}
        try:
            for name, (module, _) in DEMO_PROCESSES.items():
                log = open(LOG_DIR / f"{name}.log", "w")
                procs[name] = subprocess.Popen([sys.executable, "-m", *module, "-e", endpoint, "--set", f"robot={robot}"],
                                               stdout=log, stderr=subprocess.STDOUT)
            expected = {service for _, services in DEMO_PROCESSES.values() for service in services}
            missing = wait_alive(router, robot, expected, STARTUP_TIMEOUT_S)
            for row in live_services(router, robot):
                print(f"  {row['service']:<13} alive on {row.get('machine', '?')}, version {row.get('version', '?')}, "
                      f"pid {row.get('pid', '?')}, up {row.get('uptime_s', 0):.1f} s, {row['status']}")
            if missing:
                print(f"not alive after {STARTUP_TIMEOUT_S:g} s: {', '.join(sorted(missing))} (see their logs)")
                return 1
            print(f"all {len(expected)} services alive in {len(procs)} processes")
            if keep:
                stop = threading.Event()
                for sig in (signal.SIGTERM, signal.SIGINT):
                    signal.signal(sig, lambda *_: stop.set())
                print("running; Ctrl-C stops", flush=True)
                stop.wait()
            return EXIT_OK
        finally:
            stop_processes(procs.values())


def stop_processes(procs, timeout_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL whatever has not exited within ``timeout_s``."""
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    deadline = time.monotonic() + timeout_s
    for proc in procs:
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
