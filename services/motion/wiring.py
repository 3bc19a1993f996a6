"""The motion service's queries: execute a grasp, put the held object back down, go to a view pose,
assisted control, stop.

One operation at a time moves the arm (a second gets ``busy``); ``motion/stop`` is served on its
own worker thread, so it cuts any operation short at once and brakes the arm.
"""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Iterator

import numpy as np
from pydantic import Field

from schemas import keys
from schemas.base import Quaternion, Struct, Vector3
from schemas.driver import ArmState
from schemas import codec
from schemas.errors import BadRequest, Busy, HitlError
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.motion import (AssistRequest, AssistState, ExecuteReply, ExecuteRequest, MotionStopReply, MotionStopRequest,
                            ReleaseReply, ReleaseRequest, StageTime, TeleopInput, ViewRequest)
from services.common.config import ServiceConfig
from services.common.frames import FrameTrust
from services.common.service import Service, query_deadline
from services.common.watch import ServiceWatch
from services.core.arm import ArmDescription
from services.core.execution import execute_grasp, release_grasp
from services.core.frames import RGBD
from services.motion.arm import STATE_SILENCE_S, ArmClient
from services.motion.assisted import AssistedInputError, AssistParams, pregrasp_target
from services.motion.teleop import AssistSession, state_message


class ViewPose(Struct):
    position_m: Vector3
    orientation_xyzw: Quaternion


class MotionConfig(ServiceConfig):
    view_poses: list[ViewPose] = Field(default_factory=lambda: [
        # [choice] two top-down views 0.45 m above the table centre, the second turned 180 deg about
        # the vertical, so the hand camera (offset along the gripper's y) sees the scene from both sides.
        ViewPose(position_m=(0.5, -0.06, 0.45), orientation_xyzw=(1.0, 0.0, 0.0, 0.0)),
        ViewPose(position_m=(0.5, 0.06, 0.45), orientation_xyzw=(0.0, 1.0, 0.0, 0.0)),
    ], min_length=1)
    """The predefined view poses for scanning (T_base_gripper), sec. 7.1."""
    view_speed_mps: float = Field(0.25, gt=0, le=0.5)
    assist: AssistParams = Field(default_factory=AssistParams)
    """The assisted velocity control (sec. 7.2): rates, speed limits, switches, input and deadman timeouts."""
    arm: ArmDescription = Field(default_factory=ArmDescription)
    """The arm: workspace, limits, and the heights, speeds and waits of grasp execution."""
    frame_trust: FrameTrust = Field(default_factory=FrameTrust)
    """Which frames the assisted control starts from: their source and age (services/common/frames.py)."""
    state_silence_s: float = Field(STATE_SILENCE_S, gt=0, le=10)
    """No arm state for this long while waiting on the arm: the driver or the link is gone (the
    default's reasons are at ``STATE_SILENCE_S``)."""
    stop_when_lost: list[str] = ["orchestrator"]
    """Services whose disappearance ends the operation under way and brakes the arm: whoever
    commands motion (a task whose orchestrator died must not go on moving the arm)."""


class Motion:
    def __init__(self, service: Service, config: MotionConfig) -> None:
        self.service = service
        self.config = config
        self.arm: ArmClient | None = None
        self._busy = threading.Lock()
        self._stop = threading.Event()
        self._current: str | None = None
        # T_base_gripper of the last executed grasp that holds its object: where release puts it back.
        self._grasp: np.ndarray | None = None
        # Arm-moving queries: a second one while one runs is busy at once (not queued to run later).
        service.query(keys.MOTION_EXECUTE, self.execute, exclusive=True)
        service.query(keys.MOTION_VIEW, self.view, exclusive=True)
        service.query(keys.MOTION_RELEASE, self.release, exclusive=True)
        service.query(keys.MOTION_STOP, self.stop)
        service.query(keys.MOTION_ASSIST, self.assist, exclusive=True)
        self._assist_state = service.publisher(keys.MOTION_ASSIST_STATE)
        self._session: AssistSession | None = None
        self._commanders: ServiceWatch | None = None
        service.after_start(self._follow_arm)
        service.before_close(self._finish)
        self._assist_thread: threading.Thread | None = None

    def _follow_arm(self, service: Service) -> None:
        self.arm = ArmClient(service.session, self.config.robot, self.config.arm, self.config.state_silence_s)
        service.session.declare_subscriber(keys.MOTION_TELEOP.key(self.config.robot), self._on_teleop)
        self._commanders = ServiceWatch(service.session, self.config.robot, set(self.config.stop_when_lost),
                                        self._on_commander_lost)

    def _on_commander_lost(self, name: str) -> None:
        """From a Zenoh thread: the operation's waits see the stop event, brake and end."""
        if self._current is not None:
            self.service.log.warning("%s is gone: ending %s and stopping the arm", name, self._current)
            self._stop.set()

    def _finish(self, _: Service) -> None:
        """Closing: end any operation (the arm brakes) before the session goes."""
        self._stop.set()
        if self._commanders is not None:
            self._commanders.close()
        if self._assist_thread is not None:
            self._assist_thread.join(2.0)
        if self.arm is not None:
            self.arm.stop()
            self.arm.close()

    def _on_teleop(self, sample) -> None:
        session = self._session
        if session is None:
            return
        try:
            session.on_input(codec.decode(sample.payload.to_bytes(), TeleopInput))
        except HitlError as exc:  # a bad input is no input: the session treats silence as release
            self.service.log.warning("bad teleop input ignored: %s", exc)

    @contextmanager
    def _operation(self, name: str) -> Iterator[None]:
        """One arm-moving operation at a time; a stop request applies to the one running."""
        self._claim(name)
        # The caller's deadline: once it stops waiting, the motion stops (nobody would hear the outcome).
        deadline = query_deadline()
        timer = None
        if deadline is not None:
            timer = threading.Timer(max(0.0, deadline - time.monotonic()), self._stop.set)
            timer.daemon = True
            timer.start()
        try:
            yield
        finally:
            if timer is not None:
                timer.cancel()
            self._release()

    def _claim(self, name: str) -> None:
        """Take the arm for ``name`` or answer busy; ``_release`` gives it back (from any thread)."""
        if not self._busy.acquire(blocking=False):
            raise Busy(f"the arm is busy with {self._current}", current=self._current)
        self._current = name
        self._stop.clear()
        if self.arm is not None:
            try:
                self.arm.begin_operation()   # the state stream is checked for continuity from here on
            except BaseException:
                self._release()
                raise

    def _release(self) -> None:
        self._current = None
        self._busy.release()

    def execute(self, request: ExecuteRequest) -> ExecuteReply:
        pose = request.grasp.pose
        if pose.parent != FRAME_BASE:
            raise BadRequest(f"the grasp must be in the {FRAME_BASE!r} frame, got {pose.parent!r}", field="grasp.pose.parent")
        with self._operation("execute"):
            self._grasp = None   # from here on, whatever is in the hand is not the last grasp's
            result = execute_grasp(self.arm, pose.matrix(), self.config.arm, self._stop, lift_m=request.lift_m,
                                   hold_s=request.hold_s)
            self._grasp = pose.matrix() if result.holding else None
        return ExecuteReply(holding=result.holding, gripper_width_m=result.gripper_width_m, stages=result.stages)

    def release(self, _: ReleaseRequest) -> ReleaseReply:
        """Put the held object back where the last grasp picked it, or open where the arm is when
        there is no such grasp or nothing is held; bounded and interruptible like every motion."""
        with self._operation("release"):
            state = self.arm.state()
            if self._grasp is None or not state.object_detected:
                why = ("no executed grasp holds an object" if self._grasp is None
                       else "the gripper holds nothing")
                start = time.monotonic()
                opened = self.arm.gripper("open", self.config.arm.gripper_timeout_s, self._stop)
                self._grasp = None
                return ReleaseReply(placed=False, message=f"opened the gripper where it is: {why}, so there is "
                                    "nowhere to put it back", gripper_width_m=opened.gripper_width_m,
                                    stages=[StageTime(stage="open", seconds=time.monotonic() - start)])
            result = release_grasp(self.arm, self._grasp, self.config.arm, self._stop)
            self._grasp = None   # a stop or failure above keeps it, so a second release can finish the job
        message = ("put the object back down where it was picked, opened the gripper and retreated to the "
                   "pre-grasp pose")
        if result.holding:
            message += "; the fingers still report an object"
        return ReleaseReply(placed=True, message=message, gripper_width_m=result.gripper_width_m, stages=result.stages)

    def view(self, request: ViewRequest) -> ArmState:
        if request.index >= len(self.config.view_poses):
            raise BadRequest(f"view pose {request.index} does not exist; there are {len(self.config.view_poses)}",
                             field="index")
        v = self.config.view_poses[request.index]
        T = Pose(parent=FRAME_BASE, child=FRAME_GRIPPER, position_m=v.position_m, orientation_xyzw=v.orientation_xyzw).matrix()
        with self._operation(f"view {request.index}"):
            return self.arm.move_to(T, self.config.view_speed_mps, self.config.arm.move_timeout_s, self._stop)

    def assist(self, request: AssistRequest) -> AssistState:
        """Start the assisted velocity control on the selected point; runs until ``motion/stop``."""
        self.config.frame_trust.check([request.frame])   # the target comes from this frame's depth
        frame = RGBD.from_message(request.frame)
        u, v = request.pixel_uv
        try:
            target = pregrasp_target(u, v, frame.depth_m, frame.intrinsics.matrix(), frame.T_base_cam,
                                     distance_m=self.config.arm.pregrasp_distance_m)
        except AssistedInputError as exc:
            raise BadRequest(str(exc), field=exc.field) from None
        self._claim("assist")  # held by the session's thread until it ends
        self._grasp = None     # the user drives the arm now: the last grasp no longer says where the object was
        session = AssistSession(self.arm, target, self._stop, self._assist_state.put, self.config.assist)
        self._session = session

        def run() -> None:
            try:
                session.run()
            finally:
                self._session = None
                self._release()

        self._assist_thread = threading.Thread(target=run, name="motion:assist", daemon=True)
        self._assist_thread.start()
        return state_message(None, session.controller, active=True)

    def stop(self, _: MotionStopRequest) -> MotionStopReply:
        interrupted = [self._current] if self._current else []
        self._stop.set()
        if self.arm is not None:
            self.arm.stop()
        return MotionStopReply(interrupted=interrupted)


def build(service: Service) -> Motion:
    return Motion(service, service.config)
