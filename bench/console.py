"""The operator console: how long after a workflow event is published the page shows it.

    python -m bench.console          (or: make bench-console)

A router in this process, ``hitl console`` as its own process, and Debian's Chromium (Playwright)
with the page open, all on this machine. This process publishes workflow events on
``orchestrator/events`` as the orchestrator would, each stamped with the wall clock when it is
published, one at a time (each waits for the page, so none queues behind another), of the kinds
and sizes a real task sends: a stage started (a few hundred bytes), the scan's view, a
segmentation done with its 640x480 mask, a fusion done with a 6,000-point object and a
40,000-point scene, and a refinement awaiting confirmation with both grasps and their collision
boxes. The page records the wall clock when the WebSocket message arrives (``received``: the
console's share), when its handler has updated the page (``shown``) and at the next animation
frame after it (``painted``). The same clock on both sides: one machine.
Then the whole run again with two CPU burners on the 2 cores.
Goal (issue 15): the page updates within 100 ms of an event on the same machine.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import zenoh

from bench.common import row, write_results
from bench.load import burners
from schemas import codec, keys
from schemas.geometry import FRAME_BASE, FRAME_CAMERA, FRAME_GRIPPER, Pose
from schemas.grasp import Grasp
from schemas.orchestrator import TaskView, WorkflowEvent
from schemas.sensing import Intrinsics, PointCloud
from services.common.router import locators, open_router
from services.orchestrator.console.browser import chromium, console_process
from services.refine.wiring import collision_boxes_in_base

ROBOT = keys.DEFAULT_ROBOT
REPEATS = 40           # events of each kind per pass
LOG = Path(__file__).resolve().parents[1] / "run" / "bench-console.log"


def sample_events(task_id: int, rng: np.random.Generator) -> dict[str, WorkflowEvent]:
    """One event of each kind, sized as a task on the simulated world sends them."""
    K = Intrinsics(width_px=640, height_px=480, fx_px=615.0, fy_px=615.0, cx_px=320.0, cy_px=240.0)
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])    # looking straight down from 0.5 m
    T_base_cam[:3, 3] = [0.5, 0.0, 0.5]
    view = TaskView(frame_id="hand/bench/0", intrinsics=K, T_base_cam=Pose.from_matrix(T_base_cam, FRAME_BASE, FRAME_CAMERA))
    mask = np.zeros((480, 640), bool)
    mask[200:300, 260:380] = True
    def cloud(n: int, spread: float) -> PointCloud:
        return PointCloud(frame=FRAME_BASE, points_m=(rng.normal(0, spread, (n, 3)) + [0.5, 0, 0.05]).astype(np.float32))
    T_grasp = np.eye(4)
    T_grasp[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_grasp[:3, 3] = [0.5, 0.0, 0.06]
    grasp = Grasp(pose=Pose.from_matrix(T_grasp, FRAME_BASE, FRAME_GRIPPER), width_m=0.05, score=0.9)
    boxes = collision_boxes_in_base(T_grasp)
    common = {"task_id": task_id, "path": "a"}
    return {
        "stage started": WorkflowEvent(stage="detect", status="started", **common),
        "scan view": WorkflowEvent(stage="scan", status="progress", view=view, message="view 0 captured", **common),
        "mask 640x480": WorkflowEvent(stage="segment", status="done", mask=mask, name="box", message="box", **common),
        "clouds 6k + 40k points": WorkflowEvent(stage="fuse", status="done", cloud=cloud(6000, 0.02),
                                                scene=cloud(40000, 0.1), **common),
        "grasps + boxes": WorkflowEvent(stage="confirm", status="awaiting_confirm", initial=grasp, refined=grasp,
                                        boxes_initial=boxes, boxes_refined=boxes, **common),
    }


def one_pass(page, publisher, first_task: int) -> dict[str, list[tuple[float, float, float]]]:
    """Publish every kind REPEATS times; (received, shown, painted) - published in ms for each."""
    rng = np.random.default_rng(0)
    delays: dict[str, list[tuple[float, float, float]]] = {}
    for n in range(REPEATS):
        task = first_task + n
        for kind, event in sample_events(task, rng).items():
            key = f"{task}/{event.stage}/{event.status}"
            published = time.time()
            publisher.put(codec.encode(event.model_copy(update={"stamp_s": published})))
            page.wait_for_function(f"window.consoleState.lastEventAt['{key}'] && "
                                   f"window.consoleState.lastEventAt['{key}'].painted_ms", timeout=10_000)
            seen = page.evaluate(f"window.consoleState.lastEventAt['{key}']")
            delays.setdefault(kind, []).append((seen["received_ms"] - published * 1e3, seen["shown_ms"] - published * 1e3,
                                                seen["painted_ms"] - published * 1e3))
    return delays


def main() -> int:
    LOG.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        with console_process(endpoint, LOG) as url, chromium() as browser:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(url)
            page.wait_for_function("window.consoleState.ws && window.consoleState.ws.readyState === 1")
            publisher = router.declare_publisher(keys.ORCHESTRATOR_EVENTS.key(ROBOT),
                                                 congestion_control=zenoh.CongestionControl.BLOCK)
            one_pass(page, publisher, 1)   # warm-up: JIT, first PNG encodes
            for load, task0 in (("idle", 1000), ("two CPU burners", 2000)):
                if load == "idle":
                    delays = one_pass(page, publisher, task0)
                else:
                    with burners(2):
                        delays = one_pass(page, publisher, task0)
                for kind, pairs in delays.items():
                    received, shown, painted = np.array(pairs).T
                    for what, values in (("received", received), ("shown", shown), ("painted", painted)):
                        rows.append(row(f"{load}: {kind}: {what}, p95", np.percentile(values, 95), "ms", "<= 100 ms (issue 15)",
                                        median_ms=float(np.median(values)),
                                        max_ms=float(values.max()),
                                        n=int(values.size)))
            publisher.undeclare()
    write_results("console", rows, notes=f"{REPEATS} events of each kind per pass, one at a time; publish -> the page's "
                                         "handler done (shown) and -> its next animation frame (painted); wall clock, "
                                         "one machine; Debian Chromium headless via Playwright; 2 cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
