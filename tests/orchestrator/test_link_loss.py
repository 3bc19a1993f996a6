"""A lost link to the other machine is reported as that, not as the death of whichever of its
services' tokens went first. (deploy/twohost.py found it: the link to the GPU box cut mid-scan was
reported as "the detect service died during grasps", the GUI's event as "the vision service died
during the task".)

Two real routers linked as the two machines' are; the GPU box runs the real vision and detect
services (their wiring, in this process) on its own router. Closing that router takes both tokens
at once, as a cut link does; closing one service alone is its death."""
from __future__ import annotations

import threading

import pytest

from schemas.errors import Unavailable
from schemas.orchestrator import TaskRequest, WorkflowEvent
from services.common.config import client_of
from services.common.router import locators, open_router
from services.common.service import Service
from services.orchestrator.remote import Remote
from services.orchestrator.workflow import Task, Workflow

import services.detect.wiring as detect_wiring
import services.vision.wiring as vision_wiring

GPU_SERVICES = {"vision": (vision_wiring, vision_wiring.VisionConfig), "detect": (detect_wiring, detect_wiring.DetectConfig)}


class GpuBox:
    """A router linked to the test router, and the GPU box's services on it."""

    def __init__(self, router: str) -> None:
        self.router = open_router(listen=["tcp/127.0.0.1:0"], connect=[router])
        endpoint = locators(self.router)[0]
        self.services = {}
        for name, (wiring, config) in GPU_SERVICES.items():
            service = Service(name, config(), client_of(endpoint))
            wiring.build(service)
            self.services[name] = service.start()

    def close(self) -> None:
        for service in self.services.values():
            service.close()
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


def losses(remote: Remote, n: int) -> threading.Event:
    """Set once ``n`` services' tokens have gone."""
    gone, done = [], threading.Event()

    def on_lost(name: str) -> None:
        gone.append(name)
        if len(gone) >= n:
            done.set()

    remote.on_lost(on_lost)
    return done


def test_the_link_to_the_gpu_box_lost_is_reported_as_a_lost_link(remote, gpu_box):
    both = losses(remote, 2)
    gpu_box.router.close()
    assert both.wait(10.0), "the GPU box's tokens did not go"
    error = remote.loss("detect", "grasps")
    assert isinstance(error, Unavailable)
    assert error.message == ("the detect and vision services were lost at once during grasps: the link to their "
                             "machine is down (or the machine is)")
    assert error.detail["cause"] == "link_lost" and error.detail["lost"] == ["detect", "vision"]


def test_one_service_dying_alone_is_still_its_death(remote, gpu_box):
    one = losses(remote, 1)
    gpu_box.services["detect"].close()
    assert one.wait(10.0), "detect's token did not go"
    error = remote.loss("detect", "grasps")
    assert isinstance(error, Unavailable)
    assert error.message == "the detect service died during grasps"


def test_the_task_fails_with_the_lost_link_and_the_gui_is_told_so(remote, gpu_box):
    events: list[WorkflowEvent] = []
    workflow = Workflow(remote, events.append)
    task = workflow.current = Task(1, TaskRequest(pixel_uv=(320.0, 240.0), auto_confirm=True))
    gpu_box.router.close()
    assert task.cancel.wait(5.0), "the task was not ended"
    assert task.failed.is_set()
    assert "the detect and vision services were lost at once during the task: the link to their machine is down" \
        in str(task.failure)
    assert [e.message for e in events if e.status == "failed"] == [str(task.failure)]
