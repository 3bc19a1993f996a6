"""One task at a time, honestly, and checks before the arm moves (issue 14, items 4 and 5): over a
real router, on the simulated world, with motion and the orchestrator in this process."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from schemas import keys
from schemas.driver import ArmState
from schemas.errors import CallTimeout, ErrorCode, RemoteError
from schemas.motion import MotionStopReply, MotionStopRequest, ViewRequest
from schemas.orchestrator import TaskReply, TaskRequest
from services.common.client import call
from services.common.config import client_of
from services.common.service import Service
from services.common.topic import TopicLog
from services.motion.wiring import MotionConfig
from services.orchestrator.wiring import OrchestratorConfig

import services.motion.wiring as motion_wiring
import services.orchestrator.wiring as orchestrator_wiring

TASK = keys.ORCHESTRATOR_TASK.key("demo")


@pytest.fixture(scope="module")
def services(sim_endpoint, sim):
    """Motion and the orchestrator; vision, detect and refine are not needed before the scan ends."""
    running = []
    for wiring, name, config in ((motion_wiring, "motion", MotionConfig()),
                                 (orchestrator_wiring, "orchestrator", OrchestratorConfig())):
        service = Service(name, config, client_of(sim_endpoint))
        wiring.build(service)
        running.append(service.start())
    from services.common.watch import ServiceWatch
    watch = ServiceWatch(sim, "demo")
    assert not watch.wait_for({"motion", "orchestrator"}, 20.0)
    watch.close()
    yield running
    for service in reversed(running):
        service.close()


def travel_m(states: list[ArmState]) -> float:
    start = np.array(states[0].T_base_gripper.position_m)
    return max(float(np.linalg.norm(np.array(s.T_base_gripper.position_m) - start)) for s in states)


def test_a_pixel_outside_the_image_is_refused_before_the_scan(sim, services):
    """Issue 14: the task once scanned first (the arm moved) and answered an ok reply saying bad_request."""
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=1), ArmState, 60)
    log = TopicLog(sim, keys.ARM_STATE, "demo")
    try:
        log.wait_until(lambda s: True, 5)
        for pixel in ((5000.0, 10.0), (-1.0, 100.0), (100.0, 480.0)):
            with pytest.raises(RemoteError) as err:
                call(sim, TASK, TaskRequest(pixel_uv=pixel, auto_confirm=True), TaskReply, 60)
            assert err.value.code == ErrorCode.BAD_REQUEST and "outside the 640x480 image" in err.value.message
        log.wait_count(len(log.items) + 6, 5)
        states = list(log.items)
    finally:
        log.close()
    assert travel_m(states) < 1e-3 and not any(s.moving for s in states)


def test_20_simultaneous_tasks_one_runs_19_busy_at_once_and_nothing_runs_after_its_caller_left(sim, services):
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=1), ArmState, 60)  # the scan has far to go (180 deg)
    timeout_s = 3.0
    outcomes: list[tuple[str, float]] = []
    lock = threading.Lock()
    go = threading.Event()
    events = TopicLog(sim, keys.ORCHESTRATOR_EVENTS, "demo")

    def one() -> None:
        go.wait()
        t0 = time.monotonic()
        try:
            call(sim, TASK, TaskRequest(pixel_uv=(320.0, 240.0), auto_confirm=True), TaskReply, timeout_s)
            what = "ok"
        except RemoteError as exc:
            what = exc.code.value
        except CallTimeout:
            what = "caller_timeout"
        with lock:
            outcomes.append((what, time.monotonic() - t0))

    log = TopicLog(sim, keys.ARM_STATE, "demo")
    threads = [threading.Thread(target=one) for _ in range(20)]
    try:
        for t in threads:
            t.start()
        sent_at = time.monotonic()
        go.set()
        for t in threads:
            t.join(30)
        codes = sorted(what for what, _ in outcomes)
        assert codes.count("busy") == 19, codes
        assert all(seconds < 2.0 for what, seconds in outcomes if what == "busy"), outcomes  # at once
        # The one that ran: its caller gave up at its timeout (the 180-degree scan takes longer).
        assert [c for c in codes if c != "busy"] == ["caller_timeout"], codes
        # ... and the task stopped with its caller: the arm is still within a second of the timeout ...
        deadline = sent_at + timeout_s
        still = log.wait_until(lambda s: not s.moving and time.monotonic() > deadline, 5)
        stopped_at = time.monotonic()
        assert stopped_at - deadline < 1.5, f"the arm moved on {stopped_at - deadline:.2f} s after the caller left"
        assert any("caller stopped waiting" in e.message for e in events.items if e.status == "failed"), events.items
        # ... and nothing runs afterwards: a second of states (100 at 100 Hz) shows no motion.
        log.wait_count(len(log.items) + 101, 10)
        after = [s for s, t in zip(log.items, log.arrived_s) if t >= stopped_at]
        assert travel_m([still] + after) < 2e-3 and not any(s.moving for s in after)
        # The orchestrator is free again: the next task is served (here refused for its pixel), not busy.
        with pytest.raises(RemoteError) as err:
            call(sim, TASK, TaskRequest(pixel_uv=(5000.0, 1.0), auto_confirm=True), TaskReply, 30)
        assert err.value.code == ErrorCode.BAD_REQUEST
    finally:
        go.set()
        for t in threads:
            t.join(30)
        log.close()
        events.close()
        call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)


def test_a_cancel_stops_the_task_and_the_arm(sim, services):
    from schemas.orchestrator import CancelReply, CancelRequest

    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=1), ArmState, 60)
    outcome: dict = {}

    def task() -> None:
        try:
            outcome["reply"] = call(sim, TASK, TaskRequest(pixel_uv=(320.0, 240.0), auto_confirm=True), TaskReply, 60)
        except RemoteError as exc:
            outcome["error"] = exc

    log = TopicLog(sim, keys.ARM_STATE, "demo")
    worker = threading.Thread(target=task)
    try:
        worker.start()
        log.wait_until(lambda s: s.moving, 20)  # the scan is under way
        cancelled = call(sim, keys.ORCHESTRATOR_CANCEL.key("demo"), CancelRequest(), CancelReply, 5)
        assert cancelled.cancelled is not None
        log.wait_until(lambda s: not s.moving, 3)
        worker.join(20)
        assert outcome["error"].code == ErrorCode.STOPPED
    finally:
        worker.join(20)
        log.close()
