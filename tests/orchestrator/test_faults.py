"""Faults mid-pick over a real router (issue 14, item 7): kill -9 of the orchestrator is reported as
its death within 1 s, the arm stops, and once it is back the next pick succeeds. (kill -9 of detect:
tests/orchestrator/test_workflow.py; the whole fault matrix: ``python -m bench.faults``.)"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from schemas import keys
from schemas.driver import ArmState
from schemas.errors import Unavailable
from schemas.motion import MotionStopReply, MotionStopRequest, ViewRequest
from schemas.orchestrator import TaskReply, TaskRequest
from services.common.client import call
from services.common.config import client_of
from services.common.service import Service
from services.common.topic import TopicLog
from services.orchestrator.pick import call_while_alive
from tests.conftest import REPO, wait_for_token
from tests.orchestrator.test_workflow import object_db, scene_and_click  # noqa: F401 (a fixture)

import services.refine.wiring as refine_wiring
import services.vision.wiring as vision_wiring


def start(name: str, endpoint: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", f"services.{name}", "-e", endpoint], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def system(sim_endpoint, sim, object_db):  # noqa: F811
    """Vision and refine in this process; detect, motion and the orchestrator as processes of their
    own (motion beside vision in one process would share its GIL with vision's compute, and its
    arm-state subscriber could then fall silent on a busy machine, which a deployment never does)."""
    running = []
    for name, wiring, config in (("vision", vision_wiring, vision_wiring.VisionConfig(object_db=object_db)),
                                 ("refine", refine_wiring, refine_wiring.RefineConfig())):
        service = Service(name, config, client_of(sim_endpoint))
        wiring.build(service)
        running.append(service.start())
    procs = {name: start(name, sim_endpoint) for name in ("detect", "motion", "orchestrator")}
    for name in procs:
        wait_for_token(sim, keys.alive_key("demo", name), present=True, timeout_s=90)
    yield procs
    for proc in procs.values():
        proc.kill()
        proc.wait()
    for service in reversed(running):
        service.close()


def task(sim, pixel) -> TaskReply:
    return call_while_alive(sim, "demo", "orchestrator", keys.ORCHESTRATOR_TASK.key("demo"),
                            TaskRequest(pixel_uv=pixel, auto_confirm=True), TaskReply, 300)


def test_kill_9_of_the_orchestrator_mid_pick_is_reported_as_its_death_and_the_arm_stops(sim, sim_endpoint, system):
    pixel = scene_and_click(sim, ["box_small"], seed=7)
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=1), ArmState, 60)  # so the scan has far to go
    arm = TopicLog(sim, keys.ARM_STATE, "demo")
    outcome: dict = {}

    def run() -> None:
        try:
            outcome["reply"] = task(sim, pixel)
        except Unavailable as exc:
            outcome["error"], outcome["at"] = exc, time.monotonic()

    worker = threading.Thread(target=run)
    try:
        worker.start()
        arm.wait_until(lambda s: s.moving, 30)  # the scan is under way
        killed_at = time.monotonic()
        os.kill(system["orchestrator"].pid, signal.SIGKILL)
        worker.join(10)
        assert "error" in outcome, f"no error: {outcome}"
        assert "the orchestrator died" in outcome["error"].message
        assert outcome["at"] - killed_at < 1.0
        stopped = arm.wait_until(lambda s: not s.moving, 3)
        assert stopped.mode == "idle"
    finally:
        worker.join(30)
        arm.close()
        call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)
    # Back (a supervisor restarts it; here the test does), the next pick succeeds.
    system["orchestrator"].wait()
    system["orchestrator"] = start("orchestrator", sim_endpoint)
    wait_for_token(sim, keys.alive_key("demo", "orchestrator"), present=True, timeout_s=90)
    reply = task(sim, scene_and_click(sim, ["box_small"], seed=7))
    assert reply.success, reply.message
