"""Whole picks through the workflow of Fig. 7.1 over a real router, on the simulated world."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from schemas import keys
from schemas.driver import ArmState
from schemas.errors import ErrorCode, RemoteError
from schemas.motion import MotionStopReply, MotionStopRequest, ViewRequest
from schemas.orchestrator import ConfirmReply, ConfirmRequest, TaskReply, TaskRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.common.config import client_of
from services.common.service import Service
from services.common.topic import TopicLog
from services.motion.wiring import MotionConfig
from services.orchestrator.demo import DEMO_OBJECTS
from services.sim.known_objects import fill_database
from services.sim.meshes import mesh_of_spec
from services.sim.world import scene_specs
from services.vision.known import ObjectDatabase, model_from_mesh
from services.vision.known.grasps import axis_grasps
from tests.conftest import REPO, wait_for_token

import services.motion.wiring as motion_wiring
import services.orchestrator.wiring as orchestrator_wiring
import services.refine.wiring as refine_wiring
import services.vision.wiring as vision_wiring

IN_PROCESS = {"vision": vision_wiring, "refine": refine_wiring, "motion": motion_wiring,
              "orchestrator": orchestrator_wiring}


#: The known-object database holds box_long of this seeded scene (its size drawn from the seed).
KNOWN_SCENE, KNOWN_SEED = ["box_long", "mug"], 3


@pytest.fixture(scope="module")
def object_db(tmp_path_factory):
    """The demo's database (the simulated objects at their nominal sizes, as `hitl demo` fills it),
    with box_long replaced by the very one of the known scene."""
    root = tmp_path_factory.mktemp("objects")
    filled = fill_database(root, DEMO_OBJECTS)
    assert {f.name for f in filled if f.added} == set(DEMO_OBJECTS)
    assert not any(f.added for f in fill_database(root, DEMO_OBJECTS))   # the second fill skips them all
    spec = scene_specs(KNOWN_SEED, KNOWN_SCENE)[0]
    model = model_from_mesh(mesh_of_spec(spec))
    ObjectDatabase(root).add(spec.name, model, grasps=axis_grasps(model), overwrite=True)
    return root


@pytest.fixture(scope="module")
def services(sim_endpoint, sim, object_db):
    """Every service but detect in this process (detect runs as its own process, to be killed)."""
    running = []
    for name, wiring in IN_PROCESS.items():
        config = {"motion": MotionConfig(), "refine": refine_wiring.RefineConfig(),
                  "orchestrator": orchestrator_wiring.OrchestratorConfig(),
                  "vision": vision_wiring.VisionConfig(object_db=object_db)}[name]
        service = Service(name, config, client_of(sim_endpoint))
        wiring.build(service)
        running.append(service.start())
    yield running
    for service in reversed(running):
        service.close()


@pytest.fixture(autouse=True)
def stop_motion_afterwards(sim):
    """A task that ends on path b2 leaves the assisted control running: stop it for the next test."""
    yield
    call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)


#: Zenoh's default lease timeout (DESIGN.md): the latest a router gives up on a silent peer.
LEASE_S = 10.0


@pytest.fixture
def detect(sim_endpoint, sim, services):
    proc = subprocess.Popen([sys.executable, "-m", "services.detect", "-e", sim_endpoint], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_for_token(sim, keys.alive_key("demo", "detect"), present=True, timeout_s=60)
    yield proc
    proc.kill()
    proc.wait()
    # The router drops a killed process's token when its socket closes, or at the latest at Zenoh's
    # lease timeout (10 s, DESIGN.md): one CI run on two busy cores took the lease.
    wait_for_token(sim, keys.alive_key("demo", "detect"), present=False, timeout_s=LEASE_S + 10)


def scene_and_click(sim, objects: list[str], seed: int) -> tuple[float, float]:
    """Lay out a scene; the user's click: the centre of object 1 in view pose 0's image."""
    call(sim, keys.SIM_RESET.key("demo"), SimReset(seed=seed, objects=objects), SimScene, 30)
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    mask = call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(with_mask=True), GroundTruth, 30).instance_ids == 1
    rows, cols = np.nonzero(mask)
    assert len(rows) > 100, "object 1 is not in view"
    return float(np.median(cols)), float(np.median(rows))


def object_z(sim) -> float:
    return call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth, 10).objects[0].T_base_obj.position_m[2]


def test_path_a_picks_a_box(sim, detect):
    pixel = scene_and_click(sim, ["box_small", "mug"], seed=4)
    z0 = object_z(sim)
    events = TopicLog(sim, keys.ORCHESTRATOR_EVENTS, "demo")
    try:
        reply = call(sim, keys.ORCHESTRATOR_TASK.key("demo"), TaskRequest(pixel_uv=pixel, auto_confirm=True), TaskReply, 300)
    finally:
        events.close()
    assert reply.path == "a" and reply.success, reply.message
    assert [s.stage for s in reply.stages] == ["scan", "detect", "prepare", "fuse", "refine", "confirm", "execute"]
    assert object_z(sim) - z0 > 0.05
    refined = [e for e in events.items if e.stage == "refine" and e.status == "done"]
    assert refined and refined[0].refined is not None and len(refined[0].boxes_refined) == 4


def test_path_b1_picks_a_phone_lying_flat(sim, detect):
    pixel = scene_and_click(sim, ["cell_phone", "box_small"], seed=4)
    z0 = object_z(sim)
    reply = call(sim, keys.ORCHESTRATOR_TASK.key("demo"), TaskRequest(pixel_uv=pixel, auto_confirm=True), TaskReply, 300)
    assert reply.path == "b1" and reply.success, reply.message
    assert [s.stage for s in reply.stages] == ["scan", "detect", "segment", "prepare", "fuse", "refine",
                                                 "confirm", "execute"]
    assert object_z(sim) - z0 > 0.05


def test_a_veto_switches_to_assisted_control(sim, detect):
    pixel = scene_and_click(sim, ["box_small"], seed=6)
    events = TopicLog(sim, keys.ORCHESTRATOR_EVENTS, "demo")

    def veto_when_asked():
        asked = events.wait_for(lambda e: e.status == "awaiting_confirm", 120)
        call(sim, keys.ORCHESTRATOR_CONFIRM.key("demo"), ConfirmRequest(task_id=asked.task_id, accept=False),
             ConfirmReply, 5)

    vetoer = threading.Thread(target=veto_when_asked)
    vetoer.start()
    try:
        reply = call(sim, keys.ORCHESTRATOR_TASK.key("demo"), TaskRequest(pixel_uv=pixel), TaskReply, 300)
    finally:
        vetoer.join(5)
        events.close()
        call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)
    assert reply.path == "b2" and "vetoed" in reply.message


def test_known_path_picks_a_named_object_with_its_stored_grasp(sim, detect):
    scene_and_click(sim, KNOWN_SCENE, seed=KNOWN_SEED)
    z0 = object_z(sim)
    events = TopicLog(sim, keys.ORCHESTRATOR_EVENTS, "demo")
    try:
        reply = call(sim, keys.ORCHESTRATOR_TASK.key("demo"), TaskRequest(object_name="box_long", auto_confirm=True),
                     TaskReply, 300)
    finally:
        events.close()
    assert reply.path == "known" and reply.success, reply.message
    assert [s.stage for s in reply.stages] == ["scan", "locate", "prepare", "fuse", "refine", "confirm", "execute"]
    assert object_z(sim) - z0 > 0.05
    located = [e for e in events.items if e.stage == "locate" and e.status == "done"]
    assert located and located[0].model is not None and located[0].mask is not None and "accepted" in located[0].message


def test_a_named_object_that_is_not_where_the_user_points_is_grasped_as_unknown(sim, detect):
    pixel = scene_and_click(sim, ["box_small"], seed=4)
    reply = call(sim, keys.ORCHESTRATOR_TASK.key("demo"), TaskRequest(object_name="mug", pixel_uv=pixel, auto_confirm=True),
                 TaskReply, 300)
    assert reply.path == "a" and reply.success, reply.message
    assert [s.stage for s in reply.stages][:3] == ["scan", "locate", "detect"]
    # Without a pixel the task ends and says why; an unknown name too.
    # A failure is a typed error reply, never an ok reply carrying an error (issue 14).
    for name, text in (("mug", "--at"), ("teapot", "no object 'teapot'")):
        with pytest.raises(RemoteError) as err:
            call(sim, keys.ORCHESTRATOR_TASK.key("demo"), TaskRequest(object_name=name, auto_confirm=True), TaskReply, 300)
        assert err.value.code == ErrorCode.NOT_FOUND and text in err.value.message, err.value


def test_killing_detect_mid_pick_is_reported_within_a_second_and_the_arm_stops(sim, detect):
    pixel = scene_and_click(sim, ["box_small"], seed=7)
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=1), ArmState, 60)  # so the scan has far to go
    events = TopicLog(sim, keys.ORCHESTRATOR_EVENTS, "demo")
    arm = TopicLog(sim, keys.ARM_STATE, "demo")
    outcome = {}
    def task():
        try:
            outcome["reply"] = call(sim, keys.ORCHESTRATOR_TASK.key("demo"), TaskRequest(pixel_uv=pixel, auto_confirm=True),
                                    TaskReply, 300)
        except RemoteError as exc:
            outcome["error"] = exc

    worker = threading.Thread(target=task)
    try:
        worker.start()
        arm.wait_until(lambda s: s.moving, 20)  # the scan is under way
        killed_at = time.monotonic()
        os.kill(detect.pid, signal.SIGKILL)
        events.wait_for(lambda e: e.status == "failed" and "detect" in e.message, 5)
        failed_at, _ = events.first(lambda e: e.status == "failed" and "detect" in e.message)
        assert failed_at - killed_at < 1.0
        stopped = arm.wait_until(lambda s: not s.moving, 3)
        assert stopped.mode == "idle"
        worker.join(30)
        assert outcome["error"].code == ErrorCode.UNAVAILABLE and "detect" in outcome["error"].message
    finally:
        worker.join(30)
        events.close()
        arm.close()


def hitl(sim_endpoint: str, *args: str, stdin: str = "") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.orchestrator.cli", *args, "-e", sim_endpoint], cwd=REPO,
                          input=stdin, capture_output=True, text=True, timeout=300)


def test_hitl_pick_json_reports_path_success_movement_and_stage_times(sim, sim_endpoint, detect):
    import json

    u, v = scene_and_click(sim, ["box_cube", "can"], seed=8)
    result = hitl(sim_endpoint, "pick", "--at", f"{u:.0f},{v:.0f}", "--yes", "--json")
    assert result.returncode == 0, result.stdout + result.stderr
    doc = json.loads(result.stdout)
    assert doc["path"] == "a" and doc["success"] is True
    assert set(doc["stages_s"]) >= {"scan", "detect", "fuse", "refine", "execute"}
    assert 0 <= doc["translation_m"] < 0.01 and doc["rotation_deg"] >= 0 and doc["tilt_m"] >= 0
    assert doc["moved_object"] in ("box_cube", "can")


def test_hitl_pick_asks_before_executing_and_a_no_vetoes(sim, sim_endpoint, detect):
    u, v = scene_and_click(sim, ["box_cube"], seed=9)
    result = hitl(sim_endpoint, "pick", "--at", f"{u:.0f},{v:.0f}", stdin="n\n")
    call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)
    assert "execute this grasp?" in result.stderr
    assert "path b2" in result.stdout and "vetoed" in result.stdout


def test_hitl_pick_on_the_bare_table_executes_no_grasp_and_says_so(sim, sim_endpoint, detect):
    call(sim, keys.SIM_RESET.key("demo"), SimReset(seed=1, objects=[]), SimScene, 30)
    result = hitl(sim_endpoint, "pick", "--at", "320,240", "--yes")
    call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)
    assert result.returncode == 1, result.stdout + result.stderr
    last = result.stdout.strip().splitlines()[-1]
    assert last.startswith("no grasp executed") and "assisted velocity control started" in last, last
    assert "hitl teleop" in last and "path b2" in last and "success" not in result.stdout


def test_hitl_sim_reset_lays_out_the_scene_and_hitl_release_with_nothing_held_opens_where_it_is(sim, sim_endpoint,
                                                                                                   services):
    """The two commands as the command line runs them. Putting a held object back is tested where
    it is built (tests/motion/test_motion_service.py) and from the page (tests/console/)."""
    reset = hitl(sim_endpoint, "sim", "reset", "--seed", "8", "--objects", "box_cube,can")
    assert reset.returncode == 0 and "1 = box_cube, 2 = can" in reset.stdout, reset.stdout + reset.stderr
    truth = call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth, 30)
    assert [o.name for o in truth.objects] == ["box_cube", "can"]
    released = hitl(sim_endpoint, "release")
    assert released.returncode == 0, released.stdout + released.stderr
    assert "put the object back down" not in released.stdout and "open" in released.stdout, released.stdout


def test_hitl_pick_needs_a_target(sim_endpoint, services):
    for args, text in ((("pick", "--yes"), "give --at U,V, --object NAME, or both"),
                       (("pick", "--object", "mug", "--assisted"), "--assisted starts from a pixel")):
        result = hitl(sim_endpoint, *args)
        assert result.returncode == 2 and text in result.stderr, result.stderr


def test_hitl_status_and_snapshot(sim, sim_endpoint, services, tmp_path):
    status = hitl(sim_endpoint, "status")
    assert status.returncode == 0 and "orchestrator" in status.stdout and "arm:" in status.stdout
    snap = hitl(sim_endpoint, "snapshot", "--out", str(tmp_path / "view0.png"))
    assert snap.returncode == 0, snap.stderr
    import cv2
    assert cv2.imread(str(tmp_path / "view0.png")).shape == (480, 640, 3)
