"""Assisted velocity control over a real router on the simulated world: inputs move the arm,
silence stops it, motion/stop ends the session."""
from __future__ import annotations

import time

import numpy as np
import pytest

from schemas import codec, keys
from schemas.driver import ArmState, CaptureRequest, RGBDBurst
from schemas.errors import ErrorCode, RemoteError
from schemas.motion import AssistRequest, AssistState, MotionStopReply, MotionStopRequest, TeleopInput, ViewRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.motion.assisted import DEFAULT_ASSIST
from services.common.topic import TopicLog
from tests.sim.test_sim_service import position

INPUT_TIMEOUT_S, VELOCITY_DEADMAN_S = DEFAULT_ASSIST.input_timeout_s, DEFAULT_ASSIST.velocity_deadman_s


def clicked_frame(sim):
    """View pose 0, one frame, and the pixel at the centre of object 1 (the user's click)."""
    call(sim, keys.SIM_RESET.key("demo"), SimReset(seed=2, objects=["box_cube"], placement="center"), SimScene, 30)
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    frame = call(sim, keys.camera_capture().key("demo"), CaptureRequest(n_frames=1), RGBDBurst, 30).frames[0]
    mask = call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(with_mask=True), GroundTruth, 30).instance_ids == 1
    rows, cols = np.nonzero(mask)
    return frame, (float(np.median(cols)), float(np.median(rows)))


def test_inputs_move_the_arm_and_silence_stops_it(motion, sim):
    frame, pixel = clicked_frame(sim)
    assist = TopicLog(sim, keys.MOTION_ASSIST_STATE, "demo")
    log = TopicLog(sim, keys.ARM_STATE, "demo")
    teleop = sim.declare_publisher(keys.MOTION_TELEOP.key("demo"))
    try:
        started = call(sim, keys.MOTION_ASSIST.key("demo"), AssistRequest(frame=frame, pixel_uv=pixel), AssistState, 10)
        assert started.active and started.mode == "pregrasp" and started.approach == "top-down"
        start = position(log.wait_until(lambda s: True, 5))
        for _ in range(20):  # hold c3 + for 1 s: move towards the pre-grasp pose
            teleop.put(codec.encode(TeleopInput(c1=0, c2=0, c3=1)))
            time.sleep(0.05)
        moving = log.wait_until(lambda s: s.moving, 2)
        released_at = moving.stamp_s
        stopped = log.wait_until(lambda s: not s.moving and s.stamp_s > released_at, 5)
        assert np.linalg.norm(position(stopped) - start) > 0.01  # it moved
        assert stopped.stamp_s - released_at < INPUT_TIMEOUT_S + VELOCITY_DEADMAN_S + 0.5
        with pytest.raises(RemoteError) as err:  # one session at a time
            call(sim, keys.MOTION_ASSIST.key("demo"), AssistRequest(frame=frame, pixel_uv=pixel), AssistState, 10)
        assert err.value.code == ErrorCode.BUSY
        assert call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5).interrupted == ["assist"]
        assist.wait_until(lambda s: not s.active, 3)      # the assisted control ended with the stop
    finally:
        teleop.undeclare()
        log.close()
        assist.close()


def test_assist_refuses_a_pixel_without_depth(motion, sim):
    frame, _ = clicked_frame(sim)
    with pytest.raises(RemoteError) as err:
        call(sim, keys.MOTION_ASSIST.key("demo"), AssistRequest(frame=frame, pixel_uv=(-5.0, 10.0)), AssistState, 10)
    assert err.value.code == ErrorCode.BAD_REQUEST


def test_hitl_teleop_drives_the_arm_from_piped_input(motion, sim, sim_endpoint):
    import subprocess
    import sys

    from tests.conftest import REPO

    _, pixel = clicked_frame(sim)
    log = TopicLog(sim, keys.ARM_STATE, "demo")
    try:
        proc = subprocess.Popen([sys.executable, "-m", "services.orchestrator.cli", "teleop", "--at",
                                 f"{pixel[0]:.0f},{pixel[1]:.0f}", "-e", sim_endpoint], cwd=REPO,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        log.wait_until(lambda s: s.mode == "idle" and not s.moving, 60)  # at view pose 0 (or already there)
        time.sleep(3.0)  # the assist session has started by now
        start = position(log.items[-1])
        proc.stdin.write("0 0 1\n")
        proc.stdin.flush()
        log.wait_until(lambda s: s.mode == "velocity" and s.moving, 10)
        time.sleep(0.5)
        out, _ = proc.communicate(input="0 0 0\n", timeout=20)  # then end of input: stop and quit
        assert proc.returncode == 0, out
        assert "pregrasp" in out
        stopped = log.wait_until(lambda s: not s.moving, 5)
        assert np.linalg.norm(position(stopped) - start) > 0.005
    finally:
        log.close()
