"""The workflow of Fig. 7.1 as an explicit state machine.

    select -> scan (two view poses) -> [known object: locate -> fuse -> refine(stored grasp); a rejected match: as unknown]
                                    -> detect -> grasp found?  yes: path a:  fuse -> refine(detected)
                                                               no:  segment -> found? yes: path b1: fuse -> refine(default, silhouette)
                                                                                      no:  path b2: assisted velocity control
           -> confirm (the user sees initial and refined grasp with collision boxes; a veto goes to b2)
           -> execute (pre-grasp, approach, close, lift)

Locate, detect and segment need only view 0's burst: they run while the arm travels to view
pose 1 (the "first look"), so that after the scan only fusion and refinement remain.

Frames cross to the GPU box once: the workflow captures them here (the camera is on this
machine) and names them by id in every request to vision and detect; those fetch each frame they
need from the camera's ring once (``services/common/frames.py``, README "The wire").

Every stage publishes ``started`` and ``done``/``failed`` events with its duration on
``orchestrator/events``; the GUI draws what they carry (mask, model, grasps, collision boxes). A
cancel, a veto, or a service that dies mid-stage ends the stage at once and leaves the arm stopped.
"""
from __future__ import annotations

import itertools
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Callable, Iterator, Sequence, TypeVar

import numpy as np

from schemas import keys
from schemas.driver import CaptureRequest
from schemas.errors import BadRequest, ErrorCode, HitlError, NotFound, RemoteError, Stopped
from schemas.geometry import FRAME_BASE
from schemas.grasp import Grasp
from schemas.motion import AssistRequest, ExecuteRequest, MotionStopRequest, StageTime, ViewRequest
from schemas.orchestrator import Path, TaskReply, TaskRequest, TaskView, WorkflowEvent
from schemas.quality import CameraMask, RefineReply, RefineRequest
from schemas.sensing import Intrinsics, PointCloud, RGBDFrame
from schemas.vision import (VOTING_FRAMES, DetectRequest, LocateReply, LocateRequest, ObjectsRequest, SceneRequest,
                            SegmentReply, SegmentRequest)
from services.common.frames import FrameTrust
from services.core.frames import project_to_image
from services.orchestrator.remote import Remote


T = TypeVar("T")

#: A task's message when the gripper holds the object: the only successful end (TaskReply.success).
HOLDING = "holding the object"

#: [choice] Grasp options refined at most before the best of them is taken. Sec. 5.2 keeps the
#: best detected grasp of each direction "for later selection"; the workflow refines them in the
#: detector's order (stored grasps: the steepest first) and takes the first that the refinement
#: returns without a warning: one with a warning scored below Algorithm 6.2's threshold, saw no
#: silhouette, stayed shallow or in collision (services/refine/refinement/result.py). A pick
#: executed the detector's low side grasp of a small box, refined to score 0 with
#: shallow_grasp and no_silhouette, and closed on nothing (1 of 12 picks of the workflow test's
#: scene). An extra option costs one refinement (about 0.1 s), and only after a doubtful one.
REFINED_OPTIONS_MAX = 3


class Stage(StrEnum):
    SCAN = "scan"
    LOCATE = "locate"
    DETECT = "detect"
    SEGMENT = "segment"
    PREPARE = "prepare"     # view 0's cloud processed for fusion while the arm moves on
    FUSE = "fuse"
    REFINE = "refine"
    CONFIRM = "confirm"
    EXECUTE = "execute"
    ASSIST = "assist"


@dataclass(frozen=True)
class Timeouts:
    """Longest each stage may take (s) [choice: a few times what it takes on 2 CPU cores]."""

    view_s: float = 30.0
    capture_s: float = 15.0
    locate_s: float = 10.0
    detect_s: float = 10.0
    segment_s: float = 20.0
    fuse_s: float = 10.0
    refine_s: float = 10.0
    execute_s: float = 90.0
    assist_s: float = 10.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not 0 < value <= 3600:
                raise ValueError(f"{name} must be in (0, 3600] s, got {value}")


@dataclass
class Task:
    task_id: int
    request: TaskRequest
    cancel: threading.Event = field(default_factory=threading.Event)
    answer: threading.Event = field(default_factory=threading.Event)
    accepted: bool = False
    stages: list[StageTime] = field(default_factory=list)
    """In the order the stages started (the first look runs beside the scan)."""
    started: float = field(default_factory=time.monotonic)
    path: Path = "none"
    name: str | None = None
    initial: Grasp | None = None
    refined: Grasp | None = None
    failure: HitlError | None = None
    """Set when a service the task needs dies: the running stage ends with it."""
    losing: bool = False
    """A service the task needs was lost: its failure is on its way (``failed`` is set with it)."""
    failed: threading.Event = field(default_factory=threading.Event)

    def record(self, stage: str, start: float, seconds: float) -> None:
        self.stages.append(StageTime(stage=stage, seconds=seconds, start_s=start - self.started))
        self.stages.sort(key=lambda s: s.start_s)


@dataclass(frozen=True)
class FirstLook:
    """What view 0's burst told before the arm reached view 1: a detected grasp, or the segmentation."""

    options: list[Grasp] = field(default_factory=list)
    """Every detected grasp in the detector's order."""
    segmented: SegmentReply | None = None

    @property
    def initial(self) -> Grasp | None:
        """The detector's best grasp, if it found any."""
        return self.options[0] if self.options else None


#: The services a task needs; the death of any of them ends the running task at once. The
#: orchestrator's ``needs`` in deploy/system.toml (tests/deploy/test_system.py checks they agree).
REQUIRED_SERVICES = frozenset({"vision", "detect", "refine", "motion", "camera", "arm"})


class Workflow:
    """Runs one task at a time through Fig. 7.1."""

    _ids = itertools.count(1)

    def __init__(self, remote: Remote, publish: Callable[[WorkflowEvent], None], timeouts: Timeouts = Timeouts(),
                 frame_trust: FrameTrust = FrameTrust()) -> None:
        self.remote = remote
        self.frame_trust = frame_trust
        self.publish = publish
        self.timeouts = timeouts
        self.current: Task | None = None
        self._losing = threading.Lock()
        self._intrinsics: Intrinsics | None = None
        """The hand camera's, from its latest frame: the image a task's pixel must lie in."""
        remote.on_lost(self._service_lost)

    def _camera_intrinsics(self, task: Task) -> Intrinsics:
        """The hand camera's intrinsics; the first time, from one frame taken where the arm is."""
        if self._intrinsics is None:
            frame = self._call(task, keys.camera_capture(), CaptureRequest(n_frames=1), self.timeouts.capture_s).frames[0]
            self._intrinsics = frame.intrinsics
        return self._intrinsics

    # -- plumbing ---------------------------------------------------------------------------
    def _call(self, task: Task, spec, request, timeout_s: float):
        try:
            return self.remote.call(spec, request, timeout_s, task.cancel)
        except Stopped:
            raise self._failure_of(task) or Stopped(f"cancelled during {spec.service}/{spec.name}") from None
        except RemoteError as exc:
            failure = self._failure_of(task) if exc.code == ErrorCode.STOPPED else None
            if failure is None:
                raise
            raise failure from None   # motion stopped the arm because a service was lost: say that

    @staticmethod
    def _failure_of(task: Task) -> HitlError | None:
        """What ended ``task``, if anything did; a lost service's report follows its arm stop
        within ``watch.LOST_TOGETHER_S``, and is waited for."""
        if task.losing:
            task.failed.wait(1.0)
        return task.failure

    def _service_lost(self, name: str) -> None:
        """From a Zenoh thread: a service died (or the link to it). A task that needs it fails now,
        and the arm stops."""
        task = self.current
        if task is None or name not in REQUIRED_SERVICES:
            return
        with self._losing:
            if task.losing:
                return
            task.losing = True
        # The arm stops at once; what to tell the user waits for the news of other losses.
        threading.Thread(target=self._stop_arm, daemon=True).start()
        threading.Thread(target=self._fail_on_loss, args=(task, name), daemon=True).start()

    def _fail_on_loss(self, task: Task, name: str) -> None:
        failure = self.remote.loss(name, "the task")   # a death, or a link that took several services
        if task.failure is None:
            task.failure = failure
            self.publish(WorkflowEvent(task_id=task.task_id, stage="select", status="failed", path=task.path,
                                       message=str(task.failure)))
        task.failed.set()
        task.cancel.set()

    def _caller_gone(self, task: Task) -> None:
        """From a timer thread: the task's caller stopped waiting. Nobody would see the outcome, so
        the task ends now and the arm stops (issue 14: abandoned tasks once ran for minutes)."""
        if self.current is not task or task.failure is not None:
            return
        task.failure = Stopped("the caller stopped waiting for the task (its timeout passed)", task_id=task.task_id)
        self.publish(WorkflowEvent(task_id=task.task_id, stage="select", status="failed", path=task.path,
                                   message=str(task.failure)))
        task.cancel.set()
        self._stop_arm()

    @contextmanager
    def _stage(self, task: Task, stage: Stage, **shown) -> Iterator[dict]:
        """Publishes started / done (with what the GUI shows, set in the yielded dict) / failed."""
        self.publish(WorkflowEvent(task_id=task.task_id, stage=stage, status="started", path=task.path))
        start = time.monotonic()
        extra: dict = dict(shown)
        try:
            yield extra
        except HitlError as exc:
            seconds = time.monotonic() - start
            task.record(stage, start, seconds)
            self.publish(WorkflowEvent(task_id=task.task_id, stage=stage, status="failed", seconds=seconds,
                                       message=str(exc), path=task.path))
            raise
        seconds = time.monotonic() - start
        task.record(stage, start, seconds)
        self.publish(WorkflowEvent(task_id=task.task_id, stage=stage, status="done", seconds=seconds,
                                   path=task.path, name=task.name, **extra))

    # -- the task ---------------------------------------------------------------------------
    def run(self, request: TaskRequest, deadline: float | None = None) -> TaskReply:
        """Run one task. A failure is raised as its typed error (the service answers it as an error
        reply, never as an ok reply that carries an error); the arm is stopped first. ``deadline``
        (``time.monotonic()``): when the caller stops waiting, the task stops as a cancel does."""
        task = Task(next(self._ids), request)
        self.current = task
        timer = None
        if deadline is not None:
            timer = threading.Timer(max(0.0, deadline - time.monotonic()), self._caller_gone, args=(task,))
            timer.daemon = True
            timer.start()
        try:
            message = self._run(task)
            success = message == HOLDING   # the gripper holds the object; b2 executed no grasp
        except HitlError as exc:
            self._stop_arm()
            exc.detail.setdefault("task_id", task.task_id)
            exc.detail.setdefault("path", task.path)
            raise
        finally:
            if timer is not None:
                timer.cancel()
            self.current = None
        return TaskReply(task_id=task.task_id, path=task.path, success=success, message=message, stages=task.stages,
                         name=task.name, initial=task.initial, refined=task.refined)

    def _run(self, task: Task) -> str:
        request = task.request
        pixel = request.pixel_uv
        if pixel is not None:   # before the scan: a pixel outside the image must not move the arm
            check_pixel(pixel, self._camera_intrinsics(task))
        if request.object_name is not None:   # ... nor a name the object database does not hold
            known = self._call(task, keys.VISION_OBJECTS, ObjectsRequest(), self.timeouts.locate_s).names
            if request.object_name not in known:
                raise NotFound(f"no object {request.object_name!r} in the vision service's object database "
                               f"(known: {', '.join(known[:20]) or 'none'})", name=request.object_name)
        if request.assisted:
            views, burst, _ = self._scan(task, None)
            return self._assist(task, burst[0], pixel, "low autonomy mode chosen")
        if request.object_name is not None:
            views, burst, located = self._scan(task, lambda burst: self._locate(task, burst))
            return self._known(task, views, burst, located)
        views, burst, seen = self._scan(task, lambda burst: self._first_look(task, burst, pixel))
        return self._unknown(task, views, burst, pixel, seen)

    def _scan(self, task: Task, first_look: Callable[[list[RGBDFrame]], T] | None
              ) -> tuple[list[RGBDFrame], list[RGBDFrame], T | None]:
        """Both view poses; a burst at the first (for voting), one frame at the second (for fusion).
        ``first_look`` runs on the burst while the arm travels to the second view pose (it needs
        only view 0): detection and segmentation take no time after the scan."""
        result: dict = {}

        def look(burst: list[RGBDFrame]) -> None:
            try:
                result["value"] = first_look(burst)
            except Exception as exc:             # typed or not, it ends the task: stop the scan too
                result["error"] = exc
                task.cancel.set()

        worker = None
        try:
            with self._stage(task, Stage.SCAN):
                self._call(task, keys.MOTION_VIEW, ViewRequest(index=0), self.timeouts.view_s)
                burst = self._call(task, keys.camera_capture(), CaptureRequest(n_frames=VOTING_FRAMES),
                                   self.timeouts.capture_s).frames
                self.frame_trust.check(burst)   # the camera's own frames, recent: or no plan on them
                # Before the first look: its mask and model are drawn in this image.
                self.publish(WorkflowEvent(task_id=task.task_id, stage=Stage.SCAN, status="progress", path=task.path,
                                           message="view 0 captured", view=TaskView(
                                               frame_id=burst[0].frame_id, intrinsics=burst[0].intrinsics,
                                               T_base_cam=burst[0].T_base_cam)))
                self._intrinsics = burst[0].intrinsics
                if task.request.pixel_uv is not None:   # the camera may have changed since the check
                    check_pixel(task.request.pixel_uv, self._intrinsics)
                if first_look is not None:
                    worker = threading.Thread(target=look, args=(burst,), daemon=True, name=f"first-look-{task.task_id}")
                    worker.start()
                self._call(task, keys.MOTION_VIEW, ViewRequest(index=1), self.timeouts.view_s)
                second = self._call(task, keys.camera_capture(), CaptureRequest(n_frames=1), self.timeouts.capture_s).frames
                self.frame_trust.check(second)
        except HitlError as exc:
            task.cancel.set()                    # the first look's calls end at once
            if worker is not None:
                worker.join()
            # A first look that failed stopped the scan: its error tells why. One that the scan's own
            # failure stopped (the cancel above) tells nothing: the scan's error does.
            first = result.get("error")
            raise first if first is not None and not isinstance(first, Stopped) else exc
        if worker is not None:
            worker.join()
        if "error" in result:
            raise result["error"]
        return [burst[0], second[0]], burst, result.get("value")

    def _first_look(self, task: Task, burst: list[RGBDFrame], pixel) -> FirstLook:
        """Detect at the pixel of view 0 (sec. 5.1); no grasp: segment the burst (sec. 4.2)."""
        with self._stage(task, Stage.DETECT) as shown:
            detected = self._call(task, keys.DETECT_GRASPS, DetectRequest(frame=burst[0].frame_id, pixel_uv=pixel),
                                  self.timeouts.detect_s)
            shown["message"] = f"{len(detected.grasps)} grasp(s) from {detected.candidates} candidates"
        if detected.grasps:
            self._prepare(task, burst[0], pixel)
            return FirstLook(options=list(detected.grasps))
        with self._stage(task, Stage.SEGMENT) as shown:
            seg: SegmentReply = self._call(task, keys.VISION_SEGMENT, SegmentRequest(pixel_uv=pixel, frames=ids(burst)),
                                           self.timeouts.segment_s)
            task.name = seg.name
            shown.update(mask=seg.mask, message=f"{seg.name}: votes {seg.votes}")
        if seg.found:
            self._prepare(task, burst[0], pixel)
        return FirstLook(segmented=seg)

    def _prepare(self, task: Task, frame0: RGBDFrame, pixel) -> None:
        """View 0 alone through ``vision/scene``: the vision service keeps its processed cloud, and
        the fusion after the scan only processes view 1. What fails here fails again in the fuse
        stage, which reports it."""
        with self._stage(task, Stage.PREPARE) as shown:
            try:
                self._call(task, keys.VISION_SCENE, SceneRequest(views=[frame0.frame_id], pixel_uv=pixel),
                           self.timeouts.fuse_s)
                shown["message"] = "view 0's cloud is ready for fusion"
            except (BadRequest, NotFound) as exc:
                shown["message"] = f"view 0 alone: {exc}"

    def _unknown(self, task: Task, views: list[RGBDFrame], burst: list[RGBDFrame], pixel,
                 seen: FirstLook | None = None) -> str:
        """Paths a, b1 and b2 for the object at ``pixel`` of view 0."""
        frame0 = burst[0]
        seen = seen or self._first_look(task, burst, pixel)
        seg = seen.segmented
        if seen.initial is not None:
            task.path = "a"
        elif not seg.found:
            return self._assist(task, frame0, pixel, "no grasp detected and nothing segmented")
        else:
            task.path = "b1"
        with self._stage(task, Stage.FUSE) as shown:
            scene = self._call(task, keys.VISION_SCENE,
                               SceneRequest(views=ids(views), pixel_uv=pixel, mask=None if seg is None else seg.mask),
                               self.timeouts.fuse_s)
            shown.update(cloud=scene.object, scene=scene.scene,
                         message=f"object {len(scene.object.points_m)} points, scene {len(scene.scene.points_m)}")
        silhouette = None
        seen_in = next((f for f in burst if seg is not None and f.frame_id == seg.frame_id), None)
        if seg is not None and seg.mask is not None and seen_in is not None:
            silhouette = CameraMask(mask=seg.mask.astype(np.uint8), intrinsics=seen_in.intrinsics,
                                    T_base_cam=seen_in.T_base_cam)
        return self._refine_confirm_execute(task, frame0, pixel, [
            RefineRequest(grasp=grasp, object=scene.object, scene=points_of(scene.scene), silhouette=silhouette,
                          support=scene.support)
            for grasp in (seen.options or [None])])

    def _locate(self, task: Task, burst: list[RGBDFrame]) -> LocateReply:
        name, pixel = task.request.object_name, task.request.pixel_uv
        task.path, task.name = "known", name
        with self._stage(task, Stage.LOCATE) as shown:
            located: LocateReply = self._call(task, keys.VISION_LOCATE, LocateRequest(name=name, frames=ids(burst), pixel_uv=pixel),
                                              self.timeouts.locate_s)
            verdict = "accepted" if located.accepted else f"rejected: {located.reason}"
            shown.update(mask=located.mask, model=located.model,
                         message=f"fitness {located.fitness:.2f}, {verdict}" if located.found else located.reason)
        if located.found and located.accepted and located.model is not None:
            self._prepare(task, burst[0], known_pixel(located, burst[0]))
        return located

    def _known(self, task: Task, views: list[RGBDFrame], burst: list[RGBDFrame], located: LocateReply) -> str:
        """The known-object path (sec. 4.3, 7.1): locate, a stored grasp, refined for collisions.
        A pose the vision service does not accept is a false match the user would reject (sec. 4.3):
        with a pixel the task goes on as for an unknown object there, else it ends with the reason."""
        name, pixel = task.request.object_name, task.request.pixel_uv
        if not (located.found and located.accepted):
            why = located.reason if located.found else f"{name} was not found: {located.reason}"
            if pixel is None:
                raise NotFound(f"{why} (point at it with --at U,V to grasp it as an unknown object)", name=name)
            task.path = "none"
            return self._unknown(task, views, burst, pixel)
        if located.T_base_obj is None or located.model.frame != FRAME_BASE:
            raise BadRequest("the vision service located the object without the camera's pose in the base frame")
        pixel = known_pixel(located, burst[0])        # the crop centre on the object, as prepared
        with self._stage(task, Stage.FUSE) as shown:
            scene = self._call(task, keys.VISION_SCENE, SceneRequest(views=ids(views), pixel_uv=pixel, mask=located.mask),
                               self.timeouts.fuse_s)
            shown.update(cloud=located.model, scene=scene.scene, message=f"scene {len(scene.scene.points_m)} points")
        silhouette = None
        if located.mask is not None:
            silhouette = CameraMask(mask=located.mask.astype(np.uint8), intrinsics=burst[0].intrinsics,
                                    T_base_cam=burst[0].T_base_cam)
        # The stored grasps, the one that comes most steeply from above first [choice]: top-down is the
        # default direction (sec. 7.1) and reaches over clutter, and the pose of a symmetric object is
        # any of its look-alikes, so the stored order says little in B. The model is the object's
        # cloud: complete, where the views see one side. No stored grasp: the universal default
        # grasp over the model, as on path b1.
        return self._refine_confirm_execute(task, burst[0], pixel, [
            RefineRequest(grasp=grasp, object=located.model, scene=points_of(scene.scene), silhouette=silhouette,
                          support=scene.support)
            for grasp in (sorted(located.grasps, key=approach_rise) or [None])])

    def _refine_confirm_execute(self, task: Task, frame0: RGBDFrame, pixel, requests: list[RefineRequest]) -> str:
        """Refine the options (REFINED_OPTIONS_MAX), ask the user about the chosen one, execute it."""
        with self._stage(task, Stage.REFINE) as shown:
            chosen, tried = refine_options(
                requests, lambda request: self._call(task, keys.REFINE_GRASP, request, self.timeouts.refine_s))
            refined = tried[chosen]
            task.initial, task.refined = refined.initial, refined.refined
            shown.update(initial=refined.initial, refined=refined.refined, boxes_initial=refined.boxes_initial,
                         boxes_refined=refined.boxes_refined, message=options_message(chosen, tried))
        if not self._confirm(task, refined):
            return self._assist(task, frame0, pixel, "the user vetoed the grasp")
        with self._stage(task, Stage.EXECUTE) as shown:
            done = self._call(task, keys.MOTION_EXECUTE, ExecuteRequest(grasp=refined.refined), self.timeouts.execute_s)
            shown["message"] = "holding" if done.holding else "not holding"
        return HOLDING if done.holding else "the gripper closed on nothing"

    def _confirm(self, task: Task, refined: RefineReply) -> bool:
        if task.request.auto_confirm:
            task.record(Stage.CONFIRM, time.monotonic(), 0.0)
            return True
        start = time.monotonic()
        self.publish(WorkflowEvent(task_id=task.task_id, stage=Stage.CONFIRM, status="awaiting_confirm", path=task.path,
                                   name=task.name, initial=refined.initial, refined=refined.refined,
                                   boxes_initial=refined.boxes_initial, boxes_refined=refined.boxes_refined,
                                   message="execute this grasp?"))
        deadline = start + task.request.confirm_timeout_s
        while not task.answer.wait(0.05):
            if task.cancel.is_set():
                raise task.failure or Stopped("cancelled while waiting for confirmation")
            if time.monotonic() > deadline:
                raise Stopped(f"no confirmation within {task.request.confirm_timeout_s:g} s")
        task.record(Stage.CONFIRM, start, time.monotonic() - start)
        self.publish(WorkflowEvent(task_id=task.task_id, stage=Stage.CONFIRM, status="done",
                                   seconds=time.monotonic() - start, path=task.path,
                                   message="accepted" if task.accepted else "vetoed"))
        return task.accepted

    def _assist(self, task: Task, frame0: RGBDFrame, pixel, why: str) -> str:
        task.path = "b2"
        with self._stage(task, Stage.ASSIST, message=why):
            self._call(task, keys.MOTION_ASSIST, AssistRequest(frame=frame0, pixel_uv=pixel), self.timeouts.assist_s)
        return f"no grasp executed ({why}); assisted velocity control started: drive it with `hitl teleop`"

    def _stop_arm(self) -> None:
        try:
            self.remote.call(keys.MOTION_STOP, MotionStopRequest(), 2.0, threading.Event())
        except HitlError:
            pass  # motion is gone: the driver stops the arm on the loss of its token

    # -- the user's side --------------------------------------------------------------------
    def confirm(self, task_id: int, accept: bool) -> None:
        task = self.current
        if task is None or task.task_id != task_id:
            raise BadRequest(f"task {task_id} is not awaiting confirmation", task_id=task_id)
        task.accepted = accept
        task.answer.set()

    def cancel(self) -> int | None:
        task = self.current
        if task is None:
            return None
        task.cancel.set()
        self._stop_arm()
        return task.task_id


def refine_options(options: Sequence[T], refine: Callable[[T], RefineReply],
                   most: int = REFINED_OPTIONS_MAX) -> tuple[int, list[RefineReply]]:
    """Refine ``options`` in their order until a reply comes back without a warning, at most
    ``most`` of them; the index of the chosen reply (the first without a warning, else the highest
    refined score, the earlier on a tie) and every reply, in order."""
    if not options:
        raise ValueError("no grasp option to refine")
    tried: list[RefineReply] = []
    for option in options[:most]:
        tried.append(refine(option))
        if not tried[-1].warnings:
            break
    chosen = max(range(len(tried)), key=lambda i: (not tried[i].warnings, tried[i].refined.score, -i))
    return chosen, tried


def options_message(chosen: int, tried: list[RefineReply]) -> str:
    """What the refine stage tells the user: the chosen grasp's warnings or score and, when it is
    not the first option, why each one before it was passed over."""
    def said(reply: RefineReply) -> str:
        return ", ".join(reply.warnings) or f"score {reply.refined.score:.2f}"

    if len(tried) == 1:
        return said(tried[0])
    others = "; ".join(f"option {i + 1}: {said(r)} (score {r.refined.score:.2f})"
                       for i, r in enumerate(tried) if i != chosen)
    return f"option {chosen + 1} of {len(tried)} refined: {said(tried[chosen])}; {others}"


def check_pixel(pixel: tuple[float, float], intrinsics: Intrinsics) -> None:
    """BadRequest unless (u, v) lies in the image (u in [0, width), v in [0, height))."""
    u, v = pixel
    if not (0 <= u < intrinsics.width_px and 0 <= v < intrinsics.height_px):
        raise BadRequest(f"pixel ({u:g}, {v:g}) is outside the {intrinsics.width_px}x{intrinsics.height_px} image "
                         f"of view pose 0", field="pixel_uv", width_px=intrinsics.width_px, height_px=intrinsics.height_px)


def points_of(cloud: PointCloud) -> PointCloud:
    """The cloud without its colours and normals: what the refinement reads of the scene (half the bytes)."""
    return PointCloud(frame=cloud.frame, points_m=cloud.points_m)


def ids(frames: list[RGBDFrame]) -> list[str]:
    """What a request to vision or detect carries instead of the frames."""
    return [f.frame_id for f in frames]


def known_pixel(located: LocateReply, frame0: RGBDFrame) -> tuple[float, float]:
    """Where view 0 sees the located model's centroid: the selected pixel of a task given by name."""
    return project(frame0, located.model.points_m.astype(np.float64).mean(axis=0))


def approach_rise(grasp: Grasp) -> float:
    """The upward component of a base-frame grasp's approach direction z_G (-1: straight down)."""
    return float(grasp.pose.matrix()[2, 2])


def project(frame: RGBDFrame, point_base: np.ndarray) -> tuple[float, float]:
    """The pixel (u, v) at which ``frame`` sees a point given in B."""
    u, v, _ = project_to_image(frame.intrinsics, frame.T_base_cam.matrix(), point_base)[0]
    return float(u), float(v)
