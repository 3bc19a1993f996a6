"""``make demo`` / ``hitl demo``: the main job on one machine.

It starts a router inside this process and every service as its own process (the simulated world
among them, as the camera and arm drivers), waits until all hold their liveliness tokens, lays out
a random scene, picks one object end to end through the workflow of Fig. 7.1 and prints the
result: the path taken, success, how much the object moved while the gripper closed, and the time
of each stage. The user's click is simulated: the centre of the chosen object in view pose 0's
image, taken from the simulator's ground truth (the only use of ground truth; no service sees it).
``--keep`` (``make demo``) then puts the object back, starts the operator console and prints its
address, and leaves everything running for the page, ``hitl pick`` and ``hitl teleop`` until Ctrl-C.

The processes are those of ``deploy/system.toml``, each with the settings file it reads there, all
on this machine.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import zenoh

from schemas import keys
from schemas.driver import ArmState
from schemas.errors import HitlError
from schemas.motion import ReleaseReply, ReleaseRequest, ViewRequest
from schemas.orchestrator import TaskRequest
from schemas.sim import GroundTruth, GroundTruthRequest, ObjectTruth, SimReset, SimScene
from services.common.client import call
from services.common.config import DEFAULT_ROUTER_ENDPOINT
from services.common.router import locators, open_router
from services.common.watch import ServiceWatch
from services.common.zerror import zenoh_message
from services.orchestrator.live import live_services
from services.orchestrator.pick import RELEASE_TIMEOUT_S, run_pick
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
#: Where the kept demo's console serves the page, when that port is free (else any free port).
CONSOLE_PORT = 8080
#: How long filling the database may take (s): about 5 s for DEMO_OBJECTS from empty, on 2 busy cores.
FILL_TIMEOUT_S = 120.0


def demo_processes(system: System | None = None) -> dict[str, tuple[list[str], tuple[str, ...]]]:
    """Every process of the system: its ``python -m`` arguments (settings file included) and the
    services it holds."""
    system = system or load_system()
    return {name: (entry.module_args(), entry.holds) for name, entry in system.services.items()}


def fill_object_db(db: Path = OBJECT_DB) -> subprocess.Popen:
    """Start filling ``db`` with DEMO_OBJECTS (in the simulator's process: the demo itself never
    imports the simulator)."""
    return subprocess.Popen([sys.executable, "-m", "services.sim", "known-objects", "--db", str(db),
                             "--objects", ",".join(DEMO_OBJECTS)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def scene_objects(seed: int) -> list[str]:
    """The demo's scene for ``seed``: three of :data:`DEMO_OBJECTS` (also ``hitl sim reset``'s default)."""
    return [str(name) for name in np.random.default_rng(seed).choice(DEMO_OBJECTS, size=3, replace=False)]


def simulated_click(session: zenoh.Session, robot: str) -> tuple[ObjectTruth, tuple[float, float], tuple[int, int]]:
    """Where the demo's user clicks (the simulated world only, ground truth for that alone): the
    object the hand camera sees largest now, the median pixel (u, v) of its mask, and the image's
    (height, width)."""
    truth = call(session, keys.SIM_GROUND_TRUTH.key(robot), GroundTruthRequest(with_mask=True), GroundTruth, 30)
    target = max(truth.objects, key=lambda o: np.count_nonzero(truth.instance_ids == o.instance_id))
    rows, cols = np.nonzero(truth.instance_ids == target.instance_id)
    return target, (float(np.median(cols)), float(np.median(rows))), truth.instance_ids.shape


def pick_in_random_scene(session: zenoh.Session, robot: str, seed: int) -> bool:
    """A seeded random scene; the user clicks an object in view 0's image; the workflow picks it."""
    objects = scene_objects(seed)
    call(session, keys.SIM_RESET.key(robot), SimReset(seed=seed, objects=objects), SimScene, 60)
    call(session, keys.MOTION_VIEW.key(robot), ViewRequest(index=0), ArmState, 60)
    target, pixel, _ = simulated_click(session, robot)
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


@dataclass
class RunningSystem:
    """The demo's router (a session of this process), its endpoint, the line that says how to
    reach it, and every service process, all alive."""

    session: zenoh.Session
    endpoint: str
    where: str
    robot: str
    procs: dict[str, subprocess.Popen]


@contextmanager
def running_system(log_dir: Path = LOG_DIR, robot: str = keys.DEFAULT_ROBOT, keep: bool = False,
                   object_db: Path | None = None, say: Callable[[str], None] = lambda text: None) -> Iterator[RunningSystem]:
    """A router and every process of deploy/system.toml on this machine, their logs in ``log_dir``,
    the known-object database ``object_db`` (default ``log_dir/objects``) filled with DEMO_OBJECTS;
    all are stopped when the block ends. RuntimeError when a service does not come up. Also used by
    the console's screenshots and browser tests, so they run the system exactly as the demo does."""
    processes = demo_processes()
    log_dir.mkdir(parents=True, exist_ok=True)
    object_db = object_db or log_dir / "objects"
    router, where = open_demo_router(keep)
    with router:
        endpoint = locators(router)[0]
        say(f"{where}; logs in {log_dir}")
        say("PLAIN MODE (development only): plain TCP on loopback, no certificates, no access control; "
            "the deployed system uses mTLS and ACLs (deploy/README.md)")
        # Every process is started before any is waited for, so their start-ups overlap.
        procs: dict[str, subprocess.Popen] = {}
        filling = fill_object_db(object_db)
        try:
            for name, (module, holds) in processes.items():
                log = open(log_dir / f"{name}.log", "w")
                db = (["--set", f"object_db={object_db}"] if "vision" in holds else []) + \
                     (["--set", f"known_objects_db={object_db}"] if "sim" in holds else [])
                procs[name] = subprocess.Popen([sys.executable, "-m", *module, "-e", endpoint, "--set", f"robot={robot}",
                                                *db], stdout=log, stderr=subprocess.STDOUT)
            expected = {service for _, services in processes.values() for service in services}
            watch = ServiceWatch(router, robot)
            missing = watch.wait_for(expected, STARTUP_TIMEOUT_S)
            watch.close()
            for row in live_services(router, robot):
                say(f"  {row['service']:<13} alive on {row.get('machine', '?')}, version {row.get('version', '?')}, "
                    f"pid {row.get('pid', '?')}, up {row.get('uptime_s', 0):.1f} s, {row['status']}")
            if missing:
                raise RuntimeError(f"not alive after {STARTUP_TIMEOUT_S:g} s: {', '.join(sorted(missing))} "
                                   f"(see their logs in {log_dir})")
            say(f"all {len(expected)} services alive in {len(procs)} processes")
            try:
                out, _ = filling.communicate(timeout=FILL_TIMEOUT_S)
                say(out.strip() if filling.returncode == 0 else f"filling the object database failed: {out.strip()}")
            except subprocess.TimeoutExpired:
                say(f"the object database was not filled within {FILL_TIMEOUT_S:g} s: `hitl pick --object` may "
                    f"answer not_found")
            yield RunningSystem(router, endpoint, where, robot, procs)
        finally:
            stop_processes([*procs.values(), filling])


def run_demo(keep: bool = False, robot: str = keys.DEFAULT_ROBOT, seed: int | None = None) -> int:
    """0 when the pick held the object, 1 otherwise (a service that did not come up included).
    Kept running, the object is put back down and the operator console serves the page."""
    seed = int(np.random.default_rng().integers(0, 10_000)) if seed is None else seed
    say = lambda text: print(text, flush=True)   # noqa: E731
    try:
        with running_system(LOG_DIR, robot, keep, OBJECT_DB, say) as system:
            ok = pick_in_random_scene(system.session, robot, seed)
            if not keep:
                return 0 if ok else 1
            if ok:
                put_back(system.session, robot)
            stop = threading.Event()
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: stop.set())
            with demo_console(system) as url:
                say(f"console: open {url}")
                say(f"running; Ctrl-C stops. {system.where}")
                stop.wait()
            return 0 if ok else 1
    except RuntimeError as exc:
        say(str(exc))
        return 1


def put_back(session: zenoh.Session, robot: str) -> None:
    """After the demo's pick: the object back where it was (``motion/release``), the camera at view
    pose 0, so that the page's first view shows the scene whole."""
    try:
        call(session, keys.MOTION_RELEASE.key(robot), ReleaseRequest(), ReleaseReply, RELEASE_TIMEOUT_S)
        call(session, keys.MOTION_VIEW.key(robot), ViewRequest(index=0), ArmState, 60)
    except HitlError as exc:
        print(f"the object could not be put back ({exc}); `hitl release` tries again", flush=True)


@contextmanager
def demo_console(system: RunningSystem) -> Iterator[str]:
    """``hitl console`` for the kept demo: on port CONSOLE_PORT when it is free, else on any."""
    from services.orchestrator.console.browser import console_process   # the web stack: only when kept

    log = LOG_DIR / "console.log"
    try:
        with console_process(system.endpoint, log, system.robot, port=CONSOLE_PORT) as url:
            yield url
            return
    except RuntimeError:   # the port is taken
        pass
    with console_process(system.endpoint, log, system.robot, port=0) as url:
        yield url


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
