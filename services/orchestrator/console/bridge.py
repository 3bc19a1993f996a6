"""The console's Zenoh side: what the system publishes, turned into the page's JSON messages, and
what the person does on the page, turned into the system's queries.

Zenoh callbacks only hand samples on (they run on Zenoh's threads and must not block); three
threads of this module do the work: the event pump (workflow events, in order, drawn by
``drawing.py``), the frame pump (live hand-camera frames as JPEG, the newest only) and the ticker
(arm state at ``ARM_STATE_PAGE_HZ``, the operator's three inputs at ``teleop.PUBLISH_HZ``).
Queries the person starts run on worker threads; a task (which runs for a minute) on its own.

Safety: the three inputs are published only while the page keeps sending them; one that is not
refreshed within ``INPUT_HOLD_S`` falls back to 0, and the motion service treats inputs older than
0.3 s as released (so a closed tab, a dead browser or a lost Wi-Fi link stop the arm).
"""
from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np
import zenoh

from schemas import codec, keys
from schemas.driver import ArmState, CaptureRequest, FramesRequest, RGBDBurst
from schemas.errors import BadRequest, HitlError
from schemas.motion import (AssistState, MotionStopReply, MotionStopRequest, ReleaseReply, ReleaseRequest, TeleopInput,
                            ViewRequest)
from schemas.orchestrator import (CancelReply, CancelRequest, ConfirmReply, ConfirmRequest, TaskReply, TaskRequest,
                                  TaskView, WorkflowEvent)
from schemas.sensing import RGBDFrame
from schemas.service import Health, HealthRequest
from schemas.sim import SimReset, SimScene
from schemas.vision import ObjectsReply, ObjectsRequest
from services.common.client import call
from services.motion.assisted import NOTES
from services.motion.assisted.controller import CHANNELS
from services.orchestrator.console.drawing import data_url_jpeg, event_for_page
from services.orchestrator.pick import RELEASE_TIMEOUT_S, TASK_TIMEOUT_S, call_while_alive
from services.orchestrator.teleop import PUBLISH_HZ

log = logging.getLogger("hitl.console")

#: The arm's state reaches the page at this rate (the stream is 100 Hz) [choice: a smooth readout].
ARM_STATE_PAGE_HZ = 10.0
#: An input the page stops refreshing is released after this long (s) [choice: the page refreshes a
#: held input every 0.1 s; the CLI holds a key press as long, teleop.KEY_HOLD_S].
INPUT_HOLD_S = 0.3
#: The services the console lists even before they appear: what a task needs, the orchestrator,
#: and the simulated world's own keys.
LISTED_SERVICES = ("camera", "arm", "vision", "detect", "refine", "motion", "orchestrator")
#: Entries of the event log a page gets when it connects.
LOG_LENGTH = 300
#: A live frame shows view pose 0 (so a click there is a task's pixel) when its camera is this close
#: to the camera of view 0's last capture [choice: well under a pixel's worth at 0.5 m].
VIEW0_POSITION_TOLERANCE_M = 0.002
VIEW0_ANGLE_TOLERANCE_RAD = float(np.radians(0.5))
#: Live frames remembered for a click that arrives after newer frames were shown.
REMEMBERED_FRAMES = 16
#: How long a query the person starts may take (s): a move to a view pose, a stop, a reset.
VIEW_TIMEOUT_S, STOP_TIMEOUT_S, QUERY_TIMEOUT_S = 60.0, 5.0, 30.0
#: Seconds a task waits for the person's approve or veto before it stops by itself.
CONFIRM_TIMEOUT_S = 600.0

Send = Callable[[dict], None]


def same_camera_pose(a: np.ndarray, b: np.ndarray) -> bool:
    if np.linalg.norm(a[:3, 3] - b[:3, 3]) > VIEW0_POSITION_TOLERANCE_M:
        return False
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return bool(np.arccos(np.clip(cos, -1.0, 1.0)) <= VIEW0_ANGLE_TOLERANCE_RAD)


def assist_for_page(state: AssistState) -> dict:
    """The assisted control's mode, hint, and what each of the three inputs does in it now."""
    stage = state.mode if state.mode != "pregrasp" else ("select" if state.note == NOTES["select"] else "move")
    return {"type": "assist", "active": state.active, "mode": state.mode, "note": state.note,
            "last_switch": state.last_switch, "approach": state.approach,
            "channels": [{"minus": minus, "plus": plus} for minus, plus in CHANNELS[stage]]}


class ConsoleBridge:
    """One per console process; every page connected to it sees the same state."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session, self.robot = session, robot
        self._clients: dict[int, Send] = {}
        self._clients_lock = threading.Lock()
        self._client_ids = iter(range(1, 1 << 62))
        self.services: dict[str, dict] = {name: {"service": name, "alive": False, "status": "not running"}
                                          for name in LISTED_SERVICES}
        self.log: deque[dict] = deque(maxlen=LOG_LENGTH)
        self.task_messages: list[dict] = []
        """The page messages of the current (or last) task, for a page that connects during it."""
        self.views: dict[int, TaskView] = {}
        self.view0_pose: np.ndarray | None = None
        self.last_frame: dict | None = None
        self._shown_at_view0: dict[str, bool] = {}
        """Of the last live frames shown, by id: whether each was taken at view pose 0."""
        self.last_arm: dict | None = None
        self.last_assist: dict | None = None
        self.task_running = threading.Event()
        self._inputs = [0, 0, 0]
        self._inputs_until = 0.0
        self._inputs_sent_nonzero = False
        self._inputs_lock = threading.Lock()
        self._arm_sample: ArmState | None = None
        self._arm_sent_stamp: float | None = None
        self._events: queue.Queue[WorkflowEvent | None] = queue.Queue()
        self._frames: queue.Queue[RGBDFrame | None] = queue.Queue(maxsize=1)
        self._stop = threading.Event()
        self._workers = ThreadPoolExecutor(max_workers=4, thread_name_prefix="console-call")
        self._teleop = session.declare_publisher(keys.MOTION_TELEOP.key(robot))
        self._declared = [
            session.declare_subscriber(keys.ORCHESTRATOR_EVENTS.key(robot), self._on_event),
            session.declare_subscriber(keys.camera_frames().key(robot), self._on_frame),
            session.declare_subscriber(keys.ARM_STATE.key(robot), self._on_arm_state),
            session.declare_subscriber(keys.MOTION_ASSIST_STATE.key(robot), self._on_assist),
            session.liveliness().declare_subscriber(keys.alive_pattern(robot), self._on_liveliness, history=True),
        ]
        self._threads = [threading.Thread(target=target, name=name, daemon=True) for target, name in
                         ((self._pump_events, "console-events"), (self._pump_frames, "console-frames"),
                          (self._tick, "console-ticker"))]
        for thread in self._threads:
            thread.start()

    # -- pages ------------------------------------------------------------------------------
    def connect(self, send: Send) -> int:
        """A page connected: it gets the whole state now, then every update through ``send``
        (which must not block: it is called from this module's threads)."""
        with self._clients_lock:
            client = next(self._client_ids)
            self._clients[client] = send
            greeting = [{"type": "services", "services": list(self.services.values())},
                        {"type": "log_history", "entries": list(self.log)}, *self.task_messages]
            greeting += [m for m in (self.last_frame, self.last_arm, self.last_assist) if m is not None]
        for message in greeting:
            send(message)
        self._work(self._send_objects)
        return client

    def disconnect(self, client: int) -> None:
        with self._clients_lock:
            self._clients.pop(client, None)
            last = not self._clients
        if last:
            self.release_inputs()   # nobody is left to let go of a held input

    def broadcast(self, message: dict) -> None:
        with self._clients_lock:
            sends = list(self._clients.values())
        for send in sends:
            send(message)

    def note(self, text: str, level: str = "info") -> None:
        """One line of the event log, on every page."""
        entry = {"type": "log", "t": time.time(), "level": level, "text": text}
        with self._clients_lock:
            self.log.append(entry)
        self.broadcast(entry)
        getattr(log, "warning" if level == "error" else "info")("%s", text)

    # -- what the person does -----------------------------------------------------------------
    def act(self, action: dict) -> None:
        """One action from a page (already checked for its shape by the server). Runs on a worker;
        the outcome reaches every page as a log line and, for a task, as its events."""
        kind = action["type"]
        if kind == "teleop":
            self.set_inputs(action["channels"])
            return
        if kind == "stop":               # first, and not behind anything queued
            threading.Thread(target=self.stop_all, daemon=True).start()
            return
        handler = {"pick": self._pick, "look": self._look, "confirm": self._confirm, "cancel": self._cancel,
                   "objects": self._send_objects, "reset": self._reset, "release": self._release}[kind]
        self._work(handler, action)

    def _work(self, handler, *args) -> None:
        def run() -> None:
            try:
                handler(*args)
            except HitlError as exc:
                self.note(f"{handler.__name__.strip('_')}: {exc}", "error")
            except Exception as exc:   # a bug must reach the page, not vanish in a thread
                log.exception("console action failed")
                self.note(f"{handler.__name__.strip('_')}: internal error: {exc}", "error")
        self._workers.submit(run)

    def stop_all(self) -> None:
        """The big stop button: brake the arm now, and end the running task."""
        self.release_inputs()
        try:
            interrupted = call(self.session, keys.MOTION_STOP.key(self.robot), MotionStopRequest(), MotionStopReply,
                               STOP_TIMEOUT_S).interrupted
            self.note(f"STOP: the arm is braked{' (interrupted: ' + ', '.join(interrupted) + ')' if interrupted else ''}")
        except HitlError as exc:
            self.note(f"STOP: motion did not answer ({exc}); the arm driver stops the arm when motion is gone", "error")
        try:
            cancelled = call(self.session, keys.ORCHESTRATOR_CANCEL.key(self.robot), CancelRequest(), CancelReply,
                             STOP_TIMEOUT_S).cancelled
            if cancelled is not None:
                self.note(f"STOP: task {cancelled} cancelled")
        except HitlError as exc:
            self.note(f"STOP: the orchestrator did not answer the cancel ({exc})", "error")

    def _pick(self, action: dict) -> None:
        name = action.get("object")
        pixel = None
        if action.get("u") is not None:
            pixel = (float(action["u"]), float(action["v"]))
            self._check_view0(action.get("frame_id"))
        if self.task_running.is_set():
            self.note("a task is running: approve, veto or cancel it first", "error")
            return
        request = TaskRequest(pixel_uv=pixel, object_name=name, assisted=bool(action.get("assisted")),
                              confirm_timeout_s=CONFIRM_TIMEOUT_S)
        what = f"the {name}" if name else f"the object at ({pixel[0]:.0f}, {pixel[1]:.0f})"
        self.note(f"{'assisted control on' if request.assisted else 'pick'} {what}")
        with self._clients_lock:
            self.task_messages = []
        self.task_running.set()
        self.broadcast({"type": "task_started", "what": what, "assisted": request.assisted})
        try:
            reply = call_while_alive(self.session, self.robot, "orchestrator", keys.ORCHESTRATOR_TASK.key(self.robot),
                                     request, TaskReply, TASK_TIMEOUT_S)
            result = {"type": "task_done", "task_id": reply.task_id, "success": reply.success, "path": reply.path,
                      "message": reply.message, "name": reply.name,
                      "refined_position_m": list(reply.refined.pose.position_m) if reply.refined else None,
                      "stages": [{"stage": s.stage, "seconds": round(s.seconds, 3)} for s in reply.stages]}
            self.note(f"task {reply.task_id}: {'success' if reply.success else 'no success'} on path {reply.path}: "
                      f"{reply.message}", "info" if reply.success else "error")
        except HitlError as exc:
            result = {"type": "task_done", "task_id": exc.detail.get("task_id"), "success": False,
                      "path": exc.detail.get("path", "none"), "message": str(exc), "error": exc.code.value}
            self.note(f"task failed: {exc}", "error")
        finally:
            self.task_running.clear()
        self._remember(result)
        self.broadcast(result)

    def _check_view0(self, frame_id: str | None) -> None:
        """A clicked pixel is a task's pixel only in view pose 0's image: the frame clicked on (or,
        when it is too old to be remembered, the newest) must have been taken there."""
        at_view0 = self._shown_at_view0.get(frame_id) if frame_id else None
        if at_view0 is None:
            at_view0 = bool(self.last_frame and self.last_frame["at_view0"])
        if not at_view0:
            raise BadRequest("the live view is not view pose 0's image: press 'Look at the table' first, then "
                             "select the object", field="frame_id")

    def _look(self, _: dict | None = None) -> None:
        """Move the hand camera to view pose 0: the live view then shows the image a click refers to."""
        self.note("moving the camera to view pose 0")
        call(self.session, keys.MOTION_VIEW.key(self.robot), ViewRequest(index=0), ArmState, VIEW_TIMEOUT_S)
        frame = call(self.session, keys.camera_capture().key(self.robot), CaptureRequest(n_frames=1), RGBDBurst,
                     QUERY_TIMEOUT_S).frames[0]
        self.view0_pose = frame.T_base_cam.matrix()
        self._show_frame(frame)
        self.note("at view pose 0: click or touch an object to select it")

    def _confirm(self, action: dict) -> None:
        accept = bool(action["accept"])
        call(self.session, keys.ORCHESTRATOR_CONFIRM.key(self.robot),
             ConfirmRequest(task_id=int(action["task_id"]), accept=accept), ConfirmReply, STOP_TIMEOUT_S)
        self.note(f"task {action['task_id']}: grasp {'approved' if accept else 'vetoed: switching to assisted control'}")

    def _cancel(self, _: dict) -> None:
        cancelled = call(self.session, keys.ORCHESTRATOR_CANCEL.key(self.robot), CancelRequest(), CancelReply,
                         STOP_TIMEOUT_S).cancelled
        self.note(f"task {cancelled} cancelled" if cancelled is not None else "no task to cancel")

    def _send_objects(self, _: dict | None = None) -> None:
        try:
            names = call(self.session, keys.VISION_OBJECTS.key(self.robot), ObjectsRequest(), ObjectsReply, 5.0).names
        except HitlError as exc:
            self.broadcast({"type": "objects", "names": [], "note": f"no object list: {exc}"})
            return
        self.broadcast({"type": "objects", "names": names})

    def _reset(self, action: dict) -> None:
        from services.orchestrator.demo import scene_objects   # the simulated world only
        seed = int(action.get("seed") if action.get("seed") is not None else np.random.default_rng().integers(0, 10_000))
        objects = action.get("objects") or scene_objects(seed)
        scene = call(self.session, keys.SIM_RESET.key(self.robot), SimReset(seed=seed, objects=objects), SimScene,
                     QUERY_TIMEOUT_S)
        self.note(f"new scene (seed {seed}): {', '.join(o.name for o in scene.objects)}")
        self._look()

    def _release(self, _: dict) -> None:
        reply = call(self.session, keys.MOTION_RELEASE.key(self.robot), ReleaseRequest(), ReleaseReply, RELEASE_TIMEOUT_S)
        self.note(f"release: {reply.message}")

    # -- the three inputs ---------------------------------------------------------------------
    def set_inputs(self, channels: list[int]) -> None:
        with self._inputs_lock:
            self._inputs = [int(c) for c in channels]
            self._inputs_until = time.monotonic() + INPUT_HOLD_S

    def release_inputs(self) -> None:
        with self._inputs_lock:
            self._inputs, self._inputs_until = [0, 0, 0], 0.0

    def _current_inputs(self) -> list[int]:
        with self._inputs_lock:
            return list(self._inputs) if time.monotonic() < self._inputs_until else [0, 0, 0]

    # -- Zenoh callbacks: hand on, never block ----------------------------------------------------
    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            self._events.put(codec.decode(sample.payload.to_bytes(), WorkflowEvent))
        except HitlError as exc:
            self.note(f"an event that does not decode: {exc}", "error")

    def _on_frame(self, sample: zenoh.Sample) -> None:
        if not self._clients:
            return
        try:
            frame = codec.decode(sample.payload.to_bytes(), RGBDFrame)
        except HitlError:
            return
        try:   # the newest frame replaces one still waiting: the live view never lags
            self._frames.get_nowait()
        except queue.Empty:
            pass
        try:
            self._frames.put_nowait(frame)
        except queue.Full:
            pass

    def _on_arm_state(self, sample: zenoh.Sample) -> None:
        try:
            self._arm_sample = codec.decode(sample.payload.to_bytes(), ArmState)
        except HitlError:
            pass

    def _on_assist(self, sample: zenoh.Sample) -> None:
        try:
            message = assist_for_page(codec.decode(sample.payload.to_bytes(), AssistState))
        except HitlError:
            return
        if message != self.last_assist:
            self.last_assist = message
            self.broadcast(message)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            name = keys.service_of_alive_key(str(sample.key_expr))
        except ValueError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        row = {"service": name, "alive": alive, "status": "alive" if alive else "DEAD: its process ended or its link is lost"}
        if not alive:
            row |= {k: v for k, v in self.services.get(name, {}).items() if k in ("machine", "version")}
        self.services[name] = row
        self.broadcast({"type": "service", **row})   # at once: a dead service shows within the link's latency
        if alive:
            self._workers.submit(self._health, name)
        else:
            self.note(f"the {name} service is gone", "error")

    def _health(self, name: str) -> None:
        try:
            health = call(self.session, keys.health(name).key(self.robot), HealthRequest(), Health, 2.0)
        except HitlError as exc:
            row = {"service": name, "alive": True, "status": f"alive, health failed: {exc}"}
        else:
            row = {"service": name, "alive": True, "status": health.status, "machine": health.machine,
                   "version": health.version, "pid": health.pid}
        if self.services.get(name, {}).get("alive"):
            self.services[name] = row
            self.broadcast({"type": "service", **row})

    # -- threads ------------------------------------------------------------------------------------
    def _pump_events(self) -> None:
        while (event := self._events.get()) is not None:
            try:
                if event.view is not None:
                    self.views = {event.task_id: event.view}   # only the current task's is drawn
                    self.view0_pose = event.view.T_base_cam.matrix()
                    self._workers.submit(self._fetch_task_image, event.task_id, event.view.frame_id)
                message = event_for_page(event, self.views.get(event.task_id))
                message["received_s"] = time.time()
            except Exception:
                log.exception("an event could not be drawn")
                continue
            self._remember(message)
            self.broadcast(message)
            if event.status in ("failed", "awaiting_confirm") or event.stage == "assist":
                self.note(f"task {event.task_id} {event.stage} {event.status}: {event.message}",
                          "error" if event.status == "failed" else "info")

    def _remember(self, message: dict) -> None:
        with self._clients_lock:
            if message.get("status") == "started" and message.get("stage") == "scan":
                self.task_messages = []
            self.task_messages.append(message)

    def _fetch_task_image(self, task_id: int, frame_id: str) -> None:
        try:
            frame = call(self.session, keys.camera_frames_by_id().key(self.robot), FramesRequest(frame_ids=[frame_id]),
                         RGBDBurst, QUERY_TIMEOUT_S).frames[0]
        except HitlError as exc:
            self.note(f"task {task_id}: view 0's image is not available ({exc})", "error")
            return
        message = {"type": "task_image", "task_id": task_id, "frame_id": frame_id,
                   "width_px": frame.intrinsics.width_px, "height_px": frame.intrinsics.height_px,
                   "jpeg": data_url_jpeg(frame.color_rgb)}
        self._remember(message)
        self.broadcast(message)

    def _pump_frames(self) -> None:
        while (frame := self._frames.get()) is not None:
            try:
                self._show_frame(frame)
            except Exception:
                log.exception("a live frame could not be shown")

    def _show_frame(self, frame: RGBDFrame) -> None:
        at_view0 = self.view0_pose is not None and same_camera_pose(frame.T_base_cam.matrix(), self.view0_pose)
        message = {"type": "frame", "frame_id": frame.frame_id, "stamp_s": frame.stamp_s, "at_view0": at_view0,
                   "width_px": frame.intrinsics.width_px, "height_px": frame.intrinsics.height_px,
                   "jpeg": data_url_jpeg(frame.color_rgb, quality=75)}
        self.last_frame = message
        self._shown_at_view0[frame.frame_id] = at_view0
        while len(self._shown_at_view0) > REMEMBERED_FRAMES:
            self._shown_at_view0.pop(next(iter(self._shown_at_view0)))
        self.broadcast(message)

    def _tick(self) -> None:
        period = 1.0 / PUBLISH_HZ
        arm_every = max(1, round(PUBLISH_HZ / ARM_STATE_PAGE_HZ))
        for n in itertools.count():
            if self._stop.wait(period):
                return
            inputs = self._current_inputs()
            if any(inputs) or self._inputs_sent_nonzero:   # a release is sent once, then silence
                self._teleop.put(codec.encode(TeleopInput(c1=inputs[0], c2=inputs[1], c3=inputs[2])))
                self._inputs_sent_nonzero = any(inputs)
            state = self._arm_sample
            if n % arm_every == 0 and state is not None and state.stamp_s != self._arm_sent_stamp:
                self._arm_sent_stamp = state.stamp_s
                p = state.T_base_gripper.position_m
                self.last_arm = {"type": "arm", "mode": state.mode, "moving": state.moving,
                                 "position_m": [round(float(c), 4) for c in p],
                                 "gripper_width_m": round(state.gripper_width_m, 4), "holding": state.object_detected,
                                 "protective_stop": state.protective_stop, "stamp_s": state.stamp_s}
                self.broadcast(self.last_arm)

    def close(self) -> None:
        self._stop.set()
        self.release_inputs()
        self._events.put(None)
        try:
            self._frames.put_nowait(None)
        except queue.Full:
            self._frames.get_nowait()
            self._frames.put_nowait(None)
        for thread in self._threads:
            thread.join(2.0)
        for entity in self._declared:
            entity.undeclare()
        self._teleop.undeclare()
        self._workers.shutdown(wait=False, cancel_futures=True)
