"""The system on a busy computer: ``python -m bench.load`` (``make bench-load``).

Two CPU-burning processes (``while True: pass``, default priority) occupy both cores the whole time.

1. The arm-state stream: the simulated world alone, publishing its frames (``camera_fps`` 2) and
   answering a 5-frame capture burst every second (from another process); every ``arm/state`` arrival is timed for
   ``--state-s`` seconds. Reported: the largest gap between arrivals, its 99th percentile, the
   rate, and the largest gap against ``state_silence_s`` (motion's silence limit).
2. 20 picks through every service (each its own process, one router, as in ``make demo``): each
   task must complete, that is end in a typed reply with its grasp outcome, whatever that outcome;
   a task that ends in an error of the system (a silent arm-state stream, a timeout, a service
   gone) is a failure of the harness.

``--state-only`` skips the picks; ``--picks N`` changes their number; ``--code DIR`` runs the
simulated world from another checkout (to measure the code before a change the same way).
Results: ``bench/results/load.json``.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import zenoh

from bench.common import row, write_results
from schemas import keys
from schemas.driver import CaptureRequest, RGBDBurst
from schemas.errors import Unavailable
from services.common.client import call
from services.common.config import client_of
from services.common.router import locators, open_router
from services.common.watch import ServiceWatch
from services.motion.arm import STATE_SILENCE_S
from services.orchestrator.demo import demo_processes, stop_processes

REPO = Path(__file__).resolve().parents[1]
ROBOT = keys.DEFAULT_ROBOT
LOG = REPO / "run" / "bench-load.log"   # the services' stderr
#: The picks: (objects, seed), the user clicks object 1; the workflow bench's scenes, repeated.
SCENES = [(["box_small", "mug"], 4), (["box_long", "can"], 5), (["bottle_small", "box_cube"], 6),
          (["cell_phone", "box_small"], 7), (["box_cube", "bottle_small", "mug"], 8), (["can", "box_long"], 9),
          (["cup", "box_small"], 10), (["tennis_ball", "box_cube"], 11)]


@contextlib.contextmanager
def burners(n: int = 2) -> Iterator[list[subprocess.Popen]]:
    """``n`` processes that each keep one core busy until the block ends."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait()


class Arrivals:
    """Wall time of every ``arm/state`` sample, and its stamp."""

    def __init__(self, session: zenoh.Session) -> None:
        self.at: list[float] = []
        self._sub = session.declare_subscriber(keys.ARM_STATE.key(ROBOT), lambda s: self.at.append(time.monotonic()))

    def close(self) -> None:
        self._sub.undeclare()

    def gaps(self) -> np.ndarray:
        return np.diff(np.asarray(self.at)) if len(self.at) > 1 else np.zeros(0)


def start(module: list[str], endpoint: str, code: Path = REPO) -> subprocess.Popen:
    LOG.parent.mkdir(exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(code)}
    return subprocess.Popen([sys.executable, "-m", *module, "-e", endpoint, "--set", "log_level=warning"],
                            stdout=subprocess.DEVNULL, stderr=LOG.open("ab"), env=env, cwd=code)


def wait_alive(session: zenoh.Session, names: set[str], timeout_s: float = 120) -> None:
    watch = ServiceWatch(session, ROBOT)
    try:
        missing = watch.wait_for(names, timeout_s)
    finally:
        watch.close()
    if missing:
        raise SystemExit(f"not alive after {timeout_s:g} s: {sorted(missing)}")


def first_capture(session: zenoh.Session, timeout_s: float = 20.0) -> None:
    """The first capture, retried while the camera's queryable is still on its way to the router."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            call(session, keys.camera_capture().key(ROBOT), CaptureRequest(n_frames=1), RGBDBurst, 60)
            return
        except Unavailable:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def burst_loop(endpoint: str, seconds: float) -> int:
    """A 5-frame capture (the vision's voting burst) every second for ``seconds``; prints how many."""
    bursts = 0
    with zenoh.open(client_of(endpoint)) as session:
        first_capture(session)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            call(session, keys.camera_capture().key(ROBOT), CaptureRequest(n_frames=5), RGBDBurst, 60)
            bursts += 1
            time.sleep(1.0)   # a bench pacing its load, not a test waiting on an event
    print(bursts)
    return 0


def state_stream(seconds: float, code: Path) -> list[dict]:
    """The arm-state stream of the simulated world alone, while it renders, under two burners."""
    sim_module = demo_processes()["sim"][0]
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        proc = start(sim_module, endpoint, code)
        try:
            with zenoh.open(client_of(endpoint)) as session:
                wait_alive(session, {"arm", "camera"})
                with burners(2):
                    arrivals = Arrivals(session)
                    # The bursts come from another process: decoding 30 frames here would hold this
                    # process's GIL and delay the arrivals being timed.
                    loader = subprocess.run([sys.executable, "-m", "bench.load", "--burst-loop", endpoint,
                                             "--state-s", str(seconds)], capture_output=True, text=True)
                    arrivals.close()
                    if loader.returncode:
                        raise SystemExit(f"the capture bursts failed: {loader.stderr[-2000:]}")
                    bursts = int(loader.stdout.split()[-1])
        finally:
            stop_processes([proc])
    gaps = arrivals.gaps()
    label = "this checkout" if code == REPO else str(code)
    return [
        row(f"arm/state largest gap under load ({label})", gaps.max() * 1e3, "ms",
            f"motion's silence limit {STATE_SILENCE_S * 1e3:.0f} ms", samples=len(arrivals.at), bursts=bursts),
        row(f"arm/state 99th-percentile gap under load ({label})", np.percentile(gaps, 99) * 1e3, "ms", "10 ms period"),
        row(f"arm/state rate under load ({label})", len(gaps) / max(arrivals.at[-1] - arrivals.at[0], 1e-9), "Hz",
            "100 Hz"),
        row(f"arm/state gaps over 100 ms ({label})", int(np.sum(gaps > 0.1)), "count", ""),
    ]


def picks_under_load(n: int) -> list[dict]:
    """``n`` picks through every service, two burners running."""
    from bench.workflow import pick

    processes = demo_processes()
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        procs = [start(module, endpoint) for module, _ in processes.values()]
        outcomes: list[dict] = []
        try:
            with zenoh.open(client_of(endpoint)) as session:
                wait_alive(session, {s for _, names in processes.values() for s in names})
                with burners(2):
                    arrivals = Arrivals(session)
                    for i in range(n):
                        objects, seed = SCENES[i % len(SCENES)]
                        seed += 100 * (i // len(SCENES))
                        started = time.monotonic()
                        try:
                            reply, _ = pick(session, objects, seed)
                            outcomes.append({"seed": seed, "objects": objects, "completed": True, "path": reply.path,
                                             "holding": reply.success, "message": reply.message,
                                             "seconds": round(time.monotonic() - started, 2)})
                        except Exception as exc:  # the harness records every failure and goes on
                            outcomes.append({"seed": seed, "objects": objects, "completed": False,
                                             "error": f"{type(exc).__name__}: {exc}",
                                             "seconds": round(time.monotonic() - started, 2)})
                        print(f"pick {i + 1}/{n}: {outcomes[-1]}", flush=True)
                    arrivals.close()
        finally:
            stop_processes(procs)
    gaps = arrivals.gaps()
    completed = sum(o["completed"] for o in outcomes)
    return [
        row("picks completed under load (grasp outcome aside)", completed, "of", f"{n} picks", outcomes=outcomes),
        row("picks holding the object under load", sum(o.get("holding", False) for o in outcomes), "of", f"{n} picks"),
        row("pick wall time under load, median", np.median([o["seconds"] for o in outcomes]), "s", ""),
        row("arm/state largest gap during the picks", gaps.max() * 1e3, "ms",
            f"motion's silence limit {STATE_SILENCE_S * 1e3:.0f} ms"),
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.load", description=__doc__.split("\n\n")[0])
    p.add_argument("--state-s", type=float, default=30.0, help="seconds of arm-state stream to time")
    p.add_argument("--picks", type=int, default=20)
    p.add_argument("--state-only", action="store_true")
    p.add_argument("--code", type=Path, default=REPO, help="checkout whose simulated world is measured")
    p.add_argument("--burst-loop", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.burst_loop:
        return burst_loop(args.burst_loop, args.state_s)
    rows = state_stream(args.state_s, args.code.resolve())
    if not args.state_only:
        rows += picks_under_load(args.picks)
    write_results("load" if not args.state_only else "load_state", rows,
                  notes="two CPU burners on 2 shared cores; every service its own process, one router, loopback")
    return 0 if args.state_only or rows[4]["value"] == args.picks else 1


if __name__ == "__main__":
    sys.exit(main())
