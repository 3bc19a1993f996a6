"""The simulated world as Zenoh services: ``python -m services.sim serve``.

One process, three services, the keys a real robot's drivers would offer (``schemas/keys.py``):

* ``camera``: frames published on ``camera/hand/rgbd`` (``camera_fps``, 0 = off), bursts on
  the ``camera/hand/capture`` query, and the captured frames again by id on ``camera/hand/frames``
  (a ring of the last ``frame_ring.capacity``), so that later requests name a frame instead of
  carrying it;
* ``arm``: ``arm/state`` published at ``state_hz``, ``arm/command`` (move to a pose, velocity with
  a deadman, gripper, stop); bad commands get a typed ``unsafe`` error and nothing moves;
* ``sim``: ``sim/reset`` to a seeded scene and ``sim/ground_truth`` for evaluation.

The world runs in real time on one physics thread, and only there: SimWorld is not thread-safe, so
query handlers hand their work to that thread (``in_world``) and wait for the result. The physics
thread publishes ``arm/state`` and never renders: it takes a shot of the world (under 1 ms) and a
render process at a lower priority draws the frame (``render_process.py``), so that rendering,
0.15 to 1 s a frame, cannot starve the 100 Hz state stream (with the render in the physics loop,
gaps of 1.2 s were measured on a busy machine). Safety: when a service named in ``stop_when_lost`` (the ``motion`` service that
commands the arm) loses its liveliness token, the arm stops at once; velocity commands stop by
themselves when their deadman runs out.
"""
from __future__ import annotations

import argparse
import itertools
import logging
import queue
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Callable, Iterator, TypeVar

import numpy as np
import zenoh
from pydantic import Field

from schemas import keys
from schemas.driver import ArmCommand, ArmCommandReply, ArmState, CaptureRequest, GripperCommand, MoveTo, RGBDBurst, Stop, Velocity
from schemas.errors import BadRequest, NotFound, Unavailable, Unsafe
from schemas.geometry import FRAME_BASE, FRAME_CAMERA, FRAME_GRIPPER, Pose
from schemas.sensing import RGBDFrame
from schemas.sim import CardMotion, GroundTruth, GroundTruthRequest, ObjectTruth, SimObject, SimReset, SimScene
from services.common.config import ServiceConfig, add_settings_flags, add_zenoh_flags
from services.common.frames import FrameRing, FrameRingSettings
from services.common.main import settings_from_args
from services.common.service import Service, stop_on_signals
from services.common.watch import ServiceWatch
from services.core.arm import ArmDescription
from services.sim import world as sim_world
from services.core.frames import RGBD, new_frame_id
from services.sim.objects import load_object_config
from services.sim.render_process import RenderProcess, Shot, take_shot
from services.sim.trial import card_motion

log = logging.getLogger("hitl.sim")
T = TypeVar("T")

#: Longest a handler waits for the physics thread (a reset settles in well under 1 s).
JOB_TIMEOUT_S = 10.0
#: Longest one frame may take to render: 0.15 s idle, about 1 s on a busy machine.
RENDER_TIMEOUT_S = 5.0


class SimConfig(ServiceConfig):
    seed: int = Field(0, ge=0)
    """Seed of the scene laid out at start."""
    objects: list[str] = ["box_long", "mug", "cell_phone"]
    """Objects of the scene laid out at start."""
    camera_fps: float = Field(2.0, ge=0, le=30)
    """Rate of published frames; each costs about 85 ms of one core to render. 0: bursts only."""
    state_hz: float = Field(100.0, gt=0, le=1000)
    """Rate of ``arm/state``."""
    stop_when_lost: list[str] = ["motion"]
    """Services whose disappearance stops the arm: whoever commands it."""
    objects_config: Path | None = None
    """TOML file of user mesh objects (see services/sim/objects.py)."""
    known_objects_db: Path | None = None
    """A known-object database (the vision service's ``object_db``) that every reset writes the
    scene's library objects into, as rendered (services/sim/known_objects.py); unset: none."""
    frame_ring: FrameRingSettings = FrameRingSettings(capacity=32)
    """Captured frames kept for ``camera/hand/frames`` [choice: 32 > the largest burst, 30 frames]."""
    arm: ArmDescription = Field(default_factory=ArmDescription)
    """The simulated arm: its workspace and limits, enforced on every command."""


def _card_motion(before: np.ndarray | None, after: np.ndarray) -> CardMotion | None:
    if before is None:
        return None
    translation_m, rotation_rad, tilt_m = card_motion(before, after)
    return CardMotion(translation_m=translation_m, rotation_rad=rotation_rad, tilt_m=tilt_m)


class SimDriver:
    """The world, its physics thread, and the handlers of the three services."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        user = load_object_config(config.objects_config) if config.objects_config else {}
        self.world = sim_world.SimWorld(arm=config.arm, user_objects=user)
        self.world.reset(config.seed, config.objects)
        self.stopped = threading.Event()
        self._jobs: queue.Queue[tuple[Callable[[], object], Future]] = queue.Queue()
        self._wake = threading.Event()
        self.camera = self.arm = None  # the publishers, set by attach()
        self.ring = FrameRing(config.frame_ring)
        self._frame_run = new_frame_id(keys.HAND_CAMERA)  # ids of this run: <camera>/<run>/<counter>
        self._frame_count = itertools.count()
        self._renderer = RenderProcess(self.world.intrinsics, self.world.noise)
        # The published frames wait on the renderer here, not on the physics thread.
        self._render = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim-render")
        self._streamed: Future | None = None  # the published frame being rendered
        self._published_stamp: float | None = None
        self._clock_offset_s = 0.0   # the driver's clock minus the world's (grows at each reset)

    def attach(self, camera: Service, arm: Service, sim: Service) -> None:
        camera.query(keys.camera_capture(), self.capture)
        camera.query(keys.camera_frames_by_id(), self.ring.answer)
        arm.query(keys.ARM_COMMAND, self.command)
        sim.query(keys.SIM_RESET, self.reset)
        sim.query(keys.SIM_GROUND_TRUTH, self.ground_truth)
        self.camera = camera.publisher(keys.camera_frames())
        self.arm = arm.publisher(keys.ARM_STATE)

    # -- physics thread ----------------------------------------------------------------------
    def run(self) -> None:
        """Step the world in real time; publish state and frames at their rates."""
        state_period = 1.0 / self.config.state_hz
        frame_period = 1.0 / self.config.camera_fps if self.config.camera_fps else None
        last = time.monotonic()
        next_frame = last
        while not self.stopped.is_set():
            now = time.monotonic()
            self._run_jobs()
            # Catch up with the wall clock, at most 0.1 s at once (after a long render or a pause).
            self.world.step(min(now - last, 0.1))
            last = now
            self._publish_state()
            if frame_period and now >= next_frame and (self._streamed is None or self._streamed.done()):
                # A frame is skipped while the last one still renders, rather than queued behind it.
                self._streamed = self._render.submit(self._publish_frame, take_shot(self.world))
                next_frame = now + frame_period
            # Sleep until the next state tick, or until a job arrives.
            self._wake.wait(max(0.0, state_period - (time.monotonic() - now)))
            self._wake.clear()
        self._run_jobs()

    def _arm_state(self) -> ArmState:
        """The arm state on the driver's clock, which never goes back: a reset restarts the world's
        time, and a reader must be able to tell a late sample of the old scene from the new."""
        state = self.world.arm_state()
        return state.model_copy(update={"stamp_s": state.stamp_s + self._clock_offset_s})

    def _publish_state(self) -> None:
        """Publish the arm state, unless the world has not stepped since the last one (a reader
        takes a repeated stamp for a second source)."""
        state = self._arm_state()
        if state.stamp_s != self._published_stamp:
            self.arm.put(state)
            self._published_stamp = state.stamp_s

    def shutdown(self) -> None:
        """End the physics loop (it runs the jobs still queued first)."""
        self.stopped.set()
        self._wake.set()

    def close(self) -> None:
        """After the physics loop has ended: the render thread and the renderers."""
        self._render.shutdown(wait=True, cancel_futures=True)
        self._renderer.close()
        self.world.close()

    # -- render thread ------------------------------------------------------------------------
    def _publish_frame(self, shot: Shot) -> None:
        try:
            self.camera.put(self._message(self._renderer.frame(shot, RENDER_TIMEOUT_S)))
        except Exception:  # a failed frame is a skipped frame; the stream goes on
            log.exception("a published frame failed to render")

    def _run_jobs(self) -> None:
        while True:
            try:
                fn, future = self._jobs.get_nowait()
            except queue.Empty:
                return
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn())
                except BaseException as exc:  # handed back to the waiting handler, which answers it
                    future.set_exception(exc)

    def in_world(self, fn: Callable[[], T], timeout_s: float = JOB_TIMEOUT_S) -> T:
        """Run ``fn`` on the physics thread and return its result (or raise its exception)."""
        if self.stopped.is_set():
            raise Unavailable("the simulated world is shutting down")
        future: Future = Future()
        self._jobs.put((fn, future))
        self._wake.set()
        return future.result(timeout_s)

    def on_commander_lost(self, name: str) -> None:
        log.warning("%s is gone: stopping the arm", name)
        self._jobs.put((self.world.stop, Future()))  # from a Zenoh thread: do not wait here
        self._wake.set()

    # -- handlers -------------------------------------------------------------------------------
    def capture(self, request: CaptureRequest) -> RGBDBurst:
        # The shots 1/30 s of simulated time apart, as a camera's, in one job (stepping 1 s of
        # simulation costs 10 to 90 ms); the renders come after, while the physics runs on.
        def burst() -> list[Shot]:
            # Stamped as a camera would: the burst's start on the wall clock, then 1/30 s apart.
            start_unix_s, start_sim_s = time.time(), self.world.time_s
            shots = [take_shot(self.world, start_unix_s)]
            for _ in range(request.n_frames - 1):
                self.world.step(1 / sim_world.CAMERA_FPS)
                shots.append(take_shot(self.world, start_unix_s + self.world.time_s - start_sim_s))
            return shots

        shots = self.in_world(burst)
        frames = [self._message(self._renderer.frame(shot, RENDER_TIMEOUT_S)) for shot in shots]
        self.ring.put(frames)
        return RGBDBurst(frames=frames)

    def _message(self, frame: RGBD) -> RGBDFrame:
        """The frame on the wire under this driver's id: ``<camera>/<run>/<counter>``."""
        return replace(frame, frame_id=f"{self._frame_run}/{next(self._frame_count):06d}").to_message()

    def command(self, request: ArmCommand) -> ArmCommandReply:
        cmd = request.command

        def execute() -> ArmState:
            if isinstance(cmd, MoveTo):
                if (cmd.pose.parent, cmd.pose.child) != (FRAME_BASE, FRAME_GRIPPER):
                    raise BadRequest(f"move_to takes a {FRAME_BASE} -> {FRAME_GRIPPER} pose, got "
                                     f"{cmd.pose.parent} -> {cmd.pose.child}", field="pose")
                self.world.move_to(cmd.pose.matrix(), cmd.speed_mps)
            elif isinstance(cmd, Velocity):
                self.world.set_velocity(cmd.twist_base, cmd.deadman_s)
            elif isinstance(cmd, GripperCommand):
                self.world.gripper(self._gripper_target(cmd), cmd.force_n)
            elif isinstance(cmd, Stop):
                self.world.stop()
            return self._arm_state()

        try:
            return ArmCommandReply(state=self.in_world(execute))
        except sim_world.CommandError as exc:
            raise Unsafe(str(exc), command=cmd.kind) from None

    @staticmethod
    def _gripper_target(cmd: GripperCommand) -> str | float:
        if cmd.action == "width":
            if cmd.width_m is None:
                raise BadRequest("gripper action 'width' needs width_m", field="width_m")
            return cmd.width_m
        return cmd.action

    def reset(self, request: SimReset) -> SimScene:
        try:
            def reset() -> tuple:
                before_s = self.world.time_s
                truth = self.world.reset(request.seed, request.objects, placement=request.placement)
                self._clock_offset_s += before_s
                # The new scene's first state goes out before the reply: the arm jumped home and the
                # clock restarted, and a reader must see that before its next command, not during it.
                self._publish_state()
                return truth, self.world.at_rest, list(self.world.objects)

            truth, at_rest, specs = self.in_world(reset)
        except sim_world.CommandError as exc:
            error = NotFound if "unknown" in str(exc).lower() else BadRequest
            raise error(str(exc), objects=request.objects) from None
        if self.config.known_objects_db is not None:   # before the reply: a pick by name may follow at once
            self._write_known_objects(specs)
        return SimScene(objects=[SimObject(instance_id=o.instance_id, name=o.name, class_name=o.class_name,
                                           category=o.category) for o in truth], at_rest=at_rest)

    def _write_known_objects(self, specs: list) -> None:
        from services.sim.known_objects import fill_database   # open3d: only with a database to fill

        try:
            filled = fill_database(self.config.known_objects_db, specs)
        except Exception as exc:  # noqa: BLE001 - the scene is laid out; a failed model only leaves the database stale
            log.warning("known objects not written to %s: %s", self.config.known_objects_db, exc)
            return
        added = [f"{f.name} ({f.seconds:.2f} s)" for f in filled if f.added]
        if added:
            log.info("known objects written to %s: %s", self.config.known_objects_db, ", ".join(added))

    def ground_truth(self, request: GroundTruthRequest) -> GroundTruth:
        def read() -> tuple:
            return self.world.ground_truth(), self.world.time_s, take_shot(self.world) if request.with_mask else None

        truth, stamp, shot = self.in_world(read)
        mask = T_base_cam = None
        if shot is not None:
            mask = self._renderer.instance_ids(shot, RENDER_TIMEOUT_S)
            T_base_cam = Pose.from_matrix(shot.T_base_cam, FRAME_BASE, FRAME_CAMERA)
        since = {(o.instance_id, o.name): o.card_corners_base for o in request.motion_since or ()}
        objects = [ObjectTruth(instance_id=o.instance_id, name=o.name, class_name=o.class_name,
                               T_base_obj=Pose.from_matrix(o.T_base_obj, FRAME_BASE, f"object_{o.instance_id}"),
                               card_corners_base=o.card_corners_base, bounds_base=o.bounds_base,
                               motion=_card_motion(since.get((o.instance_id, o.name)), o.card_corners_base))
                   for o in truth]
        return GroundTruth(stamp_s=stamp, objects=objects, instance_ids=mask, T_base_cam=T_base_cam)


def add_serve_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the simulated world as the camera, arm and sim services")
    add_zenoh_flags(p)
    add_settings_flags(p)
    p.set_defaults(func=serve)


@contextmanager
def serving(driver: SimDriver, zconf: zenoh.Config) -> Iterator[list[Service]]:
    """The camera, arm and sim services of ``driver`` and its physics thread, running until the
    ``with`` block ends; then everything is closed, the world last."""
    config = driver.config
    services = [Service(name, config, zconf) for name in ("camera", "arm", "sim")]
    driver.attach(*services)
    physics = threading.Thread(target=driver.run, name="sim-physics", daemon=True)
    watch = None
    try:
        for service in services:
            service.start()
        physics.start()
        watch = ServiceWatch(services[1].session, config.robot, set(config.stop_when_lost), driver.on_commander_lost)
        yield services
    finally:
        driver.shutdown()
        physics.join(5)
        if watch is not None:
            watch.close()
        driver.close()                 # the render thread, before the publisher it puts frames on
        for service in reversed(services):
            service.close()


def serve(args: argparse.Namespace) -> int:
    config, zconf = settings_from_args("python -m services.sim serve", args, SimConfig)
    stop = stop_on_signals()
    with serving(SimDriver(config), zconf):
        stop.wait()
    return 0
