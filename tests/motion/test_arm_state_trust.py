"""Motion believes one arm's state stream only: continuity (stamps, speed) checked, a forged sample
during a move stops the arm with a typed reason (issue 14, item 3)."""
from __future__ import annotations

import threading

import numpy as np
import pytest
import zenoh

from schemas import codec, keys
from schemas.driver import ArmState
from schemas.errors import ErrorCode, RemoteError
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.motion import ViewRequest
from services.common.client import call
from services.common.config import client_of
from services.common.topic import TopicLog
from services.core.arm import ArmDescription, state_discontinuity
from services.motion.wiring import MotionConfig

ARM = ArmDescription()
DOWN = (1.0, 0.0, 0.0, 0.0)


def state(stamp_s: float, xyz=(0.5, 0.0, 0.3), quat=DOWN, moving: bool = False) -> ArmState:
    pose = Pose(parent=FRAME_BASE, child=FRAME_GRIPPER, position_m=xyz, orientation_xyzw=quat)
    return ArmState(stamp_s=stamp_s, T_base_gripper=pose, T_base_gripper_cmd=pose, twist_base=(0.0,) * 6,
                    mode="pose" if moving else "idle", moving=moving, at_limit=False, protective_stop=False,
                    gripper_width_m=0.085, gripper_width_cmd_m=0.085, gripper_force_n=0.0, gripper_moving=False,
                    object_detected=False)


def test_one_arm_moving_at_its_limit_is_continuous():
    step_m = ARM.max_speed_mps * 0.01                     # 10 ms at full speed
    assert state_discontinuity(state(1.0), state(1.01, (0.5 + step_m, 0.0, 0.3)), ARM, 1.0) is None


@pytest.mark.parametrize("later, why", [
    (state(0.99), "not increasing"),                                  # back in time: a second source
    (state(1.0), "not increasing"),                                   # a repeat
    (state(3.0), "clock jumped"),                                     # 2 s ahead of a 1 s silence limit
    (state(1.01, (0.5, 0.12, 0.3)), "jumped 120.0 mm"),               # 120 mm in 10 ms
    (state(1.01, quat=(0.0, 1.0, 0.0, 0.0)), "turned 180.0 deg"),     # half a turn in 10 ms
])
def test_what_one_arm_cannot_do_is_a_discontinuity(later, why):
    assert why in state_discontinuity(state(1.0), later, ARM, 1.0)


def test_a_forged_state_during_a_move_stops_the_arm_with_its_reason(motion, sim, sim_endpoint):
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    target = MotionConfig().view_poses[1]
    result: dict = {}

    def view() -> None:
        try:
            result["reply"] = call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=1), ArmState, 60)
        except RemoteError as exc:
            result["error"] = exc

    mover = threading.Thread(target=view)
    with TopicLog(sim, keys.ARM_STATE, "demo") as states:
        try:
            mover.start()
            states.wait_for(lambda s: s.moving, 30)
            # A stranger claims the arm is already there and still: the foreign arm/state of the issue.
            forged = state(states.items[-1].stamp_s + 0.0005, target.position_m, target.orientation_xyzw)
            with zenoh.open(client_of(sim_endpoint)) as stranger:
                stranger.put(keys.ARM_STATE.key("demo"), codec.encode(forged))
                mover.join(30)
            error = result.get("error")
            assert error is not None, f"motion believed the forged state: {result}"
            assert error.code == ErrorCode.UNSAFE and error.detail["cause"] == "arm_state_discontinuous"
            # The real arm was stopped on its way, short of the target.
            stopped = states.wait_for(lambda s: not s.moving and s.stamp_s > forged.stamp_s, 10)
            assert np.linalg.norm(np.subtract(stopped.T_base_gripper.position_m, target.position_m)) > 0.01
        finally:
            mover.join(30)
