"""The whole workflow over Zenoh on the simulated world: ``python -m bench.workflow``.

Every service runs as its own process through one router, as in ``make demo``. For a few seeded
scenes the user's click (the centre of an object in view 0, from ground truth) starts a task with
auto-confirm. Reported per stage, median over the picks: the click-to-refined-grasp latency is the
compute after the scan (detect + segment + fuse + refine: the scan itself is the arm travelling
between the two view poses at 0.25 m/s), and the whole pick. Anchors: 0.36-1.35 s of planning in
the dissertation; goal 300 ms or less on 2 cores (issue 7).
"""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import zenoh

from bench.common import row, write_results
from schemas import keys
from schemas.driver import ArmState
from schemas.motion import ViewRequest
from schemas.orchestrator import TaskReply, TaskRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.common.config import client_of
from services.common.router import locators, open_router
from services.common.watch import ServiceWatch
from services.orchestrator.demo import DEMO_PROCESSES, stop_processes

SCENES = [(["box_small", "mug"], 4), (["box_long", "can"], 5), (["bottle_small", "box_cube"], 6),
          (["cell_phone", "box_small"], 7)]
PLANNING_STAGES = ("detect", "segment", "fuse", "refine")


def main() -> None:
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        procs = [subprocess.Popen([sys.executable, "-m", *module, "-e", endpoint, "--set", "log_level=warning"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                 for module, _ in DEMO_PROCESSES.values()]
        try:
            with zenoh.open(client_of(endpoint)) as session:
                watch = ServiceWatch(session, keys.DEFAULT_ROBOT)
                missing = watch.wait_for({s for _, names in DEMO_PROCESSES.values() for s in names}, 60)
                watch.close()
                if missing:
                    raise SystemExit(f"not alive: {missing}")
                replies = [pick(session, objects, seed) for objects, seed in SCENES]
        finally:
            stop_processes(procs)
    rows = []
    per_stage: dict[str, list[float]] = {}
    for reply, total in replies:
        for s in reply.stages:
            per_stage.setdefault(s.stage, []).append(s.seconds)
    for stage, values in per_stage.items():
        rows.append(row(f"{stage} median", np.median(values) * 1e3, "ms", "", picks=len(values)))
    planning = [sum(s.seconds for s in reply.stages if s.stage in PLANNING_STAGES) for reply, _ in replies]
    rows.append(row("click-to-refined-grasp after the scan, median", np.median(planning) * 1e3, "ms",
                    "goal <= 300 ms; diss. 360-1350 ms"))
    rows.append(row("click-to-refined-grasp after the scan, max", np.max(planning) * 1e3, "ms", ""))
    rows.append(row("whole pick, median", np.median([t for _, t in replies]), "s", ""))
    rows.append(row("picks holding the object", sum(r.success for r, _ in replies), "of", f"{len(replies)} picks",
                    paths=[r.path for r, _ in replies]))
    write_results("workflow", rows, notes="every service its own process, one router, loopback; 2 cores shared")


def pick(session: zenoh.Session, objects: list[str], seed: int) -> tuple[TaskReply, float]:
    robot = keys.DEFAULT_ROBOT
    call(session, keys.SIM_RESET.key(robot), SimReset(seed=seed, objects=objects), SimScene, 60)
    call(session, keys.MOTION_VIEW.key(robot), ViewRequest(index=0), ArmState, 60)
    truth = call(session, keys.SIM_GROUND_TRUTH.key(robot), GroundTruthRequest(with_mask=True), GroundTruth, 30)
    rows, cols = np.nonzero(truth.instance_ids == 1)
    start = time.monotonic()
    reply = call(session, keys.ORCHESTRATOR_TASK.key(robot),
                 TaskRequest(pixel_uv=(float(np.median(cols)), float(np.median(rows))), auto_confirm=True), TaskReply, 300)
    return reply, time.monotonic() - start


if __name__ == "__main__":
    main()
