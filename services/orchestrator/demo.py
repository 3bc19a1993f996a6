"""``make demo`` / ``hitl demo``: the main job on one machine.

It starts a router inside this process and every service as its own process (the simulated world
among them, as the camera and arm drivers), waits until all hold their liveliness tokens, lays out
a random scene, picks one object end to end through the workflow of Fig. 7.1 and prints the
result: the path taken, success, how much the object moved while the gripper closed, and the time
of each stage. The user's click is simulated: the centre of the chosen object in view pose 0's
image, taken from the simulator's ground truth (the only use of ground truth; no service sees it).
``--keep`` leaves everything running afterwards, for ``hitl pick`` and ``hitl teleop``, until Ctrl-C.

The processes are those of ``deploy/system.toml``, each with the settings file it reads there, all
on this machine.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from schemas import keys
from schemas.driver import ArmState
from schemas.motion import ViewRequest
from schemas.orchestrator import TaskRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.common.config import DEFAULT_ROUTER_ENDPOINT
from services.common.router import locators, open_router
from services.common.watch import ServiceWatch
from services.common.zerror import zenoh_message
from services.orchestrator.live import live_services
from services.orchestrator.pick import run_pick
from services.orchestrator.system import System, load_system

#: What the random scene is drawn from: objects the autonomous paths handle (boxes, cups, bottles,
#: a phone lying flat for path b1).
DEMO_OBJECTS = ("box_small", "box_cube", "box_long", "mug", "cup", "bottle_small", "can", "cell_phone", "tennis_ball")

#: How long the demo waits for every service to come alive (s).
STARTUP_TIMEOUT_S = 30.0

LOG_DIR = Path(__file__).resolve().parents[2] / "run" / "demo"
#: The vision service's known-object database in the demo: the simulated objects, filled at start
#: (``python -m services.sim known-objects``, which skips objects already there with the same mesh)
#: and rewritten by the simulated world with each scene's objects as it renders them.
OBJECT_DB = LOG_DIR / "objects"
#: How long filling the database may take (s): about 5 s for DEMO_OBJECTS from empty, on 2 busy cores.
FILL_TIMEOUT_S = 120.0


def demo_processes(system: System | None = None) -> dict[str, tuple[list[str], tuple[str, ...]]]:
    """Every process of the system: its ``python -m`` arguments (settings file included) and the
    services it holds."""
    system = system or load_system()
    return {name: (entry.module_args(), entry.holds) for name, entry in system.services.items()}


def fill_object_db() -> subprocess.Popen:
    """Start filling :data:`OBJECT_DB` with DEMO_OBJECTS (in the simulator's process: the demo
    itself never imports the simulator)."""
    return subprocess.Popen([sys.executable, "-m", "services.sim", "known-objects", "--db", str(OBJECT_DB),
                             "--objects", ",".join(DEMO_OBJECTS)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def scene_objects(seed: int) -> list[str]:
    """The demo's scene for ``seed``: three of :data:`DEMO_OBJECTS` (also ``hitl sim reset``'s default)."""
    return [str(name) for name in np.random.default_rng(seed).choice(DEMO_OBJECTS, size=3, replace=False)]


def pick_in_random_scene(session: zenoh.Session, robot: str, seed: int) -> bool:
    """A seeded random scene; the user clicks an object in view 0's image; the workflow picks it."""
    objects = scene_objects(seed)
    call(session, keys.SIM_RESET.key(robot), SimReset(seed=seed, objects=objects), SimScene, 60)
    call(session, keys.MOTION_VIEW.key(robot), ViewRequest(index=0), ArmState, 60)
    truth = call(session, keys.SIM_GROUND_TRUTH.key(robot), GroundTruthRequest(with_mask=True), GroundTruth, 30)
    visible = [(int(np.count_nonzero(truth.instance_ids == o.instance_id)), o) for o in truth.objects]
    area, target = max(visible, key=lambda item: item[0])
    rows, cols = np.nonzero(truth.instance_ids == target.instance_id)
    pixel = (float(np.median(cols)), float(np.median(rows)))
    print(f"scene (seed {seed}): {', '.join(objects)}; the user clicks the {target.name} at "
          f"({pixel[0]:.0f}, {pixel[1]:.0f}) in view 0", flush=True)
    return run_pick(session, robot, TaskRequest(pixel_uv=pixel, auto_confirm=True), as_json=False) == 0


def open_demo_router(keep: bool, preferred: str = DEFAULT_ROUTER_ENDPOINT) -> tuple[zenoh.Session, str]:
    """The demo's router and how to reach it, as a line to print. Kept running (``--keep``), it
    listens where the other ``hitl`` commands connect by default, so they work without flags; when
    that port is taken (a system already running, another demo), on a free port, and the line says
    why and which ``-e`` flag the other commands need. A one-off demo takes a free port, so that it
    never collides with a system running here."""
    if keep:
        try:
            router = open_router(listen=[preferred])
            endpoint = locators(router)[0]
            return router, (f"router listening on {endpoint}, where `hitl status`, `hitl pick` and `hitl teleop` "
                            f"connect by default")
        except zenoh.ZError as exc:   # the port is taken
            why = zenoh_message(exc)
        router = open_router(listen=["tcp/127.0.0.1:0"])
        endpoint = locators(router)[0]
        return router, (f"router listening on {endpoint}: the default {preferred} is taken ({why}); give the other "
                        f"commands `-e {endpoint}`, e.g. `hitl status -e {endpoint}`")
    router = open_router(listen=["tcp/127.0.0.1:0"])
    return router, f"router listening on {locators(router)[0]}"


def run_demo(keep: bool = False, robot: str = keys.DEFAULT_ROBOT, seed: int | None = None) -> int:
    """0 when the pick held the object, 1 otherwise (a service that did not come up included)."""
    processes = demo_processes()
    LOG_DIR.mkdir(parents=True, exist_ok=True)
    seed = int(np.random.default_rng().integers(0, 10_000)) if seed is None else seed
    router, where = open_demo_router(keep)
    with router:
        endpoint = locators(router)[0]
        print(f"{where}; logs in {LOG_DIR}", flush=True)
        print("PLAIN MODE (development only): plain TCP on loopback, no certificates, no access control; "
              "the deployed system uses mTLS and ACLs (deploy/README.md)", flush=True)
        # Every process is started before any is waited for, so their start-ups overlap.
        procs: dict[str, subprocess.Popen] = {}
        filling = fill_object_db()
        try:
            for name, (module, holds) in processes.items():
                log = open(LOG_DIR / f"{name}.log", "w")
                db = (["--set", f"object_db={OBJECT_DB}"] if "vision" in holds else []) + \
                     (["--set", f"known_objects_db={OBJECT_DB}"] if "sim" in holds else [])
                procs[name] = subprocess.Popen([sys.executable, "-m", *module, "-e", endpoint, "--set", f"robot={robot}",
                                                *db], stdout=log, stderr=subprocess.STDOUT)
            expected = {service for _, services in processes.values() for service in services}
            watch = ServiceWatch(router, robot)
            missing = watch.wait_for(expected, STARTUP_TIMEOUT_S)
            watch.close()
            for row in live_services(router, robot):
                print(f"  {row['service']:<13} alive on {row.get('machine', '?')}, version {row.get('version', '?')}, "
                      f"pid {row.get('pid', '?')}, up {row.get('uptime_s', 0):.1f} s, {row['status']}")
            if missing:
                print(f"not alive after {STARTUP_TIMEOUT_S:g} s: {', '.join(sorted(missing))} (see their logs)")
                return 1
            print(f"all {len(expected)} services alive in {len(procs)} processes")
            try:
                out, _ = filling.communicate(timeout=FILL_TIMEOUT_S)
                print(out.strip() if filling.returncode == 0 else f"filling the object database failed: {out.strip()}")
            except subprocess.TimeoutExpired:
                print(f"the object database was not filled within {FILL_TIMEOUT_S:g} s: `hitl pick --object` may "
                      f"answer not_found")
            ok = pick_in_random_scene(router, robot, seed)
            if keep:
                stop = threading.Event()
                for sig in (signal.SIGTERM, signal.SIGINT):
                    signal.signal(sig, lambda *_: stop.set())
                print(f"running; Ctrl-C stops. {where}", flush=True)
                stop.wait()
            return 0 if ok else 1
        finally:
            stop_processes([*procs.values(), filling])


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
