"""The whole workflow over Zenoh on the simulated world: ``python -m bench.workflow``.

Every service runs as its own process through one router, as in ``make demo``. For a few seeded
scenes the user's click (the centre of an object in view 0, from ground truth) starts a task with
auto-confirm. Reported per stage, median over the picks: the click-to-refined-grasp latency is the
wall time from the end of the scan to the refined grasp (the scan itself is the arm travelling
between the two view poses at 0.25 m/s; detect and segment run during it, on view 0's burst), the
planning compute summed over detect, segment, prepare, fuse and refine, and the whole pick. Anchors: 0.36-1.35 s of planning in
the dissertation; goal 300 ms or less on 2 cores (issue 7).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from typing import Iterator

import numpy as np
import zenoh

from bench.common import row, write_results
from schemas import keys
from schemas.driver import ArmState
from schemas.errors import RemoteError
from schemas.motion import ViewRequest
from schemas.orchestrator import TaskReply, TaskRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.common.config import client_of
from services.common.router import locators, open_router
from services.common.watch import ServiceWatch
from services.orchestrator.demo import demo_processes, stop_processes
from services.sim.world import scene_specs
from services.vision.known import ObjectDatabase, model_from_mesh
from services.vision.known.database import DB_ENV
from services.vision.known.grasps import axis_grasps
from services.sim.meshes import mesh_of_spec

#: (objects, seed): the user clicks object 1 (the first of the list).
SCENES = [(["box_small", "mug"], 4), (["box_long", "can"], 5), (["bottle_small", "box_cube"], 6),
          (["cell_phone", "box_small"], 7), (["box_cube", "bottle_small", "mug"], 8), (["can", "box_long"], 9),
          (["cup", "box_small"], 10), (["tennis_ball", "box_cube"], 11)]
#: Known-object picks: the database holds these scenes' objects (sizes drawn from the seed), the
#: task names object 1 without a pixel.
KNOWN_SCENES = [(["box_long", "mug"], 3), (["box_cube", "can"], 12)]
PLANNING_STAGES = ("detect", "segment", "prepare", "fuse", "refine")
#: Tries of the set-up's move to view pose 0 before a pick (the arm's state stream may pause on 2 busy cores).
SETUP_TRIES = 3


def main() -> None:
    database = tempfile.TemporaryDirectory(prefix="hitl-objects-")
    db = ObjectDatabase(database.name)
    for objects, seed in KNOWN_SCENES:
        spec = scene_specs(seed, objects)[0]
        model = model_from_mesh(mesh_of_spec(spec))
        db.add(f"{spec.name}_{seed}", model, grasps=axis_grasps(model))
    try:
        with running_services({**os.environ, DB_ENV: database.name}) as session:
            replies = [pick(session, objects, seed) for objects, seed in SCENES]
            known = [pick(session, objects, seed, name=f"{objects[0]}_{seed}") for objects, seed in KNOWN_SCENES]
    finally:
        database.cleanup()
    rows = []
    per_stage: dict[str, list[float]] = {}
    for reply, total in replies:
        for s in reply.stages:
            per_stage.setdefault(s.stage, []).append(s.seconds)
    for stage, values in per_stage.items():
        rows.append(row(f"{stage} median", np.median(values) * 1e3, "ms", "", picks=len(values)))
    after_scan = [refined_after_scan_s(reply) for reply, _ in replies]
    rows.append(row("click-to-refined-grasp after the scan, median", np.nanmedian(after_scan) * 1e3, "ms",
                    "goal <= 300 ms; diss. 360-1350 ms"))
    rows.append(row("click-to-refined-grasp after the scan, max", np.nanmax(after_scan) * 1e3, "ms", ""))
    planning = [sum(s.seconds for s in reply.stages if s.stage in PLANNING_STAGES) for reply, _ in replies]
    rows.append(row("planning compute (detect + segment + prepare + fuse + refine, summed), median", np.median(planning) * 1e3,
                    "ms", "diss. 360-1350 ms"))
    rows.append(row("whole pick, median", np.median([t for _, t in replies]), "s", ""))
    rows.append(row("picks holding the object", sum(r.success for r, _ in replies), "of", f"{len(replies)} picks",
                    paths=[r.path for r, _ in replies], misses=[m for m in map(miss, SCENES, replies) if m]))
    rows.append(row("known-object picks holding the object (by name, no pixel)", sum(r.success for r, _ in known), "of",
                    f"{len(known)} picks", paths=[r.path for r, _ in known],
                    misses=[m for m in map(miss, KNOWN_SCENES, known) if m]))
    rows.append(row("known-object locate median", np.median([s.seconds for r, _ in known for s in r.stages
                                                             if s.stage == "locate"]) * 1e3, "ms", "during the scan"))
    rows.append(row("known-object click-to-refined-grasp after the scan, median",
                    np.nanmedian([refined_after_scan_s(r) for r, _ in known]) * 1e3, "ms", "goal <= 300 ms"))
    write_results("workflow", rows, notes="every service its own process, one router, loopback; 2 cores shared")


@contextmanager
def running_services(env: dict[str, str] | None = None) -> Iterator[zenoh.Session]:
    """A router here and every process of deploy/system.toml, all alive; a client session to them."""
    processes = demo_processes()
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        procs = [subprocess.Popen([sys.executable, "-m", *module, "-e", endpoint, "--set", "log_level=warning"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
                 for module, _ in processes.values()]
        try:
            with zenoh.open(client_of(endpoint)) as session:
                watch = ServiceWatch(session, keys.DEFAULT_ROBOT)
                missing = watch.wait_for({s for _, names in processes.values() for s in names}, 60)
                watch.close()
                if missing:
                    raise SystemExit(f"not alive: {missing}")
                yield session
        finally:
            stop_processes(procs)


def refined_after_scan_s(reply: TaskReply) -> float:
    """Wall time from the end of the scan to the end of refinement (detect and segment run during the scan)."""
    at = {s.stage: s for s in reply.stages}
    if "refine" not in at:                   # path b2, or the task failed before
        return float("nan")
    scan_end = at["scan"].start_s + at["scan"].seconds
    return at["refine"].start_s + at["refine"].seconds - scan_end


def miss(scene: tuple[list[str], int], result: tuple[TaskReply, float]) -> str:
    reply = result[0]
    return "" if reply.success else f"{scene[0][0]} (seed {scene[1]}, path {reply.path}): {reply.message}"


def pick(session: zenoh.Session, objects: list[str], seed: int, name: str | None = None,
         placement: str = "random") -> tuple[TaskReply, float]:
    robot = keys.DEFAULT_ROBOT
    call(session, keys.SIM_RESET.key(robot), SimReset(seed=seed, objects=objects, placement=placement), SimScene, 60)
    for attempt in range(SETUP_TRIES):
        try:   # the scene's set-up, not the task: on busy cores the sim's state stream can pause
            call(session, keys.MOTION_VIEW.key(robot), ViewRequest(index=0), ArmState, 60)
            break
        except RemoteError as exc:
            if exc.code not in ("unavailable", "timeout") or attempt == SETUP_TRIES - 1:
                raise
    truth = call(session, keys.SIM_GROUND_TRUTH.key(robot), GroundTruthRequest(with_mask=True), GroundTruth, 30)
    rows, cols = np.nonzero(truth.instance_ids == 1)
    start = time.monotonic()
    request = (TaskRequest(object_name=name, auto_confirm=True) if name else
               TaskRequest(pixel_uv=(float(np.median(cols)), float(np.median(rows))), auto_confirm=True))
    try:
        reply = call(session, keys.ORCHESTRATOR_TASK.key(robot), request, TaskReply, 300)
    except RemoteError as exc:   # a failed task is a typed error reply (issue 14): a miss, with its reason
        reply = TaskReply(task_id=int(exc.detail.get("task_id", 0)), path=exc.detail.get("path", "none"), success=False,
                          message=str(exc), stages=[])
    return reply, time.monotonic() - start


if __name__ == "__main__":
    main()
