"""`make up` / `make down`: both machines' supervisors on this one, restart on failure, a whole
pick under mutual TLS and the access control, no leftovers."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time

import pytest
import zenoh

from schemas import keys
from schemas.driver import ArmState, CaptureRequest, FramesRequest, RGBDBurst
from schemas.motion import ViewRequest
from schemas.orchestrator import TaskReply, TaskRequest
from schemas.vision import ObjectsReply, ObjectsRequest
from schemas.errors import CallTimeout, Unavailable
from schemas.service import Health, HealthRequest
from services.common.client import call
from services.common.config import client_of
from services.common.security import Credentials
from services.orchestrator.demo import simulated_click
from services.orchestrator.system import load_system
from tests.conftest import REPO, free_port, wait_for_token

SYSTEM = load_system()  # deploy/system.toml: which program runs where and which services it holds
PROGRAMS = {m: tuple(SYSTEM.on(m)) for m in SYSTEM.machines}
HELD = {m: tuple(s for e in SYSTEM.on(m).values() for s in e.holds) for m in SYSTEM.machines}
GPU_BOX_SERVICES = HELD["gpu-box"]
WHEELCHAIR_SERVICES = HELD["wheelchair"]


def program_pids(env: dict, machine: str) -> dict[str, int]:
    out = subprocess.run(["bash", "deploy/supervise.sh", machine, "status", "--loopback"], cwd=REPO, env=env,
                         capture_output=True, text=True).stdout
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\S+)\s+RUNNING\s+pid (\d+)", out, re.M)}


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def health_soon(session, name: str, timeout_s: float = 10.0) -> Health:
    """The service's health, retried while its query is still propagating through the two routers."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return call(session, keys.health(name).key("demo"), HealthRequest(), Health)
        except (Unavailable, CallTimeout):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def pick_under_access_control(session) -> None:
    """A whole pick through both routers with mutual TLS and the ACL on: every query each process
    sends on the way (the orchestrator's, detect's, vision's, motion's) must be among its ``calls``
    in system.toml, or the router drops it and the task fails. Then what the operator's command
    line and console ask besides (frames by id, the object list)."""
    robot = "demo"
    call(session, keys.MOTION_VIEW.key(robot), ViewRequest(index=0), ArmState, 60)
    _, pixel, _ = simulated_click(session, robot)
    reply = call(session, keys.ORCHESTRATOR_TASK.key(robot), TaskRequest(pixel_uv=pixel, auto_confirm=True), TaskReply, 240)
    assert reply.path in ("a", "b1") and [s.stage for s in reply.stages][-1] == "execute", reply
    frame = call(session, keys.camera_capture().key(robot), CaptureRequest(n_frames=1), RGBDBurst, 30).frames[0]
    again = call(session, keys.camera_frames_by_id().key(robot), FramesRequest(frame_ids=[frame.frame_id]), RGBDBurst, 30)
    assert again.frames[0].frame_id == frame.frame_id
    call(session, keys.VISION_OBJECTS.key(robot), ObjectsRequest(), ObjectsReply, 10)


@pytest.fixture
def env(tmp_path):
    gpu, wheelchair = free_port(), free_port()
    return {**os.environ, "HITL_GPU_BOX_PORT": str(gpu), "HITL_WHEELCHAIR_PORT": str(wheelchair),
            "HITL_RUN_ROOT": str(tmp_path / "run"), "HITL_PKI": str(tmp_path / "pki")}


def test_up_restart_down(env, tmp_path):
    make = lambda target: subprocess.run(["make", "-s", target], cwd=REPO, env=env, capture_output=True, text=True,
                                         timeout=120)
    up = make("up")
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        pids = {m: program_pids(env, m) for m in ("gpu-box", "wheelchair")}
        assert set(pids["gpu-box"]) == {"router", *PROGRAMS["gpu-box"]}
        assert set(pids["wheelchair"]) == {"router", *PROGRAMS["wheelchair"]}
        supervisors = [int((tmp_path / "run" / m / "supervisord.pid").read_text()) for m in ("gpu-box", "wheelchair")]

        # Seen from the wheelchair router, the GPU box's services are there too: the routers are linked
        # (over mutual TLS: the operator's certificate, made by supervise.sh on the first `up`).
        operator = Credentials(tmp_path / "pki", "operator")
        with zenoh.open(client_of(f"tls/localhost:{env['HITL_WHEELCHAIR_PORT']}", operator)) as session:
            for name in GPU_BOX_SERVICES + WHEELCHAIR_SERVICES:
                wait_for_token(session, keys.alive_key("demo", name), present=True, timeout_s=30)

            victim = pids["wheelchair"]["refine"]
            os.kill(victim, signal.SIGKILL)
            wait_for_token(session, keys.alive_key("demo", "refine"), present=False, timeout_s=5)
            wait_for_token(session, keys.alive_key("demo", "refine"), present=True, timeout_s=30)
            health = health_soon(session, "refine")
            assert health.pid != victim and alive(health.pid)
            pick_under_access_control(session)
        every_pid = [*supervisors, health.pid] + [p for m in pids.values() for p in m.values() if p != victim]
    finally:
        down = make("down")
    assert down.returncode == 0, down.stdout + down.stderr
    deadline = time.monotonic() + 10
    while any(alive(p) for p in every_pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert [p for p in every_pid if alive(p)] == []
