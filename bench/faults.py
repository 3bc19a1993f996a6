"""Faults mid-pick: ``python -m bench.faults`` (``make bench-faults``).

Every service its own process, one router, as in ``make demo``. For each fault: a pick starts, and
while the arm scans (its state says it moves) the fault strikes: kill -9 of one service's process
(vision, detect, refine, motion, the orchestrator, the simulated world), or the router closed and
opened again on the same port. Measured: how long until the task reports it (the task's reply or
error at the caller), how long until the arm is still, how long until the service is back (here
the harness restarts the process, as the supervisor does), and whether the next pick completes.
Results: ``bench/results/faults.json``. Not covered here: cutting the link between the two hosts
(the two-host deploy in network namespaces is deploy/'s).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from bench.common import row, write_results
from bench.load import start, wait_alive
from schemas import codec, keys
from schemas.driver import ArmState
from schemas.errors import HitlError
from schemas.motion import ViewRequest
from schemas.orchestrator import TaskReply, TaskRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.common.config import client_of
from services.common.router import open_router
from services.orchestrator.demo import demo_processes, stop_processes
from services.orchestrator.pick import call_while_alive

ROBOT = keys.DEFAULT_ROBOT
FAULTS = ("detect", "vision", "refine", "motion", "orchestrator", "sim", "router")
SCENE = (["box_small", "mug"], 4)


class Arm:
    """The latest arm state and when it last moved."""

    def __init__(self, session: zenoh.Session) -> None:
        self.moving = threading.Event()
        self.still_at: float | None = None
        self._sub = session.declare_subscriber(keys.ARM_STATE.key(ROBOT), self._on)

    def _on(self, sample) -> None:
        s = codec.decode(sample.payload.to_bytes(), ArmState)
        if s.moving:
            self.moving.set()
            self.still_at = None
        elif self.moving.is_set() and self.still_at is None:
            self.still_at = time.monotonic()

    def close(self) -> None:
        self._sub.undeclare()


def click(session: zenoh.Session) -> tuple[float, float]:
    objects, seed = SCENE
    call(session, keys.SIM_RESET.key(ROBOT), SimReset(seed=seed, objects=objects), SimScene, 60)
    call(session, keys.MOTION_VIEW.key(ROBOT), ViewRequest(index=0), ArmState, 60)
    ids = call(session, keys.SIM_GROUND_TRUTH.key(ROBOT), GroundTruthRequest(with_mask=True), GroundTruth, 30).instance_ids
    rows, cols = np.nonzero(ids == 1)
    call(session, keys.MOTION_VIEW.key(ROBOT), ViewRequest(index=1), ArmState, 60)  # the scan has far to go
    return float(np.median(cols)), float(np.median(rows))


def task(session: zenoh.Session, pixel) -> TaskReply:
    return call_while_alive(session, ROBOT, "orchestrator", keys.ORCHESTRATOR_TASK.key(ROBOT),
                            TaskRequest(pixel_uv=pixel, auto_confirm=True), TaskReply, 300)


def retry(fn, timeout_s: float = 60.0):
    """``fn()`` again while the system is still coming back (a restarted service, a router)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return fn()
        except HitlError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def one_fault(fault: str, session: zenoh.Session, procs: dict, endpoint: str, router_box: list) -> dict:
    processes = demo_processes()
    pixel = retry(lambda: click(session))
    arm = Arm(session)
    outcome: dict = {}

    def run() -> None:
        try:
            reply = task(session, pixel)
            outcome.update(report=f"reply: success={reply.success} {reply.message}")
        except HitlError as exc:
            outcome.update(report=f"error: {exc.message}")
        outcome["at"] = time.monotonic()

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    if not arm.moving.wait(60):
        return {"fault": fault, "error": "the arm never moved"}
    struck = time.monotonic()
    if fault == "router":
        router_box[0].close()
        router_box[0] = open_router(listen=[endpoint])
    else:
        os.kill(procs[fault].pid, signal.SIGKILL)
        procs[fault].wait()
    worker.join(60)
    deadline = time.monotonic() + 5.0
    while arm.still_at is None and time.monotonic() < deadline:   # the stop may follow the report
        time.sleep(0.01)
    result = {"fault": fault, "report": outcome.get("report"),
              "reported_s": round(outcome["at"] - struck, 3) if "at" in outcome else None,
              "arm_still_s": round(arm.still_at - struck, 3) if arm.still_at else None}
    arm.close()
    back_start = time.monotonic()
    if fault != "router":
        procs[fault] = start(processes[fault][0], endpoint)
    wait_alive(session, {s for _, names in processes.values() for s in names}, 120)
    result["back_s"] = round(time.monotonic() - back_start, 2)
    try:
        reply = retry(lambda: task(session, retry(lambda: click(session))))
        result["next_pick"] = f"success={reply.success} {reply.message}"
        result["next_pick_completed"] = True
    except HitlError as exc:
        result["next_pick"], result["next_pick_completed"] = f"error: {exc.message}", False
    print(result, flush=True)
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.faults", description=__doc__.split("\n\n")[0])
    p.add_argument("--faults", default=",".join(FAULTS), help=f"comma-separated, of {', '.join(FAULTS)}")
    args = p.parse_args(argv)
    processes = demo_processes()
    port = 17447 + os.getpid() % 1000
    endpoint = f"tcp/127.0.0.1:{port}"
    router_box = [open_router(listen=[endpoint])]
    procs = {name: start(module, endpoint) for name, (module, _) in processes.items()}
    results = []
    try:
        with zenoh.open(client_of(endpoint)) as session:
            wait_alive(session, {s for _, names in processes.values() for s in names}, 120)
            for fault in args.faults.split(","):
                results.append(one_fault(fault, session, procs, endpoint, router_box))
    finally:
        stop_processes(list(procs.values()))
        router_box[0].close()
    rows = [row(f"{r['fault']}: reported after", r.get("reported_s") or float("nan"), "s", "goal < 1 s", **r)
            for r in results]
    rows.append(row("next pick completed after the fault", sum(bool(r.get("next_pick_completed")) for r in results),
                    "of", f"{len(results)} faults"))
    write_results("faults", rows, notes="every service its own process, one router, loopback; the harness "
                                        "restarts a killed process as the supervisor does")
    return 0


if __name__ == "__main__":
    sys.exit(main())
