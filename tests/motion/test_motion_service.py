"""The motion service over a real router, driving the simulated world: execute, view, stop, safety."""
from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from schemas import keys
from schemas.driver import ArmState
from schemas.errors import ErrorCode, RemoteError
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.grasp import Grasp
from schemas.driver import CaptureRequest, RGBDBurst
from schemas.motion import (ExecuteReply, ExecuteRequest, MotionStopReply, MotionStopRequest, ReleaseReply, ReleaseRequest,
                            ViewRequest)
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.motion.wiring import MotionConfig
from services.sim.trial import top_down_grasp
from services.common.topic import TopicLog


def reset_centered(sim, name: str) -> np.ndarray:
    """A scene with one object at the table centre; returns the default top-down grasp over it."""
    call(sim, keys.SIM_RESET.key("demo"), SimReset(seed=1, objects=[name], placement="center"), SimScene, 30)
    truth = call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth, 10).objects[0]
    return top_down_grasp(SimpleNamespace(card_corners_base=truth.card_corners_base, bounds_base=truth.bounds_base))


def grasp_message(T: np.ndarray) -> Grasp:
    return Grasp(pose=Pose.from_matrix(T, FRAME_BASE, FRAME_GRIPPER), width_m=0.08, score=1.0)


def object_height(sim) -> float:
    return call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth, 10).objects[0].T_base_obj.position_m[2]


def test_execute_picks_up_a_box(motion, sim):
    T = reset_centered(sim, "box_small")
    z_before = object_height(sim)
    reply = call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T), lift_m=0.08, hold_s=0.5),
                 ExecuteReply, 60)
    assert reply.holding and reply.gripper_width_m > 0.01
    assert [s.stage for s in reply.stages] == ["open", "transit", "approach", "close", "lift", "hold"]
    assert object_height(sim) - z_before > 0.06  # it is up in the air, in the hand


def test_view_pose_and_bad_index(motion, sim):
    state = call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=1), ArmState, 60)
    assert np.allclose(state.T_base_gripper.position_m, MotionConfig().view_poses[1].position_m, atol=0.004)
    with pytest.raises(RemoteError) as err:
        call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=5), ArmState, 10)
    assert err.value.code == ErrorCode.BAD_REQUEST


def test_unsafe_grasp_is_refused_before_moving(motion, sim):
    before = call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    T = np.eye(4)
    T[:3, 3] = (1.5, 0.0, 0.2)
    with pytest.raises(RemoteError) as err:
        call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T)), ExecuteReply, 10)
    assert err.value.code == ErrorCode.UNSAFE
    after = call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    assert np.allclose(before.T_base_gripper.position_m, after.T_base_gripper.position_m, atol=1e-3)


def test_a_grasp_below_the_table_is_refused_before_any_motion(motion, sim):
    """Issue 14: a top-down grasp at z = 0 once drove the arm 0.47 m to the pre-grasp first; every
    waypoint is now checked (workspace, table) before the first command goes to the arm."""

    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])   # approach straight down
    T[:3, 3] = (0.5, 0.0, 0.0)
    log = TopicLog(sim, keys.ARM_STATE, "demo")
    try:
        log.wait_until(lambda s: True, 5)
        with pytest.raises(RemoteError) as err:
            call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T)), ExecuteReply, 10)
        log.wait_count(len(log.items) + 6, 5)   # states from after the refusal too
        states = list(log.items)
    finally:
        log.close()
    assert err.value.code == ErrorCode.UNSAFE and "below the table" in err.value.message
    start = np.array(states[0].T_base_gripper.position_m)
    travel = max(np.linalg.norm(np.array(s.T_base_gripper.position_m) - start) for s in states)
    assert travel < 1e-3 and not any(s.moving for s in states), f"the arm moved {travel:.4f} m"


def test_stop_cuts_an_execution_short(motion, sim):
    T = reset_centered(sim, "box_long")
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    outcome: dict = {}

    def execute():
        try:
            outcome["reply"] = call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T)),
                                    ExecuteReply, 60)
        except RemoteError as exc:
            outcome["error"] = exc

    worker = threading.Thread(target=execute)
    worker.start()
    time.sleep(1.0)  # it is on its way
    stopped = call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)
    worker.join(10)
    assert stopped.interrupted == ["execute"]
    assert outcome["error"].code == ErrorCode.STOPPED
    # and a busy arm refuses a second operation while one runs: not the case now, so a view works
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)


def pick_held(sim, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A centred object picked up and held; returns (its position before the pick, the grasp)."""
    T = reset_centered(sim, name)
    before = np.array(call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth,
                           10).objects[0].T_base_obj.position_m)
    reply = call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T)), ExecuteReply, 60)
    assert reply.holding
    return before, T


def test_a_stop_interrupts_a_release_and_a_second_release_puts_the_object_back_where_it_was(motion, sim):
    before, T = pick_held(sim, "box_small")
    assert object_height(sim) - before[2] > 0.06        # up in the hand
    arm = TopicLog(sim, keys.ARM_STATE, "demo")
    outcome: dict = {}

    def release():
        try:
            outcome["reply"] = call(sim, keys.MOTION_RELEASE.key("demo"), ReleaseRequest(), ReleaseReply, 90)
        except RemoteError as exc:
            outcome["error"] = exc

    worker = threading.Thread(target=release)
    try:
        worker.start()
        arm.wait_until(lambda s: s.moving, 30)
        stopped = call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)
        worker.join(10)
        assert stopped.interrupted == ["release"]
        assert outcome["error"].code == ErrorCode.STOPPED
        assert arm.wait_until(lambda s: not s.moving, 3).object_detected     # stopped, still holding it
        # The grasp is still remembered: a second release finishes the job.
        reply = call(sim, keys.MOTION_RELEASE.key("demo"), ReleaseRequest(), ReleaseReply, 90)
        assert reply.placed, reply.message
        assert [s.stage for s in reply.stages] == ["transit", "lower", "open", "retreat"]
        state = arm.wait_until(lambda s: not s.moving and not s.gripper_moving, 5)
    finally:
        worker.join(30)
        arm.close()
    assert not state.object_detected and state.gripper_width_m > 0.08          # open, holding nothing
    # Retreated along the approach (top-down: straight up) to the pre-grasp pose.
    pre = T[:3, 3] - MotionConfig().arm.pregrasp_distance_m * T[:3, 2]
    assert np.allclose(state.T_base_gripper.position_m, pre, atol=0.005)
    after = np.array(call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth,
                          10).objects[0].T_base_obj.position_m)
    assert abs(after[2] - before[2]) < 0.003 and np.linalg.norm(after[:2] - before[:2]) < 0.01   # on the table, where it was
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)    # what `hitl snapshot` does
    shot = call(sim, keys.camera_capture().key("demo"), CaptureRequest(n_frames=1), RGBDBurst, 30).frames[0]
    seen = call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(with_mask=True), GroundTruth, 30).instance_ids == 1
    assert seen.sum() > 300                                                      # in view again, not in the hand
    depth = shot.depth_m[seen]
    assert 0.25 < np.median(depth[depth > 0]) < 0.6                              # on the table, not in the hand
    # Nothing is remembered now: a third release opens where the arm is and says why.
    again = call(sim, keys.MOTION_RELEASE.key("demo"), ReleaseRequest(), ReleaseReply, 30)
    assert not again.placed and "no executed grasp" in again.message and [s.stage for s in again.stages] == ["open"]
