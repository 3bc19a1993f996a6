"""A lost link to the other machine is reported as that, not as the death of whichever of its
services' tokens went first. (deploy/twohost.py found it: the link to the GPU box cut mid-scan was
reported as "the detect service died during grasps", the GUI's event as "the vision service died
during the task".)

Two real routers linked as the two machines' are; the GPU box's services are stand-ins that hold
vision's and detect's tokens and a detect/grasps queryable that never answers. The GPU box's router
closes: both tokens go at once, as when the link is cut."""
from __future__ import annotations

import threading
import time
from concurrent.futures import Future

import pytest
import zenoh

from schemas import keys
from schemas.errors import Unavailable
from schemas.orchestrator import TaskRequest, WorkflowEvent
from schemas.vision import DetectRequest
from services.common.config import client_of
from services.common.router import locators, open_router
from services.orchestrator.remote import Remote
from services.orchestrator.workflow import Task, Workflow

GPU_SERVICES = ("vision", "detect")
GRASPS = DetectRequest(frame="hand/0000000000000000/000001", pixel_uv=(320.0, 240.0))


class GpuBox:
    """A router linked to the test router, and one client session of it per GPU-box service."""

    def __init__(self, router: str) -> None:
        self.router = open_router(listen=["tcp/127.0.0.1:0"], connect=[router])
        endpoint = locators(self.router)[0]
        self.sessions = {name: zenoh.open(client_of(endpoint)) for name in GPU_SERVICES}
        self.tokens = [s.liveliness().declare_token(keys.alive_key("demo", name)) for name, s in self.sessions.items()]
        self.pending: list = []   # the queries detect holds unanswered
        self.queryable = self.sessions["detect"].declare_queryable(keys.DETECT_GRASPS.key("demo"), self.pending.append)

    def close(self) -> None:
        for s in self.sessions.values():
            s.close()
        self.router.close()


@pytest.fixture
def gpu_box(router):
    box = GpuBox(router)
    yield box
    box.close()


@pytest.fixture
def remote(session, gpu_box):
    remote = Remote(session, "demo")
    assert not remote.watch.wait_for(set(GPU_SERVICES), 10.0), "the GPU box's tokens never arrived"
    yield remote
    remote.close()


def call_detect_until(remote: Remote, gpu_box: GpuBox, strike) -> BaseException:
    """detect/grasps through ``remote``; once detect holds the query, ``strike()``; the error raised."""
    outcome: Future = Future()

    def run() -> None:
        try:
            outcome.set_result(remote.call(keys.DETECT_GRASPS, GRASPS, 20.0, threading.Event()))
        except BaseException as exc:
            outcome.set_exception(exc)

    threading.Thread(target=run, daemon=True).start()
    deadline = time.monotonic() + 10
    while not gpu_box.pending and time.monotonic() < deadline:
        time.sleep(0.01)
    assert gpu_box.pending, "the query never reached detect"
    strike()
    return outcome.exception(timeout=10)


def test_the_link_to_the_gpu_box_lost_mid_call_is_reported_as_a_lost_link(remote, gpu_box):
    error = call_detect_until(remote, gpu_box, gpu_box.router.close)
    assert isinstance(error, Unavailable)
    assert error.message == ("the detect and vision services were lost at once during grasps: the link to their "
                             "machine is down (or the machine is)")
    assert error.detail["cause"] == "link_lost" and error.detail["lost"] == ["detect", "vision"]


def test_one_service_dying_alone_is_still_its_death(remote, gpu_box):
    error = call_detect_until(remote, gpu_box, gpu_box.sessions["detect"].close)
    assert isinstance(error, Unavailable)
    assert error.message == "the detect service died during grasps"


def test_the_task_fails_with_the_lost_link_and_the_gui_is_told_so(remote, gpu_box):
    events: list[WorkflowEvent] = []
    workflow = Workflow(remote, events.append)
    task = workflow.current = Task(1, TaskRequest(pixel_uv=(320.0, 240.0), auto_confirm=True))
    gpu_box.router.close()
    assert task.cancel.wait(5.0), "the task was not ended"
    assert "the detect and vision services were lost at once during the task: the link to their machine is down" \
        in str(task.failure)
    assert [e.message for e in events if e.status == "failed"] == [str(task.failure)]
